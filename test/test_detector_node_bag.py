"""End to end over DDS, each part its own process: `atr play` publishes simulated thesis scenes,
one `detector` per UAV namespace detects, `atr record` subscribes to the detections. The
recorded detections find the simulator's ground truth, and they equal, byte for byte, what
`atr detect` computes offline from the same bag with the same params file.

The bag is played one frame at a time (the next when every detector has published the last), so
every frame is processed live whatever the machine's load; latest-frame dropping under overload
is tested in test_detector_node.py.
"""
from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
import pytest

from atr_ros.bag.reader import BagReader
from atr_ros.bag.writer import BagWriter
from atr_ros.core.models import load_targets
from atr_ros.baselines.frames import TruthBag, read_detections
from atr_ros.interfaces.convert import stamp_to_ns
from atr_ros.paths import config_path
from atr_ros.tools.procs import ProcessGroup, venv_bin

from ros_peer import SpinningNode
from test_detector_support import ros_env

#: the thesis-like scenarios (config/scenarios): a single box (3.1.1), an unknown number of
#: boxes beside runway stripes (3.1.2, Figs. 3.7/3.8), spheres and a truck (3.2, Fig. 3.9);
#: each becomes one UAV namespace
SCENARIOS = ("single_box", "boxes_stripe", "spheres_truck")
FRAMES = 3
#: plays of one frame before the test gives up on it (an image is lost now and then, see below)
PLAY_ATTEMPTS = 5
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


