"""`atr bench --live --bag BAG [--rate HZ] [--seconds S] [--yaw-rate DEG_S] [--climb-rate M_S] [--ns NS] [--params FILE] [--targets FILE]`

The detector as users run it, timed from outside: a real `detector` process and this process
(one rclpy node on its own thread) talk over DDS. This process publishes one namespace's frames
of the bag (camera_info, pose and image, restamped with the wall clock, looped) at RATE Hz and
subscribes to the detector's detections; each detections message carries its image's stamp,
so its latency is the wall clock at arrival minus that stamp (one machine, one clock).

The frames are sent at the rate until the first detections come back (the first frame of a
view renders its templates), then for SECONDS. Reported: images sent and answered in that
window, the share processed (the detector keeps only the newest image, so the others are dropped
by design), the latency of the answered ones (median, p95, p99, max), and the detector's resident
memory over the window (sampled every RSS_SAMPLE_S: first, last and largest after the first
RSS_SETTLE_S, and every sample), so a long run at camera rate shows whether it stays flat.

Looped frames repeat a few poses, which a flight never does. With `--yaw-rate` each published pose
is turned about the vertical through the camera by that many degrees a second since the first
frame (the image itself unchanged): the views stay held while their azimuth labels turn frame
after frame, as a UAV that yaws or circles sees them, so the memory figure covers the caches such
frames fill. With `--climb-rate` each published pose rises by that many metres a second, up
CLIMB_SPAN_M and down again, over and over: new range bands, so new views are rendered and old
ones let go, as a UAV climbing and descending over a long flight sees them (the detector's view
cache fills and must stay bounded).
"""
from __future__ import annotations

import math
import os
import sys
import tempfile
import threading
import time

#: Seconds to wait for the detector to start, subscribe and answer its first frame.
START_S, FIRST_ANSWER_S = 60.0, 120.0
#: Seconds for the last frames' answers after the window.
TAIL_S = 2.0
#: Seconds between samples of the detector's resident memory, and the first seconds of the window
#: its summary leaves out (the caches fill while the looped frames' views are first rendered; all
#: samples count in a shorter window).
RSS_SAMPLE_S, RSS_SETTLE_S = 1.0, 30.0
#: Metres the published pose climbs with --climb-rate before it descends again.
CLIMB_SPAN_M = 40.0


def bag_frames(path: str, ns: str | None) -> tuple[str, list[tuple]]:
    """The namespace (the bag's first with images when None) and its (camera_info, pose, image)
    messages frame by frame, in stamp order. Raises BagError or ValueError."""
    from atr_ros.bag.reader import BagReader
    from atr_ros.interfaces.convert import stamp_to_ns
    with BagReader(path) as r:
        spaces = sorted(t[:-len("/camera/image_raw")] for t in r.topics if t.endswith("/camera/image_raw"))
        if not spaces:
            raise ValueError(f"{path}: no */camera/image_raw topic")
        ns = ns or spaces[0]
        if ns not in spaces:
            raise ValueError(f"{path}: no namespace {ns} (namespaces with images: {', '.join(spaces)})")
        topics = [f"{ns}/camera/camera_info", f"{ns}/pose", f"{ns}/camera/image_raw"]
        by_stamp: dict[int, dict] = {}
        for topic, msg, _ in r.decoded(topics=topics):
            by_stamp.setdefault(stamp_to_ns(msg.header.stamp), {})[topic] = msg
    frames = [tuple(f[t] for t in topics) for _, f in sorted(by_stamp.items()) if len(f) == 3]
    if not frames:
        raise ValueError(f"{path}: {ns} has no frame with its camera_info, pose and image at one stamp")
    return ns, frames


