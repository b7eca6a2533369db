"""The fusion node as one of several processes: a listed-inputs node that ignores other UAVs,
and three UAV processes of which one is SIGKILLed. (Apart from test_fusion_node.py, whose
module-wide fusion process would also discover these UAVs.)"""
from __future__ import annotations

import signal
import time

from test_fusion_helpers import OBJECTS, SPHERES, FusionPeer, nearest, ros_env, thesis_ch5_frames, write_params_file
from test_fusion_offline import write_detection_bag

from atr_ros.tools.procs import ProcessGroup, venv_bin

STALE = 3


def test_input_topics_list_is_used_instead_of_discovery(tmp_path):
    """With input_topics, exactly those UAVs (relative names resolved) are fused; others are not."""
    with ProcessGroup(tmp_path / "logs", env=ros_env(tmp_path)) as procs:
        procs.start("fusion", [venv_bin("fusion"), "--ros-args", "-r", "__node:=fusion_listed",
                               "-p", "input_topics:=[fl1/atr/detections]", "-p", "publish_rate:=5.0"])
        assert procs.wait_for_log("fusion", "fusion ready", 30), procs.procs["fusion"].tail()
        peer = FusionPeer("fusion_listed_peer")
        try:
            peer.uav("/fl1")
            peer.uav("/fl2")

            def readers(topic):
                return {i.node_name for i in peer.node.get_subscriptions_info_by_topic(topic)}
            assert peer.wait_for(lambda p: "fusion_listed" in readers("/fl1/atr/detections"), 20.0), \
                "the listed topic was not subscribed"
            time.sleep(2.1)                                   # two discovery periods
            assert "fusion_listed" not in readers("/fl2/atr/detections")
            assert {"fusion_listed"} <= readers("/fl1/pose") and {"fusion_listed"} <= readers("/fl1/camera/camera_info")
        finally:
            peer.close()


def test_killed_uav_process_goes_stale_and_fusion_goes_on(tmp_path):
    """Three UAVs as three `atr play` processes of detection bags (the chapter 5 pass flown seven
    times, 28 frames each, played at 4x: 7 s); one is SIGKILLed mid-run."""
    uavs = ["/fk1", "/fk2", "/fk3"]
    passes = [(s + k * 4 * 1_000_000_000, d, v) for k in range(7) for s, d, v in thesis_ch5_frames()]
    bags = [write_detection_bag(tmp_path / f"{ns.strip('/')}.mcap", ns, frames=passes) for ns in uavs]
    with ProcessGroup(tmp_path / "logs", env=ros_env(tmp_path)) as procs:
        procs.start("fusion", [venv_bin("fusion"), "--ros-args", "-r", "__node:=fusion_kill",
                               "--params-file", write_params_file(tmp_path / "hand.yaml"),
                               "-p", "publish_rate:=5.0", "-p", "stale_timeout:=1.0"])
        assert procs.wait_for_log("fusion", "fusion ready", 30), procs.procs["fusion"].tail()
        peer = FusionPeer("fusion_kill_peer")
        try:
            for ns, bag in zip(uavs, bags):
                procs.start(ns.strip("/"), [venv_bin("atr"), "play", bag, "--rate", "4", "--no-progress",
                                            "--wait-for-subscribers", "15"])

            def frames(p, ns):
                return int(p.statuses.get(ns, {}).get("frames_fused", 0))
            assert peer.wait_for(lambda p: all(frames(p, ns) >= 6 for ns in uavs), 30.0), peer.statuses
            procs.kill("fk2", signal.SIGKILL)
            t_kill, n_kill = time.monotonic(), len(peer.fused)
            st = peer.wait_for(lambda p: p.statuses.get("/fk2") if p.statuses["/fk2"]["stale"] == "true" else None, 5.0)
            assert st is not None and st["level"] == STALE, peer.statuses.get("/fk2")
            # the two others are still flying: not stale
            assert all(peer.statuses[ns]["stale"] == "false" and peer.statuses[ns]["level"] == 0
                       for ns in ("/fk1", "/fk3")), peer.statuses
            for ns in ("fk1", "fk3"):
                procs.procs[ns].popen.wait(timeout=30)
            time.sleep(1.0)
            rate = (len(peer.fused) - n_kill) / (time.monotonic() - t_kill)
            assert rate > 3.0, f"fusion published at {rate:.1f} Hz after the kill"
            assert frames(peer, "/fk1") >= 26 and frames(peer, "/fk3") >= 26 and frames(peer, "/fk2") < 26
            final = peer.latest_fused()[1]
            dec = final[final["declared"] == 1]
            assert len(dec) == 3 and set(dec["n_uavs"]) == {3}
            for n in SPHERES:
                assert nearest(dec, *OBJECTS[n][:2])[0] < 0.3
            assert procs.procs["fusion"].alive()
        finally:
            peer.close()
