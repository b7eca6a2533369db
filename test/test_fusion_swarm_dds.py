"""The swarm over DDS: three `detector` processes (namespaces /uav1..3), one `fusion` and
`atr play` of the simulated three-UAV bag. One detector is killed with SIGKILL mid-run: the
fusion keeps publishing, marks that UAV stale in /diagnostics, and its final fused targets
still match the ground truth."""
from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest
from test_fusion_helpers import FusionPeer, load_truth, ros_env

from atr_ros.core.models import load_targets
from atr_ros.sim.cli import main as simulate_main
from atr_ros.tools.procs import ProcessGroup, venv_bin

SWARM = "config/scenarios/swarm3.yaml"
STALE, OK = 3, 0
KILLED = "/uav2"

#: Opt-in: these run the real simulator and detector on the full scenarios (minutes of CPU on
#: this machine, and they need the detector to find the scenarios' targets). Run them with
#: ATR_FUSION_INTEGRATION=1 .venv/bin/python -m pytest -q -s test/test_fusion_swarm_dds.py
pytestmark = pytest.mark.skipif(os.environ.get("ATR_FUSION_INTEGRATION") != "1",
                                reason="integration run on the full scenarios: set ATR_FUSION_INTEGRATION=1")


@pytest.fixture(scope="module")
def swarm_bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("swarm_dds") / "swarm3.mcap"
    assert simulate_main([SWARM, "-o", str(path), "--quiet"]) == 0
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
        try:
            assert peer.wait_for(lambda p: {"/uav1", "/uav2", "/uav3"} <= set(p.statuses), 20.0), peer.statuses
            inputs = [f"/uav{k}/{t}" for k in (1, 2, 3) for t in ("camera/image_raw", "camera/camera_info", "pose")]
            procs.start("play", [venv_bin("atr"), "play", swarm_bag, "--no-progress", "--wait-for-subscribers", "10",
                                 "--topics", *inputs])
            # kill /uav2's detector once it has fused some frames
            assert peer.wait_for(lambda p: int(p.statuses.get(KILLED, {}).get("frames_fused", 0)) >= 3, 30.0), \
                peer.statuses.get(KILLED)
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
            assert all(int(s["frames_fused"]) >= 10 for s in others.values()), others
            assert int(peer.statuses[KILLED]["frames_fused"]) == frames_at_stale
            final = peer.latest_fused()[1]
        finally:
            peer.close()
    # the final fused targets against the truth: every target some surviving frame showed
    # (visible >= 0.5) was found, with few false alarms
    dec = final[final["declared"] == 1]
    seen = {}
    for (ns, _), gt in truth.items():
        for t in gt[gt["visible"] >= 0.5]:
            seen[(int(t["class_id"]), round(float(t["x"]), 1), round(float(t["y"]), 1))] = t
    hits, used = 0, set()
    for (cls, x, y), _ in seen.items():
        gate = 0.5 * models[cls].longer_side + 1.0
        d = np.hypot(dec["x"] - x, dec["y"] - y)
        ok = np.flatnonzero((dec["class_id"] == cls) & (d <= gate))
        ok = [i for i in ok if i not in used]
        if ok:
            used.add(ok[0])
            hits += 1
    false_alarms = len(dec) - len(used)
    print(f"\nfinal fused: {len(dec)} declared, {hits}/{len(seen)} seen targets found, {false_alarms} false alarms")
    assert hits >= 0.8 * len(seen) and false_alarms <= 2