class LiveDriver:
    """Publishes the frames and keeps the arrival time of each detections message by stamp."""

    def __init__(self, ns: str, frames, yaw_rate_deg_s: float = 0.0, climb_rate_m_s: float = 0.0):
        from geometry_msgs.msg import PoseStamped
        from sensor_msgs.msg import CameraInfo, Image, PointCloud2

        from atr_ros.interfaces.qos import reliable_qos, sensor_data_qos
        from atr_ros.tools.demo import GraphWatch
        self.frames = frames
        self.yaw_rate = math.radians(yaw_rate_deg_s)
        self.climb_rate = float(climb_rate_m_s)
        self.heights = [p.pose.position.z for _, p, _ in frames]
        self.poses = [(p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z, p.pose.orientation.w)
                      for _, p, _ in frames]
        self.t0_ns: int | None = None
        self.watch = GraphWatch()
        n = self.watch.node
        self.pubs = {"info": n.create_publisher(CameraInfo, f"{ns}/camera/camera_info", reliable_qos(10)),
                     "pose": n.create_publisher(PoseStamped, f"{ns}/pose", reliable_qos(10)),
                     "image": n.create_publisher(Image, f"{ns}/camera/image_raw", sensor_data_qos(1))}
        self.lock = threading.Lock()
        self.answers: dict[int, int] = {}          # image stamp -> wall clock ns at arrival
        n.create_subscription(PointCloud2, f"{ns}/atr/detections", self._on_detections, reliable_qos(50))

    def _on_detections(self, msg) -> None:
        from atr_ros.interfaces.convert import stamp_to_ns
        now = time.time_ns()
        with self.lock:
            self.answers.setdefault(stamp_to_ns(msg.header.stamp), now)

    def matched(self) -> bool:
        return all(p.get_subscription_count() > 0 for p in self.pubs.values())

    def send(self, k: int) -> int:
        """Frame k (looped), stamped now; the stamp."""
        from atr_ros.interfaces.convert import ns_to_stamp
        info, pose, image = self.frames[k % len(self.frames)]
        stamp_ns = time.time_ns()
        stamp = ns_to_stamp(stamp_ns)
        for msg in (info, pose, image):
            msg.header.stamp = stamp
        self.t0_ns = stamp_ns if self.t0_ns is None else self.t0_ns
        elapsed_s = (stamp_ns - self.t0_ns) / 1e9
        if self.yaw_rate:
            turned = yawed(self.poses[k % len(self.frames)], self.yaw_rate * elapsed_s)
            o = pose.pose.orientation
            o.x, o.y, o.z, o.w = turned
        if self.climb_rate:
            pose.pose.position.z = self.heights[k % len(self.frames)] + climbed(self.climb_rate * elapsed_s)
        self.pubs["info"].publish(info)
        self.pubs["pose"].publish(pose)
        self.pubs["image"].publish(image)
        return stamp_ns

    def answered(self, stamps) -> dict[int, int]:
        with self.lock:
            return {s: self.answers[s] for s in stamps if s in self.answers}

    def any_answer(self) -> bool:
        with self.lock:
            return bool(self.answers)

    def close(self) -> None:
        self.watch.close()


def yawed(q: tuple[float, float, float, float], angle: float) -> tuple[float, float, float, float]:
    """The orientation (x, y, z, w) turned by `angle` radians about the world's vertical (the
    Hamilton product of that turn's quaternion and q)."""
    x, y, z, w = q
    s, c = math.sin(angle / 2.0), math.cos(angle / 2.0)
    return (c * x - s * y, c * y + s * x, c * z + s * w, c * w - s * z)


def climbed(distance: float, span: float = CLIMB_SPAN_M) -> float:
    """Height above the start after travelling `distance` metres up and down between 0 and
    `span` (a triangle wave: up to span, down to 0, up again)."""
    return span - abs(math.fmod(distance, 2.0 * span) - span)


