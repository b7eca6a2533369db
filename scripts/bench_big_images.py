"""How many images of each size reach a best-effort and a reliable subscriber in another process,
with and without the shipped Fast DDS profile (config/fastdds.xml), from a reliable writer (a
camera driver) and a best-effort one. Prints one table row per case.

    .venv/bin/python scripts/bench_big_images.py [--frames 3] [--period 0.3]

Each case runs a subscriber process and a publisher process (their own DDS participants), as on a
UAV's companion computer; set ROS_DOMAIN_ID (and ROS_AUTOMATIC_DISCOVERY_RANGE) as for any run.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

SIZES = [(640, 480, "mono8", 1), (640, 480, "rgb8", 3), (1280, 960, "mono8", 1), (1280, 960, "rgb8", 3),
         (1920, 1080, "rgb8", 3)]
PROFILE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "config", "fastdds.xml")


def publish(reliability: str, frames: int, period: float) -> None:
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image
    rclpy.init()
    node = rclpy.create_node("bench_camera")
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE if reliability == "reliable"
                     else ReliabilityPolicy.BEST_EFFORT)
    pub = node.create_publisher(Image, "bench/image_raw", qos)
    end = time.monotonic() + 15
    while pub.get_subscription_count() < (2 if reliability == "reliable" else 1) and time.monotonic() < end:
        time.sleep(0.05)
    time.sleep(1.0)
    for w, h, enc, ch in SIZES:
        for _ in range(frames):
            msg = Image(width=w, height=h, encoding=enc, step=w * ch, data=bytes(w * h * ch))
            msg.header.frame_id = f"{w}x{h} {enc}"
            pub.publish(msg)
            t = time.monotonic() + period
            while time.monotonic() < t:
                rclpy.spin_once(node, timeout_sec=0.01)
    time.sleep(2.0)
    node.destroy_node()
    rclpy.shutdown()


def subscribe(seconds: float) -> None:
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image
    rclpy.init()
    node = rclpy.create_node("bench_viewer")
    got = {"best_effort": {}, "reliable": {}}

    def counter(kind):
        return lambda m: got[kind].__setitem__(m.header.frame_id, got[kind].get(m.header.frame_id, 0) + 1)

    for kind, rel in (("best_effort", ReliabilityPolicy.BEST_EFFORT), ("reliable", ReliabilityPolicy.RELIABLE)):
        node.create_subscription(Image, "bench/image_raw", counter(kind), QoSProfile(depth=1, reliability=rel))
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    print(json.dumps(got))
    node.destroy_node()
    rclpy.shutdown()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=3)
    p.add_argument("--period", type=float, default=0.3)
    p.add_argument("--role", choices=["pub", "sub"], help=argparse.SUPPRESS)
    p.add_argument("--reliability", default="reliable", help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.role == "pub":
        publish(a.reliability, a.frames, a.period)
        return 0
    if a.role == "sub":
        subscribe(float(a.period))
        return 0
    span = len(SIZES) * a.frames * a.period + 8.0
    print(f"{'profile':<8} {'writer':<12} {'size':<22} {'best-effort reader':>18} {'reliable reader':>16}")
    for profile in ("default", "shipped"):
        env = dict(os.environ)
        env.pop("FASTRTPS_DEFAULT_PROFILES_FILE", None)
        if profile == "shipped":
            env["FASTRTPS_DEFAULT_PROFILES_FILE"] = PROFILE
        for writer in ("reliable", "best_effort"):
            me = [sys.executable, os.path.abspath(__file__)]
            sub = subprocess.Popen(me + ["--role", "sub", "--period", str(span)], env=env,
                                   stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
            time.sleep(0.5)
            subprocess.run(me + ["--role", "pub", "--reliability", writer, "--frames", str(a.frames),
                                 "--period", str(a.period)], env=env, stderr=subprocess.DEVNULL, check=True)
            got = json.loads(sub.communicate(timeout=span + 30)[0])
            for w, h, enc, ch in SIZES:
                key = f"{w}x{h} {enc}"
                rel = got["reliable"].get(key, 0) if writer == "reliable" else "-"
                print(f"{profile:<8} {writer:<12} {key + f' {w * h * ch / 1e6:.1f} MB':<22} "
                      f"{got['best_effort'].get(key, 0):>15}/{a.frames} {str(rel):>13}/{a.frames}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
