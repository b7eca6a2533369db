"""The fusion node against hostile peers on its DDS domain: each attack is a real process
(test/hostile_peer.py) next to a real `fusion` process and a UAV published from this process.
What a peer may not do: move the fusion's time with a stamp from 2038, be discovered outside
`uav_namespaces`, fill the map with a flood, send class ids the targets file lacks, exceed the
frame rate, or slip fake targets in on a UAV's own topic."""
from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest
from test_fusion_helpers import (CAMERA, OBJECTS, SPHERES, FusionPeer, hand_params, nearest, ros_env,
                                 thesis_ch5_frames, write_params_file)

from atr_ros.tools.procs import ProcessGroup, venv_bin

HOSTILE = Path(__file__).with_name("hostile_peer.py")
sys.path.insert(0, str(HOSTILE.parent))
from hostile_peer import FAKE_XY, FLOOD_XY  # noqa: E402

UAV = "/uavh1"
OK, ERROR = 0, 2
#: the fusion's max_frame_rate here: its one second's burst holds the real UAV's four frames (sent
#: at 10 Hz), and it is low enough that the rate attack exceeds it even when a loaded fusion takes
#: only a tenth of the attack's 400 frames (its subscription keeps the newest while it is busy:
#: 31 taken, in a full test run here)
MAX_RATE = 5.0


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fusion_trust")
    params = write_params_file(tmp / "trust.yaml", hand_params(uav_namespaces=("/uav*",)))
    with ProcessGroup(tmp / "logs", env=ros_env(tmp)) as procs:
        procs.start("fusion", [venv_bin("fusion"), "--ros-args", "--params-file", params,
                               "-p", "publish_rate:=5.0", "-p", "stale_timeout:=30.0", "-p", "reorder_window:=0.2",
                               "-p", "max_tracks_per_uav:=100", "-p", f"max_frame_rate:={MAX_RATE}"])
        assert procs.wait_for_log("fusion", "fusion ready", 30), procs.procs["fusion"].tail()
        peer = FusionPeer("fusion_trust_peer")
        try:
            peer.uav(UAV)
            assert peer.wait_matched(UAV), "the fusion never subscribed to the UAV"
            t0 = time.time_ns()
            for stamp, dets, view in thesis_ch5_frames(stamp0_ns=t0, dt_ns=200_000_000):
                peer.send_frame(UAV, stamp, dets, CAMERA, view.pose)
                time.sleep(0.1)
            got = peer.wait_for(lambda p: _declared_spheres(p.fused[-1] if p.fused else None), 15.0)
            assert got, f"the UAV's frames were not fused: {peer.latest_fused()}"
            yield peer, procs, tmp, got
        finally:
            peer.close()
            assert procs.procs["fusion"].alive(), "the fusion node died:\n" + procs.procs["fusion"].tail(40)


def _declared_spheres(fused):
    """{sphere name: track_id} when every sphere is declared in the fused message, else None."""
    if fused is None:
        return None
    dec = fused[1][fused[1]["declared"] == 1]
    out = {}
    for n in SPHERES:
        d, i = nearest(dec, *OBJECTS[n][:2])
        if d > 0.5:
            return None
        out[n] = int(dec["track_id"][i])
    return out


def _attack(procs, tmp, name, *attacks):
    proc = procs.start(name, [sys.executable, str(HOSTILE), *attacks])
    proc.popen.wait(timeout=90)
    assert proc.popen.returncode == 0, proc.tail()
    return proc.tail()


def _status(peer, ns, key) -> int:
    return int(peer.statuses.get(ns, {}).get(key, 0))


def _after_attack(peer, tracks):
    """The fused messages after an attack: still coming, stamped now, the UAV's map intact."""
    n_fused = len(peer.fused)
    time.sleep(1.0)
    stamp, recs, _, _ = peer.fused[-1]
    assert len(peer.fused) > n_fused
    assert stamp < time.time_ns() + 60 * 10**9, f"the fused map is stamped {stamp / 1e9:.0f} s"
    assert _declared_spheres(peer.fused[-1]) == tracks, "the UAV's targets were evicted or renumbered"
    return recs


def test_one_frame_stamped_in_2038_is_refused_and_the_map_stays(rig):
    peer, procs, tmp, tracks = rig
    assert "future sent 1" in _attack(procs, tmp, "future", "future")
    assert peer.wait_for(lambda p: _status(p, "/uav9", "refused.future_stamp") == 1, 10.0), peer.statuses
    _after_attack(peer, tracks)
    assert "/uav9: rejected future_stamp: /uav9: frame stamped" in procs.procs["fusion"].tail(200)