def run_live_benchmark(bag: str, rate: float = 10.0, seconds: float = 20.0, ns: str | None = None,
                       params: str | None = None, targets: str | None = None, progress=None,
                       yaw_rate: float = 0.0, climb_rate: float = 0.0) -> dict:
    """The numbers of `atr bench --live` (module docstring). Raises BagError, ValueError (a bag
    without usable frames) or RuntimeError (the detector did not start or answer)."""
    import numpy as np

    from atr_ros.tools.procs import ProcessGroup, rss_summary, venv_bin
    ns, frames = bag_frames(bag, ns)
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    cmd = [venv_bin("detector"), "--ros-args", "-r", f"__ns:={ns}"]
    if params:
        cmd += ["--params-file", params]
    if targets:
        cmd += ["-p", f"targets_file:={os.path.abspath(targets)}"]
    say = progress or (lambda text: None)
    with tempfile.TemporaryDirectory(prefix="atr-bench-live-") as work:
        env["ROS_LOG_DIR"] = os.path.join(work, "roslog")
        with ProcessGroup(os.path.join(work, "logs"), env=env) as procs:
            procs.start("detector", cmd)
            if not procs.wait_for_log("detector", "detector ready", START_S):
                raise RuntimeError(f"the detector did not start:\n{procs.procs['detector'].tail(20)}")
            driver = LiveDriver(ns, frames, yaw_rate, climb_rate)
            try:
                end = time.monotonic() + START_S
                while not driver.matched():
                    if time.monotonic() > end or not procs.procs["detector"].alive():
                        raise RuntimeError("the detector did not subscribe to the frames")
                    time.sleep(0.05)
                period = 1.0 / rate
                say(f"warming up: frames at {rate:g} Hz until the first detections come back")
                k = 0
                t0 = time.monotonic()
                while not driver.any_answer():          # every answer so far is to a warm-up frame
                    if time.monotonic() - t0 > FIRST_ANSWER_S or not procs.procs["detector"].alive():
                        raise RuntimeError(f"no detections within {FIRST_ANSWER_S:g} s:\n"
                                           f"{procs.procs['detector'].tail(20)}")
                    driver.send(k)
                    k += 1
                    time.sleep(period)
                warmup_s = time.monotonic() - t0
                say(f"measuring for {seconds:g} s")
                detector = procs.procs["detector"]
                stamps, rss = [], []
                start = time.monotonic()
                next_sample = 0.0
                n_total = int(round(seconds * rate))
                for i in range(n_total):
                    delay = start + i * period - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                    stamps.append(driver.send(k + i))
                    elapsed = time.monotonic() - start
                    if elapsed >= next_sample:
                        next_sample = elapsed + RSS_SAMPLE_S
                        rss.append((round(elapsed, 1), detector.rss_kib()))
                sent_s = time.monotonic() - start
                rss.append((round(sent_s, 1), detector.rss_kib()))
                time.sleep(TAIL_S)
                answers = driver.answered(stamps)
                alive = procs.procs["detector"].alive()
            finally:
                driver.close()
    lat = np.array(sorted((answers[s] - s) / 1e6 for s in answers))

    def pct(q):
        return float(np.percentile(lat, q)) if len(lat) else float("nan")
    return {"bag": str(bag), "namespace": ns, "frames_in_bag": len(frames), "params": params, "targets": targets,
            "rate_hz": rate, "seconds": seconds, "yaw_rate_deg_s": yaw_rate,
            "climb_rate_m_s": climb_rate,
            "sent_rate_hz": len(stamps) / sent_s if sent_s > 0 else float("nan"),
            "warmup_s": warmup_s, "sent": len(stamps), "answered": len(answers),
            "processed_share": len(answers) / len(stamps) if stamps else 0.0,
            "latency_ms": {"median": pct(50), "p95": pct(95), "p99": pct(99),
                           "max": float(lat.max()) if len(lat) else float("nan")},
            "detector_alive": alive, "detector_rss": rss_summary(rss, RSS_SETTLE_S), "detector_rss_samples": rss,
            "cpus": os.cpu_count(),
            "load_average": [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else None}


def format_table(r: dict) -> str:
    lat = r["latency_ms"]
    m = r.get("detector_rss")
    rss_lines = [f"detector RSS over the window (from {RSS_SETTLE_S:g} s): first {m['first_kib'] / 1024:.1f} MiB, "
                 f"last {m['last_kib'] / 1024:.1f} MiB, largest {m['max_kib'] / 1024:.1f} MiB "
                 f"({m['change_percent']:+.1f} %, {m['samples']} samples)"] if m else []
    return "\n".join([
        f"atr bench --live {r['bag']}: {r['namespace']} ({r['frames_in_bag']} frames looped"
        + (f", the pose turning {r['yaw_rate_deg_s']:g} deg/s" if r.get("yaw_rate_deg_s") else "")
        + (f", climbing and descending {CLIMB_SPAN_M:g} m at {r['climb_rate_m_s']:g} m/s"
           if r.get("climb_rate_m_s") else "")
        + f") to a detector process over DDS, params {r['params'] or '(defaults)'}",
        f"sent {r['sent']} images at {r['sent_rate_hz']:.1f} Hz for {r['seconds']:g} s (after {r['warmup_s']:.1f} s "
        f"of warm-up); answered {r['answered']} ({100 * r['processed_share']:.0f} % processed, the rest dropped "
        f"as superseded)",
        f"image stamp -> detections received: median {lat['median']:.1f} ms, p95 {lat['p95']:.1f}, "
        f"p99 {lat['p99']:.1f}, max {lat['max']:.1f} ms; load average {r['load_average']}"] + rss_lines)


def main_live(args) -> int:
    from atr_ros.bag import BagError
    if args.rate <= 0 or args.seconds <= 0:
        print("atr bench: --rate and --seconds must be positive", file=sys.stderr)
        return 2
    if not math.isfinite(args.yaw_rate):
        print("atr bench: --yaw-rate must be a finite number of degrees a second", file=sys.stderr)
        return 2
    if not (math.isfinite(args.climb_rate) and args.climb_rate >= 0):
        print("atr bench: --climb-rate must be a finite, non-negative number of metres a second", file=sys.stderr)
        return 2
    try:
        result = run_live_benchmark(args.bag, args.rate, args.seconds, (args.ns or [None])[0], args.params,
                                    args.targets, progress=None if args.quiet else
                                    (lambda text: print(f"atr bench --live: {text}", file=sys.stderr)),
                                    yaw_rate=args.yaw_rate, climb_rate=args.climb_rate)
    except (BagError, ValueError, OSError, RuntimeError) as e:
        print(f"atr bench: {e}", file=sys.stderr)
        return 1
    import json
    print(json.dumps(result, indent=2) if args.json else format_table(result))
    return 0 if result["detector_alive"] else 1
