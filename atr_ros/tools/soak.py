"""`atr soak [--minutes 10] [--rate 30] [--malformed 0.05] [--future-per-minute 1] [-o REPORT.json]`

A long-run check of the nodes (a benchmark, not a test): a real `detector` (/uav1) and a real
`fusion` process, both with the shipped params files, fed over DDS at RATE Hz for MINUTES:

- /uav1: the images, camera_info and poses of a small simulated scene (a nadir UAV hovering
  8 m over a box and a sphere, 80x60 so that the detector keeps up, looped, stamped now), for
  the detector;
- /uav2: detections of the same two targets (as a second UAV would publish them) with its pose
  and camera_info, straight to the fusion;
- interleaved, a fraction MALFORMED of extra messages that are wrong in one way each (an image
  whose step does not fit, an unsupported encoding, truncated pixels, a NaN quaternion, a zero
  focal length, a detections cloud with missing fields, truncated data, another frame, NaN scores);
- FUTURE per minute a /uav2 detections frame stamped in 2038 (the fusion must refuse it).

It samples the resident memory (VmRSS) of both processes every `--sample` seconds and reports
first (after the warm-up), last and largest RSS per process, the messages in and out, the
refusals the nodes counted, and whether the fused map is intact: the declared targets at the
end are those declared after the warm-up (same track ids, within 0.5 m) and the fused stamps
are the wall clock's. Exit status 0 when no process died and the map is intact.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from atr_ros.outputs import atomic_file
from atr_ros.paths import config_path
from atr_ros.tools.procs import ProcessGroup, rss_summary, venv_bin

if TYPE_CHECKING:       # annotations only: the heavy modules load when a command runs
    import numpy as np

SCENE = """\
name: soak
description: a nadir UAV hovering over a box and a sphere (the soak benchmark's scene)
seed: 3
frames: 30
ground: {material: grass}
targets:
  - {class: box, position: [-2.0, 0.5], yaw_deg: 20}
  - {class: sphere, position: [3.0, 1.0]}
sensor: {noise_std: 0.01, blur_sigma_px: 0.5}
uavs:
  - name: uav1
    camera: {width: 80, height: 60, hfov_deg: 60, rate_hz: 30}
    trajectory: {type: straight, start: [0, 0], heading_deg: 90, speed: 0.0, altitude: 8}
"""
WARMUP_S = 30.0
FUTURE_STAMP_NS = 2147483647 * 10**9


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="atr soak", description=__doc__.split("\n\n")[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, default=10.0, help="how long to feed the nodes (default 10)")
    p.add_argument("--rate", type=float, default=30.0, help="frames per second per input (default 30)")
    p.add_argument("--malformed", type=float, default=0.05, help="extra malformed messages per frame (default 0.05)")
    p.add_argument("--future-per-minute", type=float, default=1.0, help="frames stamped in 2038 per minute (default 1)")
    p.add_argument("--sample", type=float, default=5.0, help="seconds between RSS samples (default 5)")
    p.add_argument("-o", "--output", help="write the figures as JSON here")
    args = p.parse_args(argv)
    for name, lo, hi in (("minutes", 0.5, 24 * 60.0), ("rate", 0.1, 200.0), ("malformed", 0.0, 1.0),
                         ("future_per_minute", 0.0, 60.0), ("sample", 0.5, 600.0)):
        v = getattr(args, name)
        if not (math.isfinite(v) and lo <= v <= hi):
            p.error(f"--{name.replace('_', '-')} must be in [{lo:g}, {hi:g}], got {v}")
    return args


@dataclass
class Counts:
    sent: dict = field(default_factory=dict)
    malformed: dict = field(default_factory=dict)
    detections_in: int = 0
    fused_in: int = 0


class Driver:
    """The soak's own node (the demo's GraphWatch: a private context spun on a thread, keeping
    every node's latest /diagnostics status): publishes the inputs, counts the detector's
    detections and keeps the latest fused map."""

    def __init__(self, frames, camera_info, targets_xy):
        import threading
        from geometry_msgs.msg import PoseStamped
        from sensor_msgs.msg import CameraInfo, Image, PointCloud2

        from atr_ros.interfaces.qos import reliable_qos, sensor_data_qos
        from atr_ros.tools.demo import GraphWatch
        self.frames, self.camera_info, self.targets_xy = frames, camera_info, targets_xy
        self.watch = GraphWatch()
        n = self.watch.node
        self.pubs = {
            "image": n.create_publisher(Image, "/uav1/camera/image_raw", sensor_data_qos(1)),
            "info": n.create_publisher(CameraInfo, "/uav1/camera/camera_info", reliable_qos(10)),
            "pose": n.create_publisher(PoseStamped, "/uav1/pose", reliable_qos(10)),
            "det2": n.create_publisher(PointCloud2, "/uav2/atr/detections", reliable_qos(10)),
            "info2": n.create_publisher(CameraInfo, "/uav2/camera/camera_info", reliable_qos(10)),
            "pose2": n.create_publisher(PoseStamped, "/uav2/pose", reliable_qos(10)),
        }
        self.lock = threading.Lock()
        self.counts = Counts()
        self.fused = None                      # (stamp_ns, records) of the latest fused map
        n.create_subscription(PointCloud2, "/uav1/atr/detections", self._on_detections, reliable_qos(50))
        n.create_subscription(PointCloud2, "/atr/fused", self._on_fused, reliable_qos(10))

    def _on_detections(self, msg):
        with self.lock:
            self.counts.detections_in += 1

    def _on_fused(self, msg):
        from atr_ros.core.records import FUSED_DTYPE
        from atr_ros.interfaces.convert import pointcloud2_to_records, stamp_to_ns
        recs = pointcloud2_to_records(msg, FUSED_DTYPE)
        with self.lock:
            self.counts.fused_in += 1
            self.fused = (stamp_to_ns(msg.header.stamp), recs)

    def matched(self) -> bool:
        return all(self.pubs[k].get_subscription_count() > 0 for k in ("image", "info", "pose", "det2"))

    def _count(self, what: str, malformed: bool = False) -> None:
        d = self.counts.malformed if malformed else self.counts.sent
        d[what] = d.get(what, 0) + 1

    # --- one tick ------------------------------------------------------------------------------
    def send_frame(self, k: int, stamp_ns: int) -> None:
        from atr_ros.interfaces.convert import make_header, ns_to_stamp, records_to_pointcloud2
        image, pose = self.frames[k % len(self.frames)]
        stamp = ns_to_stamp(stamp_ns)
        for msg in (image, pose, self.camera_info):
            msg.header.stamp = stamp
        self.pubs["info"].publish(self.camera_info)
        self.pubs["pose"].publish(pose)
        self.pubs["info2"].publish(self.camera_info)
        self.pubs["pose2"].publish(pose)
        self.pubs["image"].publish(image)
        self.pubs["det2"].publish(records_to_pointcloud2(self.uav2_detections(), make_header(stamp_ns, "map")))
        for what in ("image", "camera_info", "pose", "uav2_detections"):
            self._count(what)

    def uav2_detections(self) -> np.ndarray:
        import numpy as np
        from atr_ros.core.records import DETECTION_DTYPE
        d = np.zeros(len(self.targets_xy), DETECTION_DTYPE)
        for rec, (x, y, cls) in zip(d, self.targets_xy):
            rec["x"], rec["y"], rec["z"] = x, y, 0.0
            rec["u"] = rec["v"] = 30.0
            rec["z1"], rec["z2"] = 0.9, 0.97
            rec["score"] = 0.5 * (0.9 + 0.97)
            rec["class_id"], rec["declared"] = cls, 1
        return d

    def send_future(self) -> None:
        from atr_ros.interfaces.convert import make_header, records_to_pointcloud2
        self.pubs["det2"].publish(records_to_pointcloud2(self.uav2_detections(), make_header(FUTURE_STAMP_NS, "map")))
        self._count("future_stamped")

    def send_malformed(self, kind: int, stamp_ns: int) -> None:
        """One message that is wrong in the `kind`-th way (cycled)."""
        import numpy as np
        import copy

        from atr_ros.interfaces.convert import make_header, records_to_pointcloud2
        image, pose = self.frames[0]
        header = make_header(stamp_ns, "map")
        kinds = ("image_step", "image_encoding", "image_truncated", "pose_nan", "camera_info_zero_f",
                 "detections_fields", "detections_truncated", "detections_frame", "detections_nan")
        what = kinds[kind % len(kinds)]
        if what.startswith("image"):
            msg = copy.deepcopy(image)
            msg.header.stamp = header.stamp
            if what == "image_step":
                msg.step = msg.step - 1
            elif what == "image_encoding":
                msg.encoding = "yuv422"
            else:
                msg.data = bytes(msg.data)[: len(msg.data) // 2]
            self.pubs["image"].publish(msg)
        elif what == "pose_nan":
            msg = copy.deepcopy(pose)
            msg.header.stamp = header.stamp
            msg.pose.orientation.w = float("nan")
            self.pubs["pose"].publish(msg)
        elif what == "camera_info_zero_f":
            msg = copy.deepcopy(self.camera_info)
            msg.header.stamp = header.stamp
            msg.k = [0.0] * 9
            self.pubs["info"].publish(msg)
        else:
            d = self.uav2_detections()
            if what == "detections_nan":
                d["score"] = d["z1"] = d["z2"] = np.nan
            msg = records_to_pointcloud2(d, header if what != "detections_frame" else make_header(stamp_ns, "elsewhere"))
            if what == "detections_fields":
                msg.fields = msg.fields[:3]
            elif what == "detections_truncated":
                msg.data = bytes(msg.data)[:-7]
            self.pubs["det2"].publish(msg)
        self._count(what, malformed=True)

    def snapshot(self):
        statuses = self.watch.latest_statuses()
        with self.lock:
            return (self.fused, statuses, Counts(dict(self.counts.sent), dict(self.counts.malformed),
                                                 self.counts.detections_in, self.counts.fused_in))

    def close(self):
        self.watch.close()


def scene_frames(work: str):
    """(frames [(Image, PoseStamped)], CameraInfo, [(x, y, class_id)] of the targets)."""
    from atr_ros.bag.reader import BagReader
    from atr_ros.core.models import load_targets
    from atr_ros.sim.scenario import load_scenario
    from atr_ros.sim.simulator import simulate
    path = os.path.join(work, "soak.yaml")
    with open(path, "w") as f:
        f.write(SCENE)
    bag = os.path.join(work, "soak.mcap")
    simulate(load_scenario(path), bag, progress=False)
    images, poses, info = {}, {}, None
    with BagReader(bag) as r:
        for topic, msg, t in r.decoded(["/uav1/camera/image_raw", "/uav1/pose", "/uav1/camera/camera_info"]):
            if topic.endswith("image_raw"):
                images[t] = msg
            elif topic.endswith("pose"):
                poses[t] = msg
            else:
                info = msg
    frames = [(images[t], poses[t]) for t in sorted(images) if t in poses]
    names = [m.name for m in load_targets(config_path("targets.yaml"))]
    targets = [(-2.0, 0.5, names.index("box")), (3.0, 1.0, names.index("sphere"))]
    return frames, info, targets


def declared(fused) -> dict[int, tuple[float, float]]:
    if fused is None:
        return {}
    recs = fused[1]
    return {int(r["track_id"]): (float(r["x"]), float(r["y"])) for r in recs[recs["declared"] == 1]}


def run(args) -> dict:
    import numpy as np
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["PYTHONUNBUFFERED"] = "1"
    rng = np.random.default_rng(7)
    with tempfile.TemporaryDirectory(prefix="atr-soak-") as work:
        env["ROS_LOG_DIR"] = os.path.join(work, "roslog")
        frames, info, targets = scene_frames(work)
        with ProcessGroup(os.path.join(work, "logs"), env=env) as procs:
            procs.start("detector", [venv_bin("detector"), "--ros-args", "-r", "__ns:=/uav1",
                                     "--params-file", config_path("detector.yaml")])
            procs.start("fusion", [venv_bin("fusion"), "--ros-args", "--params-file", config_path("fusion.yaml")])
            for name, text in (("detector", "detector ready"), ("fusion", "fusion ready")):
                if not procs.wait_for_log(name, text, 60.0):
                    raise RuntimeError(f"{name} did not start:\n{procs.procs[name].tail(20)}")
            driver = Driver(frames, info, targets)
            try:
                end = time.monotonic() + 30.0
                while not driver.matched():
                    if time.monotonic() > end:
                        raise RuntimeError("the detector and the fusion did not subscribe within 30 s")
                    time.sleep(0.1)
                return _feed(args, procs, driver, rng)
            finally:
                driver.close()


def _feed(args, procs, driver: Driver, rng) -> dict:
    period_ns = int(1e9 / args.rate)
    total = int(args.minutes * 60 * args.rate)
    future_every = int(60 * args.rate / args.future_per_minute) if args.future_per_minute > 0 else 0
    watched = {n: procs.procs[n] for n in ("detector", "fusion")}
    samples: dict[str, list] = {n: [] for n in watched}
    t0 = time.monotonic_ns()
    next_sample, reference, kind = 0.0, None, 0
    died = None
    for k in range(total):
        due = t0 + k * period_ns
        delay = due - time.monotonic_ns()
        if delay > 0:
            time.sleep(delay / 1e9)
        driver.send_frame(k, time.time_ns())
        if rng.uniform() < args.malformed:
            driver.send_malformed(kind, time.time_ns())
            kind += 1
        if future_every and k % future_every == future_every // 2:
            driver.send_future()
        elapsed = (time.monotonic_ns() - t0) / 1e9
        if elapsed >= next_sample:
            next_sample = elapsed + args.sample
            for n, proc in watched.items():
                samples[n].append((round(elapsed, 1), proc.rss_kib()))
            dead = [n for n in watched if not watched[n].alive()]
            if dead:
                died = dead
                break
            if reference is None and elapsed >= WARMUP_S:
                reference = declared(driver.snapshot()[0])
    time.sleep(3.0)                              # the last frames through, two diagnostics periods
    fused, statuses, counts = driver.snapshot()
    final = declared(fused)
    intact = bool(reference) and set(reference) <= set(final) and all(
        math.hypot(final[i][0] - reference[i][0], final[i][1] - reference[i][1]) < 0.5 for i in reference)
    fresh = fused is not None and abs(fused[0] - time.time_ns()) < 60 * 10**9
    rss = {n: r for n, r in ((n, rss_summary(s, WARMUP_S)) for n, s in samples.items()) if r is not None}
    fusion_uav2 = statuses.get("atr_ros fusion: /uav2", {})
    detector = next((v for k, v in statuses.items() if k.startswith("atr_ros detector")), {})
    return {"minutes": args.minutes, "rate_hz": args.rate, "frames": k + 1, "died": died,
            "sent": counts.sent, "malformed_sent": counts.malformed,
            "detections_from_detector": counts.detections_in, "fused_messages": counts.fused_in,
            "detector": {key: v for key, v in detector.items() if key.startswith(("frames_", "skipped", "rejected", "dropped"))},
            "fusion_uav2": {key: v for key, v in fusion_uav2.items() if key.startswith(("frames_fused", "refused", "rejected", "invalid", "messages"))},
            "fusion_uav1": {key: v for key, v in statuses.get("atr_ros fusion: /uav1", {}).items()
                            if key.startswith(("frames_fused", "refused", "rejected", "messages"))},
            "fused_map": {"declared_after_warmup": len(reference or {}), "declared_at_end": len(final),
                          "intact": intact, "stamp_is_now": fresh},
            "rss": rss, "rss_samples": samples}


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    try:
        res = run(args)
    except RuntimeError as e:
        print(f"atr soak: {e}", file=sys.stderr)
        return 1
    for n, r in res["rss"].items():
        print(f"{n}: RSS first {r['first_kib'] / 1024:.1f} MiB, last {r['last_kib'] / 1024:.1f} MiB, max "
              f"{r['max_kib'] / 1024:.1f} MiB ({r['change_percent']:+.2f} %)")
    print(f"frames sent {res['frames']} per input; malformed {sum(res['malformed_sent'].values())}; "
          f"future-stamped {res['sent'].get('future_stamped', 0)}; detections from the detector "
          f"{res['detections_from_detector']}; fused messages {res['fused_messages']}")
    print(f"detector: {res['detector']}")
    print(f"fusion /uav1: {res['fusion_uav1']}; /uav2: {res['fusion_uav2']}")
    print(f"fused map: {res['fused_map']}" + (f"; died: {res['died']}" if res["died"] else ""))
    if args.output:
        with atomic_file(args.output) as f:
            json.dump(res, f, indent=1)
    ok = not res["died"] and res["fused_map"]["intact"] and res["fused_map"]["stamp_is_now"]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
