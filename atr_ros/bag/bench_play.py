"""Pacing benchmark for `atr play`: `python -m atr_ros.bag.bench_play [--seconds 10] [--hz 30]`.

Builds a bag (an image, a pose and a point cloud per frame at HZ for SECONDS) in a temporary
folder, starts `atr record` on its topics, plays the bag with `atr play` at rate 1 in another
process, stops the recorder, and prints two figures:

- the player's own: how late the last message went out against its due time (absolute
  deadlines, so this is the accumulated drift) and the worst lateness of any message;
- end to end, from the recorded receive times: (last - first arrival) minus (last - first bag
  time), i.e. drift as a subscriber sees it over DDS.

Uses the caller's ROS_DOMAIN_ID; prints one JSON line at the end for scripts.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def build_bag(path: Path, seconds: float, hz: float, width: int = 320, height: int = 240,
              prefix: str = "/bench", depth: int = 100) -> int:
    """An image, a pose and a ground-truth cloud per frame under `prefix`, reliable QoS of
    `depth`; returns the number of messages."""
    from geometry_msgs.msg import PoseStamped
    from rclpy.qos import QoSProfile

    from atr_ros.bag.writer import BagWriter
    from atr_ros.core.records import GROUND_TRUTH_DTYPE, empty
    from atr_ros.interfaces.convert import array_to_image, make_header, records_to_pointcloud2

    rng = np.random.default_rng(0)
    qos = QoSProfile(depth=depth)
    n = int(round(seconds * hz)) + 1
    t0 = 1_700_000_000_000_000_000
    with BagWriter(path) as w:
        for i in range(n):
            ns = t0 + int(round(i * 1e9 / hz))
            img = rng.integers(0, 256, (height, width), dtype=np.uint8)
            w.write(f"{prefix}/camera/image_raw", array_to_image(img, "mono8", make_header(ns, "cam")), ns, qos)
            pose = PoseStamped(header=make_header(ns, "map"))
            pose.pose.position.x = float(i)
            w.write(f"{prefix}/pose", pose, ns, qos)
            gt = empty(GROUND_TRUTH_DTYPE, 4)
            gt["x"] = i
            w.write(f"{prefix}/ground_truth", records_to_pointcloud2(gt, make_header(ns, "map")), ns, qos)
    return 3 * n


def run(seconds: float, hz: float, rate: float = 1.0) -> dict:
    from atr_ros.bag.reader import BagReader

    atr = [sys.executable, "-m", "atr_ros.cli"]
    with tempfile.TemporaryDirectory(prefix="atr_bench_play_") as tmp:
        tmp = Path(tmp)
        bag, rec, stats_file = tmp / "bench.mcap", tmp / "recorded.mcap", tmp / "stats.json"
        total = build_bag(bag, seconds, hz)
        topics = ["/bench/camera/image_raw", "/bench/pose", "/bench/ground_truth"]
        recorder = subprocess.Popen(atr + ["record", "-o", str(rec)] + topics,
                                    stderr=subprocess.PIPE, text=True, start_new_session=True)
        try:
            subprocess.run(atr + ["play", str(bag), "--rate", str(rate), "--wait-for-subscribers",
                                  "20", "--no-progress", "--stats", str(stats_file)],
                           check=True, timeout=seconds / rate + 60)
            time.sleep(0.3)
            os.killpg(recorder.pid, signal.SIGINT)
            recorder.wait(timeout=30)
        finally:
            if recorder.poll() is None:
                os.killpg(recorder.pid, signal.SIGKILL)
                recorder.wait()
        stats = json.loads(stats_file.read_text())
        with BagReader(bag) as r:
            bag_times = [m.log_time_ns for m in r.messages()]
        with BagReader(rec) as r:
            recv = [m.log_time_ns for m in r.messages()]
        end_to_end = ((recv[-1] - recv[0]) - (bag_times[-1] - bag_times[0]) / rate) / 1e6 if recv else None
        return {
            "seconds": seconds, "hz": hz, "rate": rate, "messages": total,
            "received": len(recv),
            "player_last_late_ms": round(stats["last_late_ms"], 3),
            "player_max_late_ms": round(stats["max_late_ms"], 3),
            "player_mean_late_ms": round(stats["mean_late_ms"], 3),
            "end_to_end_drift_ms": None if end_to_end is None else round(end_to_end, 3),
        }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m atr_ros.bag.bench_play", description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--hz", type=float, default=30.0)
    p.add_argument("--rate", type=float, default=1.0)
    args = p.parse_args(argv)
    res = run(args.seconds, args.hz, args.rate)
    print(f"bag {res['seconds']:g} s at {res['hz']:g} Hz x3 topics ({res['messages']} msgs), rate {res['rate']:g}: "
          f"received {res['received']}")
    print(f"player: last message {res['player_last_late_ms']:+.3f} ms from its due time, "
          f"worst {res['player_max_late_ms']:+.3f} ms, mean {res['player_mean_late_ms']:+.3f} ms")
    print(f"end to end (recorded arrival span - bag span): {res['end_to_end_drift_ms']:+.3f} ms")
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