def test_floods_foreign_namespaces_unknown_classes_and_fast_senders_are_refused(rig):
    peer, procs, tmp, tracks = rig
    t_attack = time.time_ns()
    out = _attack(procs, tmp, "hostile", "evil", "flood", "class", "rate")
    for a in ("evil sent", "flood sent 4", "class sent 1", "rate sent 400"):
        assert a in out, out
    assert peer.wait_for(lambda p: _status(p, "/uav6", "refused.rate_limited") > 0
                         and _status(p, "/uav8", "refused.too_many_points") and _status(p, "/uav7", "refused.unknown_class"),
                         10.0), peer.statuses
    recs = _after_attack(peer, tracks)
    # /evil was never subscribed, so its target is nowhere; the warning says why
    assert "/evil" not in peer.statuses
    readers = {i.node_name for i in peer.node.get_subscriptions_info_by_topic("/evil/atr/detections")}
    assert "fusion" not in readers
    assert "not fusing /evil/atr/detections" in procs.procs["fusion"].tail(200)
    assert nearest(recs, *FAKE_XY)[0] > 5.0
    # the flood: the 600-point frame refused, the 400-point ones kept within /uav8's own budget
    flood = recs[(recs["x"] >= FLOOD_XY[0] - 1.0) & (recs["y"] >= FLOOD_XY[1] - 1.0)]
    assert 0 < len(flood) <= 100, len(flood)
    assert _status(peer, "/uav8", "frames_fused") == 3
    # the rate: at most one second's burst and MAX_RATE after it; every other frame taken is refused
    budget = MAX_RATE + MAX_RATE * (time.time_ns() - t_attack) / 1e9
    taken = _status(peer, "/uav6", "messages")
    assert _status(peer, "/uav6", "frames_fused") <= budget
    assert _status(peer, "/uav6", "refused.rate_limited") >= taken - budget, peer.statuses.get("/uav6")


def test_a_second_publisher_on_a_uavs_topic_is_refused_until_it_leaves(rig):
    peer, procs, tmp, tracks = rig
    proc = procs.start("second", [sys.executable, str(HOSTILE), f"second={UAV}"])
    try:
        st = peer.wait_for(lambda p: p.statuses.get(UAV) if p.statuses.get(UAV, {}).get("level") == ERROR else None,
                           20.0)
        assert st is not None and "contested" in st["message"] and "hostile_peer" in st.get("contested_by", ""), \
            peer.statuses.get(UAV)
        proc.popen.wait(timeout=30)
    finally:
        if proc.alive():
            procs.stop("second")
    assert int(peer.statuses[UAV].get("rejected.contested", 0)) > 0
    assert nearest(peer.fused[-1][1], *FAKE_XY)[0] > 5.0, "a fake target on the UAV's topic was fused"
    # the intruder is gone: the UAV's next frame is fused again
    before = int(peer.statuses[UAV]["frames_fused"])
    stamp, dets, view = thesis_ch5_frames(stamp0_ns=time.time_ns())[1]      # every sphere well seen
    st = None
    for _ in range(20):
        peer.send_frame(UAV, stamp, dets, CAMERA, view.pose)
        st = peer.wait_for(lambda p: p.statuses[UAV] if int(p.statuses[UAV]["frames_fused"]) > before else None, 1.0)
        if st:
            break
        stamp += 100_000_000
    assert st is not None and st["level"] == OK, peer.statuses.get(UAV)
    assert _declared_spheres(peer.fused[-1]) == tracks


def test_the_node_reports_the_security_it_runs_with(rig):
    peer, procs, tmp, _ = rig
    assert "DDS security: off" in procs.procs["fusion"].tail(400)
    node = peer.wait_for(lambda p: p.statuses.get("/fusion"), 5.0)
    assert node and node.get("security") == "off", node


def test_security_state_reads_rcls_environment_and_enclave():
    from atr_ros.nodes.fusion import security_state
    assert security_state([], {})["security"] == "off"
    env = {"ROS_SECURITY_ENABLE": "true", "ROS_SECURITY_STRATEGY": "Enforce", "ROS_SECURITY_KEYSTORE": "/ks"}
    assert security_state(["fusion", "--ros-args", "--enclave", "/atr/fusion"], env) == {
        "security": "enforce", "keystore": "/ks", "enclave": "/atr/fusion"}
    assert security_state([], {**env, "ROS_SECURITY_STRATEGY": ""})["security"] == "permissive"
