"""End to end over DDS, each part its own process: `atr play` publishes simulated thesis scenes,
one `detector` per UAV namespace detects, `atr record` subscribes to the detections. The
recorded detections find the simulator's ground truth, and they equal, byte for byte, what
`atr detect` computes offline from the same bag with the same params file.
"""
from __future__ import annotations

import dataclasses
import subprocess
import threading
import time

import numpy as np
import pytest

from atr_ros.bag.reader import BagReader
from atr_ros.bag.writer import BagWriter
from atr_ros.core.models import load_targets
from atr_ros.core.records import DETECTION_DTYPE, GROUND_TRUTH_DTYPE
from atr_ros.nodes.convert import pointcloud2_to_records, stamp_to_ns
from atr_ros.paths import config_path
from atr_ros.tools.procs import ProcessGroup, venv_bin

from test_detector_support import ros_env

#: the thesis-like scenarios (config/scenarios): a single box (3.1.1), an unknown number of
#: boxes beside runway stripes (3.1.2, Figs. 3.7/3.8), spheres and a truck (3.2, Fig. 3.9);
#: each becomes one UAV namespace
SCENARIOS = ("single_box", "boxes_stripe", "spheres_truck")
FRAMES = 3
PARAMS = config_path("detector.yaml")          # the shipped params file
#: the classes these scenarios hold (fewer classes: fewer templates to render on the first frame)
TARGETS = """targets:
  - {name: box, shape: box, size: [2.0, 2.0, 1.0]}
  - {name: sphere, shape: sphere, radius: 0.8}
  - {name: truck, shape: truck}
"""


def merge_scenarios(tmp) -> str:
    """One bag holding each scenario's /uav1 topics under the namespace /<scenario>."""
    from atr_ros.sim import load_scenario, simulate
    merged = tmp / "thesis.mcap"
    with BagWriter(merged) as w:
        for name in SCENARIOS:
            scenario = dataclasses.replace(load_scenario(config_path("scenarios", f"{name}.yaml")), frames=FRAMES)
            path = tmp / f"{name}.mcap"
            simulate(scenario, str(path), seed=None, progress=False)   # the scenario's own seed
            with BagReader(path) as r:
                topics = [t for t in r.topics if t.startswith("/uav1/")]
                for m in r.messages(topics=topics):
                    w.write_raw(f"/{name}" + m.topic[len("/uav1"):], m.type_name, m.data, m.log_time_ns,
                                offered_qos_profiles=r.offered_qos(m.topic), definition=r.schema(m.topic))
    return merged


def detections_by_frame(path) -> dict[tuple[str, int], np.ndarray]:
    out = {}
    with BagReader(path) as r:
        for topic, msg, _ in r.decoded(topics=[t for t in r.topics if t.endswith("/atr/detections")]):
            out[(topic[: -len("/atr/detections")], stamp_to_ns(msg.header.stamp))] = \
                pointcloud2_to_records(msg, DETECTION_DTYPE)
    return out


def truth_by_frame(path) -> dict[tuple[str, int], np.ndarray]:
    out = {}
    with BagReader(path) as r:
        for topic, msg, _ in r.decoded(topics=[t for t in r.topics if t.endswith("/ground_truth")]):
            out[(topic[: -len("/ground_truth")], stamp_to_ns(msg.header.stamp))] = \
                pointcloud2_to_records(msg, GROUND_TRUTH_DTYPE)
    return out


def score_frame(dets, truth, models, min_visible=0.5):
    """(targets, found, false alarms) of one frame. A target (visible >= min_visible) is found by
    a declared detection of its class within half its longer side + 1 m; a declared detection
    matching no target (of any visibility) is a false alarm."""
    declared = dets[dets["declared"] == 1]
    used = np.zeros(len(declared), bool)
    targets = found = 0
    for t in truth:
        cid = int(t["class_id"])
        gate = models[cid].longer_side / 2 + 1.0
        d = np.hypot(declared["x"] - t["x"], declared["y"] - t["y"])
        d[(declared["class_id"] != cid) | used] = np.inf
        hit = bool(len(d)) and d.min() <= gate
        if hit:
            used[int(np.argmin(d))] = True
        if t["visible"] >= min_visible:
            targets += 1
            found += hit
    return targets, found, int((~used).sum())