class DetectorListener(SpinningNode):
    """Header stamps seen on the detectors' `atr/detections` and their latest /diagnostics
    counters, per namespace (to know when a frame has been received and processed)."""

    def __init__(self, namespaces):
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import PointCloud2

        from atr_ros.interfaces.qos import diagnostics_qos, reliable_qos
        super().__init__("detector_bag_test_listener")
        self.lock = threading.Lock()
        self.seen: dict[str, set[int]] = {n: set() for n in namespaces}
        self.counters: dict[str, dict[str, str]] = {n: {} for n in namespaces}
        for n in namespaces:
            self.node.create_subscription(PointCloud2, f"/{n}/atr/detections",
                                          lambda m, n=n: self._on_detections(n, m), reliable_qos(50))
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, diagnostics_qos())
        self.start()

    def _on_detections(self, ns, msg):
        with self.lock:
            self.seen[ns].add(stamp_to_ns(msg.header.stamp))

    def _on_diagnostics(self, msg):
        from atr_ros.nodes.diagnostics import status_values
        for st in msg.status:
            ns = st.hardware_id.strip("/")
            if ns in self.counters and st.name.endswith("/detector"):
                with self.lock:
                    self.counters[ns] = status_values(st)

    def counter(self, ns: str, key: str) -> int:
        with self.lock:
            return int(self.counters[ns].get(key, 0))

    def skipped(self, ns: str) -> int:
        """Frames the detector skipped so far, all reasons (caller holds the lock)."""
        return sum(int(v) for k, v in self.counters[ns].items() if k.startswith("skipped."))

    def wait(self, done, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self.lock:
                if done():
                    return True
            time.sleep(0.05)
        with self.lock:
            return done()


def frame_offsets(bag) -> list[tuple[int, float]]:
    """(stamp, seconds after the bag's first message) of every image, the same in every
    namespace (the scenarios share their clock)."""
    with BagReader(bag) as r:
        per_ns = {n: sorted(stamp_to_ns(m.header.stamp) for _, m, _ in r.decoded(topics=[f"/{n}/camera/image_raw"]))
                  for n in SCENARIOS}
        start = r.start_ns
    stamps = per_ns[SCENARIOS[0]]
    assert all(v == stamps for v in per_ns.values()), per_ns
    return [(s, (s - start) / 1e9) for s in stamps]


@pytest.fixture(scope="module")
def live_and_offline(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("detector_bag")
    bag = merge_scenarios(tmp)
    targets = tmp / "targets.yaml"
    targets.write_text(TARGETS)
    recorded, offline = tmp / "recorded.mcap", tmp / "offline.mcap"
    topics = [f"/{n}/atr/detections" for n in SCENARIOS]
    frames = frame_offsets(bag)
    replays: list[str] = []
    # `atr play` exits right after its last message; with Fast DDS' default asynchronous
    # publication a message still queued then is never sent (a fresh player lost its image and
    # camera_info in 4 of 28 one-frame plays here, none of 12 with synchronous publication)
    play_env = {**ros_env(tmp), "RMW_FASTRTPS_PUBLICATION_MODE": "SYNCHRONOUS"}
    with ProcessGroup(tmp / "logs", env=ros_env(tmp)) as procs, ProcessGroup(tmp / "logs", env=play_env) as players, \
            DetectorListener(SCENARIOS) as listener:
        # the offline run needs no DDS: it works through the same bag meanwhile
        procs.start("offline", [venv_bin("atr"), "detect", str(bag), "-o", str(offline), "--params", PARAMS,
                                "--targets", str(targets), "--quiet"])
        procs.start("record", [venv_bin("atr"), "record", "-o", str(recorded), *topics])
        for n in SCENARIOS:
            procs.start(n, [venv_bin("detector"), "--ros-args", "-r", f"__ns:=/{n}", "--params-file", PARAMS,
                            "-p", f"targets_file:={targets}", "-p", "diagnostics_period:=0.2",
                            # a new player's reliable pose/camera_info can reach a detector well
                            # after its image: sent before the reader knew the writer, they come
                            # again with a later heartbeat; wait the longest pose_wait allows
                            "-p", "pose_wait:=2.0"])
        for n in SCENARIOS:
            assert procs.wait_for_log(n, "detector ready", 60), procs.procs[n].tail()
        assert procs.wait_for_log("record", "recording to", 30), procs.procs["record"].tail()
        # One frame at a time, the next when every detector has published the last: each frame
        # is then processed live, as offline, whatever the machine's load (a fixed play rate
        # drops frames on a busy machine, and a detector's results may depend on the frames it
        # saw before (held templates), or wastes time on an idle one). A best-effort image can
        # still be lost on the way, and a frame whose pose or camera_info came too late is
        # skipped: when the detector's frames_received does not move, or its skipped frames do,
        # the frame is played again. Each frame after the first is played with a second of lead
        # time (half speed from half a second before it), so the new player's writers are
        # discovered by the detectors' readers before its image is sent (DDS drops a sample from
        # a writer its reader does not know yet).
        for k, (stamp, offset) in enumerate(frames):
            pending = list(SCENARIOS)
            for attempt in range(PLAY_ATTEMPTS):
                before = {n: listener.counter(n, "frames_received") for n in pending}
                with listener.lock:
                    skipped = {n: listener.skipped(n) for n in pending}
                inputs = [f"/{n}/{t}" for n in pending for t in ("camera/image_raw", "camera/camera_info", "pose")]
                play = players.start(f"play{k}.{attempt}", [
                    venv_bin("atr"), "play", str(bag), "--start", f"{max(0.0, offset - 0.5):.3f}",
                    "--duration", "0.51", "--rate", "0.5", "--topics", *inputs, "--wait-for-subscribers", "30",
                    "--ack-timeout", "5", "--no-progress"])
                play.popen.wait(timeout=60)
                assert play.popen.returncode == 0, play.tail()
                listener.wait(lambda: all(listener.counters[n] and int(listener.counters[n]["frames_received"])
                                          > before[n] or stamp in listener.seen[n] for n in pending), 3.0)
                received = [n for n in pending if listener.counter(n, "frames_received") > before[n]]
                assert listener.wait(lambda: all(stamp in listener.seen[n] or listener.skipped(n) > skipped[n]
                                                 for n in received), 90), \
                    f"frame {k}: no detections from {[n for n in received if stamp not in listener.seen[n]]}"
                pending = [n for n in pending if stamp not in listener.seen[n]]
                if not pending:
                    break
                replays.extend(f"{n} frame {k}" for n in pending)
            assert not pending, f"frame {k} never reached {pending}"
        for n in SCENARIOS:
            assert procs.procs[n].alive(), procs.procs[n].tail(40)
        listener.wait(lambda: all(int(listener.counters[n].get("frames_processed", 0)) >= len(frames)
                                  for n in SCENARIOS), 3.0)
        keys = ("frames_received", "frames_processed", "frames_dropped", "frame_time_ms_mean", "frame_time_ms_max")
        with listener.lock:
            counters = {n: {k: listener.counters[n].get(k) for k in keys} for n in SCENARIOS}
        time.sleep(0.5)        # the recorder has the last messages (reliable) by now; let it write
        assert procs.stop("record") == 0, procs.procs["record"].tail()
        offline_rc = procs.procs["offline"].popen.wait(timeout=300)
        assert offline_rc == 0, procs.procs["offline"].tail()
    print(f"\nlive detectors: {counters}; images played again: {replays or 'none'}")
    truth = {key: frame.truth for key, frame in TruthBag(str(bag)).frames.items()}
    return targets, read_detections(str(recorded)), read_detections(str(offline)), truth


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
    assert set(live) == set(offline)                        # and so did the live detectors
    for key, dets in live.items():
        assert dets.tobytes() == offline[key].tobytes(), key
