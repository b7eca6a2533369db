"""The swarm over DDS: three `detector` processes (namespaces /uav1..3), one `fusion` and
`atr play` of the simulated three-UAV bag. One detector is killed with SIGKILL mid-run: the
fusion keeps publishing, marks that UAV stale in /diagnostics, and its final fused targets
still match the ground truth."""
from __future__ import annotations

import dataclasses
import signal
import time

import numpy as np
import pytest
from test_fusion_helpers import FusionPeer, load_truth, ros_env

from sensor_msgs.msg import PointCloud2

from atr_ros.core.models import load_targets
from atr_ros.core.records import DETECTION_DTYPE
from atr_ros.interfaces.convert import pointcloud2_to_records, stamp_to_ns
from atr_ros.interfaces.qos import reliable_qos
from atr_ros.sim import simulate
from atr_ros.sim.scenario import load_scenario
from atr_ros.tools.procs import ProcessGroup, venv_bin

SWARM = "config/scenarios/swarm3.yaml"
#: swarm3's first seconds, played at a third of their speed so that three detectors keep up on two
#: cores busy with other tests too (more frames dropped leave the fusion fewer views of each target)
SWARM_SECONDS, PLAY_RATE = 5.0, 0.35
#: bag seconds played first, alone (each UAV's first frames: its detector renders its templates)
WARMUP_S = 1.0
#: frames each surviving UAV must have had fused after the kill (the orbiting /uav3 re-renders its
#: templates as its view turns: about one frame in three gets through on two shared cores)
MIN_FRAMES_AFTER = 1
STALE, OK = 3, 0
#: the final fused picture: at least this fraction of the targets present in the surviving UAVs'
#: frames (the detector alone finds 0.6-0.9 per frame, the tank in a few), at most this many false alarms
MIN_RECALL, MAX_FALSE_ALARMS = 0.5, 1
CONFIRMED_FRAMES = 3
KILLED = "/uav2"


@pytest.fixture(scope="module")
def swarm_bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("swarm_dds") / "swarm3.mcap"
    simulate(dataclasses.replace(load_scenario(SWARM), duration_s=SWARM_SECONDS), str(path), progress=False)
    return str(path)