class StampListener:
    """Header stamps seen on some PointCloud2 topics (to know when the detectors are done)."""

    def __init__(self, topics):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import PointCloud2

        from atr_ros.nodes.qos import reliable_qos
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("detector_bag_test_listener", context=self.context)
        self.seen: dict[str, int] = {}
        for t in topics:
            self.node.create_subscription(PointCloud2, t, lambda m, t=t: self._on(t, m), reliable_qos(50))
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._run = True
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        while self._run and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def _on(self, topic, msg):
        self.seen[topic] = max(self.seen.get(topic, 0), stamp_to_ns(msg.header.stamp))
        self.last_arrival = time.monotonic()

    def wait_for(self, last: dict[str, int], timeout: float, quiet_s: float) -> None:
        """Until every topic has shown its `last` stamp, or nothing arrived for `quiet_s`
        (a best-effort image can be lost on a loaded machine), or `timeout`."""
        end = time.monotonic() + timeout
        self.last_arrival = time.monotonic()
        while time.monotonic() < end and time.monotonic() - self.last_arrival < quiet_s:
            if all(self.seen.get(t, -1) >= s for t, s in last.items()):
                return
            time.sleep(0.1)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._run = False
        self._thread.join(timeout=2.0)
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


@pytest.fixture(scope="module")
def live_and_offline(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("detector_bag")
    bag = merge_scenarios(tmp)
    targets = tmp / "targets.yaml"
    targets.write_text(TARGETS)
    recorded, offline = tmp / "recorded.mcap", tmp / "offline.mcap"
    topics = [f"/{n}/atr/detections" for n in SCENARIOS]
    with ProcessGroup(tmp / "logs", env=ros_env(tmp)) as procs, StampListener(topics) as listener:
        procs.start("record", [venv_bin("atr"), "record", "-o", str(recorded), *topics])
        for n in SCENARIOS:
            procs.start(n, [venv_bin("detector"), "--ros-args", "-r", f"__ns:=/{n}", "--params-file", PARAMS,
                            "-p", f"targets_file:={targets}"])
        for n in SCENARIOS:
            assert procs.wait_for_log(n, "detector ready", 60), procs.procs[n].tail()
        assert procs.wait_for_log("record", "recording to", 30), procs.procs["record"].tail()
        # half speed: a detector's first frame renders every template (seconds on a busy
        # machine); frames that arrive meanwhile are dropped, as latest-frame processing does
        inputs = [f"/{n}/{t}" for n in SCENARIOS for t in ("camera/image_raw", "camera/camera_info", "pose")]
        play = procs.start("play", [venv_bin("atr"), "play", str(bag), "--rate", "0.5", "--topics", *inputs,
                                    "--wait-for-subscribers", "30", "--no-progress"])
        play.popen.wait(timeout=120)
        assert play.popen.returncode == 0, play.tail()
        # the last frames may still be in the detectors: wait until each namespace's last stamp
        # has been published (the newest frame is never dropped), then give the recorder a moment
        with BagReader(bag) as r:
            last = {f"/{n}/atr/detections": max(stamp_to_ns(m.header.stamp) for _, m, _ in
                                               r.decoded(topics=[f"/{n}/camera/image_raw"])) for n in SCENARIOS}
        listener.wait_for(last, timeout=90, quiet_s=8)
        time.sleep(1.0)
        for n in SCENARIOS:
            assert procs.procs[n].alive(), procs.procs[n].tail(40)
        assert procs.stop("record") == 0, procs.procs["record"].tail()
    res = subprocess.run([venv_bin("atr"), "detect", str(bag), "-o", str(offline), "--params", PARAMS,
                          "--targets", str(targets), "--quiet"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    return targets, detections_by_frame(recorded), detections_by_frame(offline), truth_by_frame(bag)


def test_live_detections_find_the_ground_truth_targets(live_and_offline):
    targets_file, live, offline, truth = live_and_offline
    models = load_targets(str(targets_file))
    per_ns = {n: [0, 0, 0, 0] for n in SCENARIOS}      # frames, targets, found, false alarms
    for (ns, stamp), dets in live.items():
        for i, v in enumerate((1, *score_frame(dets, truth[(ns, stamp)], models))):
            per_ns[ns.strip("/")][i] += v
    frames, targets, found, false = (sum(v[i] for v in per_ns.values()) for i in range(4))
    print({n: f"Pd {v[2]}/{v[1]}, {v[3]} false alarms in {v[0]} frames" for n, v in per_ns.items()})
    for n, v in per_ns.items():
        assert v[0] >= 1, f"{n}: the detector published nothing"
        assert v[2] >= 0.75 * v[1], f"{n}: Pd {v[2]}/{v[1]}"
    assert found / targets >= 0.9, f"Pd {found}/{targets}"
    assert false / frames <= 0.2, f"{false} false alarms in {frames} frames"



def test_live_and_offline_detections_are_identical(live_and_offline):
    targets_file, live, offline, truth = live_and_offline
    assert len(offline) == len(SCENARIOS) * FRAMES          # offline processes every frame
    assert live and set(live) <= set(offline)
    for key, dets in live.items():
        assert dets.tobytes() == offline[key].tobytes(), key