def test_swarm_over_dds_survives_a_killed_detector(swarm_bag, tmp_path):
    truth, scenario = load_truth(swarm_bag)
    models = load_targets("config/targets.yaml")
    with ProcessGroup(tmp_path / "logs", env=ros_env(tmp_path)) as procs:
        procs.start("fusion", [venv_bin("fusion"), "--ros-args", "--params-file", "config/fusion.yaml",
                               "-p", "stale_timeout:=1.5", "-p", "publish_rate:=4.0"])
        for k in (1, 2, 3):
            procs.start(f"uav{k}", [venv_bin("detector"), "--ros-args", "-r", f"__ns:=/uav{k}",
                                    "--params-file", "config/detector.yaml"])
        for name in ("fusion", "uav1", "uav2", "uav3"):
            assert procs.wait_for_log(name, "ready", 60), procs.procs[name].tail()
        peer = FusionPeer("fusion_swarm_peer")
        received: dict = {}          # (ns, stamp) -> the detections of every frame the detectors published

        def on_detections(msg, ns):
            recs = pointcloud2_to_records(msg, DETECTION_DTYPE)
            with peer.lock:
                received[(ns, stamp_to_ns(msg.header.stamp))] = recs
        for k in (1, 2, 3):
            peer.node.create_subscription(PointCloud2, f"/uav{k}/atr/detections",
                                          lambda m, ns=f"/uav{k}": on_detections(m, ns), reliable_qos(depth=50))
        try:
            assert peer.wait_for(lambda p: {"/uav1", "/uav2", "/uav3"} <= set(p.statuses), 20.0), peer.statuses
            inputs = [f"/uav{k}/{t}" for k in (1, 2, 3) for t in ("camera/image_raw", "camera/camera_info", "pose")]

            def fused(p, ns):
                return int(p.statuses.get(ns, {}).get("frames_fused", 0))
            # warm-up: each UAV's first frame (its detector renders the templates of its view, ~3 s of CPU
            # each), then the rest of the bag at half speed so that three detectors keep up on two cores
            procs.start("warmup", [venv_bin("atr"), "play", swarm_bag, "--no-progress", "--wait-for-subscribers",
                                   "10", "--duration", str(WARMUP_S), "--topics", *inputs])
            assert peer.wait_for(lambda p: all(fused(p, f"/uav{k}") >= 1 for k in (1, 2, 3)), 60.0), peer.statuses
            procs.start("play", [venv_bin("atr"), "play", swarm_bag, "--no-progress", "--start", str(WARMUP_S),
                                 "--rate", str(PLAY_RATE), "--topics", *inputs])
            # kill /uav2's detector once it has fused some frames of the main run
            assert peer.wait_for(lambda p: fused(p, KILLED) >= 3, 30.0), peer.statuses.get(KILLED)
            at_kill = {ns: fused(peer, ns) for ns in ("/uav1", "/uav3")}
            procs.kill(KILLED.strip("/"), signal.SIGKILL)
            killed_at = time.monotonic()
            n_at_kill = len(peer.fused)
            st = peer.wait_for(lambda p: p.statuses.get(KILLED) if p.statuses[KILLED]["stale"] == "true" else None, 10.0)
            assert st is not None and st["level"] == STALE, peer.statuses.get(KILLED)
            frames_at_stale = int(st["frames_fused"])
            procs.procs["play"].popen.wait(timeout=60)
            time.sleep(2.0)
            # the fusion kept publishing the whole time, at about its rate
            elapsed = time.monotonic() - killed_at
            assert len(peer.fused) - n_at_kill >= 2.0 * elapsed, (len(peer.fused), n_at_kill, elapsed)
            assert procs.procs["fusion"].alive() and procs.procs["uav1"].alive() and procs.procs["uav3"].alive()
            others = {ns: peer.statuses[ns] for ns in ("/uav1", "/uav3")}
            # the surviving UAVs went on being fused after the kill
            assert all(int(s["frames_fused"]) >= at_kill[ns] + MIN_FRAMES_AFTER for ns, s in others.items()), \
                (at_kill, others)
            # nothing new from the dead detector: what the fusion took from it after calling it stale
            # can only be frames it had published before the kill, still queued (a busy machine
            # delivers the stale timer's turn before them), and it stays stale
            with peer.lock:
                published = sum(1 for ns, _ in received if ns == KILLED)
            assert frames_at_stale <= int(peer.statuses[KILLED]["frames_fused"]) <= published, \
                (frames_at_stale, peer.statuses[KILLED], published)
            assert peer.statuses[KILLED]["stale"] == "true", peer.statuses[KILLED]
            final = peer.latest_fused()[1]
        finally:
            peer.close()
    # the final fused targets against the truth: the targets present (visible >= 0.5) in the
    # frames the surviving detectors published (each a detection frame the fusion got; what only
    # the killed UAV saw in its few frames may rightly stay unconfirmed), matched once each by
    # class within the evaluation's gate; a declared target matching none is a false alarm
    dec = final[final["declared"] == 1]
    present = {}
    for key in (k for k in received if k[0] != KILLED):
        gt = truth.get(key)
        if gt is not None:
            for t in gt[gt["visible"] >= 0.5]:
                present[(int(t["class_id"]), round(float(t["x"]), 1), round(float(t["y"]), 1))] = t
    hits, used, missed = 0, set(), []
    for (cls, x, y), _ in present.items():
        gate = 0.5 * models[cls].longer_side + 1.0
        d = np.hypot(dec["x"] - x, dec["y"] - y)
        ok = [i for i in np.flatnonzero((dec["class_id"] == cls) & (d <= gate)) if i not in used]
        if ok:
            used.add(ok[0])
            hits += 1
        else:
            missed.append(f"{models[cls].name} ({x}, {y})")
    # a false alarm: a declared target near no target of its class that any published frame showed
    shown = {(int(t["class_id"]), float(t["x"]), float(t["y"])) for k in received if k in truth for t in truth[k]}
    # the targets that the surviving detectors declared in CONFIRMED_FRAMES frames or more, and
    # which of them the fusion lost (printed: a sphere that buildings come to hide from /uav3's
    # orbit, at 13 px across, well resolved, collects misses the fusion cannot tell from a false
    # alarm's, as it knows no occluders: docs/fusion.md "Range, resolution and occlusion")
    declared_on, seen_on = {}, {}
    for key, recs in received.items():
        if key[0] == KILLED or key not in truth:
            continue
        for t in truth[key][truth[key]["visible"] >= 0.5]:
            k = (int(t["class_id"]), round(float(t["x"]), 1), round(float(t["y"]), 1))
            seen_on[k] = seen_on.get(k, 0) + 1
        for r in recs[recs["declared"] == 1]:
            for t in truth[key][truth[key]["visible"] >= 0.5]:
                c = int(t["class_id"])
                if c == int(r["class_id"]) and np.hypot(float(r["x"]) - t["x"], float(r["y"]) - t["y"]) \
                        <= 0.5 * models[c].longer_side + 1.0:
                    k = (c, round(float(t["x"]), 1), round(float(t["y"]), 1))
                    declared_on[k] = declared_on.get(k, 0) + 1
    # confirmed: declared in CONFIRMED_FRAMES frames and in at least half of the frames that showed
    # it (a target declared in a minority of its views is, to the evidence fusion, a coin toss;
    # under load fewer frames are processed and such a target can reach CONFIRMED_FRAMES alone)
    confirmed = [k for k, n in declared_on.items() if n >= CONFIRMED_FRAMES and n >= 0.5 * seen_on.get(k, 0)]
    lost = [k for k in confirmed if k not in present or f"{models[k[0]].name} ({k[1]}, {k[2]})" in missed]
    wrong = [f"{models[int(r['class_id'])].name} ({float(r['x']):.1f}, {float(r['y']):.1f})" for r in dec if not any(
        c == int(r["class_id"]) and np.hypot(float(r["x"]) - x, float(r["y"]) - y) <= 0.5 * models[c].longer_side + 1.0
        for c, x, y in shown)]
    false_alarms = len(wrong)
    frames = {ns: sum(1 for n, _ in received if n == ns) for ns in ("/uav1", "/uav2", "/uav3")}
    print(f"\ndetection frames published {frames}; final fused: {len(dec)} declared, {hits}/{len(present)} "
          f"present targets found, {false_alarms} false alarms ({', '.join(wrong) or 'none'}); "
          f"missed: {', '.join(missed) or 'none'}")
    print(f"frames in which the surviving detectors declared each target: {declared_on} (frames showing it: {seen_on}); "
          f"declared in >= {CONFIRMED_FRAMES}: {len(confirmed)}, lost by the fusion: {lost}")
    assert false_alarms <= MAX_FALSE_ALARMS
    assert hits >= MIN_RECALL * len(present) and len(lost) <= 1
