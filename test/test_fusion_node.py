"""The fusion node over DDS: one `fusion` process, UAV inputs published from this process.

It discovers the UAVs' detection topics, fuses the thesis' chapter 5 frames into the three
spheres, marks a UAV that falls silent stale while it keeps publishing, survives bad messages,
and refuses bad parameter values with a reason.
"""
from __future__ import annotations

import subprocess
import time

import numpy as np
import pytest
from test_fusion_helpers import (CAMERA, CLASSES, OBJECTS, SPHERES, FusionPeer, hand_params, nearest, ros_env,
                                 thesis_ch5_frames, write_params_file)

from atr_ros.core.fusion import make_fuser
from atr_ros.core.records import DETECTION_DTYPE, FUSED_DTYPE
from atr_ros.tools.procs import ProcessGroup, venv_bin

STALE = 3


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fusion_node")
    with ProcessGroup(tmp / "logs", env=ros_env(tmp)) as procs:
        procs.start("fusion", [venv_bin("fusion"), "--ros-args", "--params-file", write_params_file(tmp / "hand.yaml"),
                               "-p", "publish_rate:=5.0", "-p", "stale_timeout:=1.0",
                               "-p", "reorder_window:=0.2", "-p", "max_pose_age:=0.05",
                               # each test's UAV flies at stamps of its own (1 s, 50 s, ...) in one fusion
                               "-p", "stamp_tolerance:=1000000.0"])
        assert procs.wait_for_log("fusion", "fusion ready", 30), procs.procs["fusion"].tail()
        peer = FusionPeer()
        try:
            yield peer, procs
        finally:
            peer.close()
            assert procs.procs["fusion"].alive(), "the fusion node died:\n" + procs.procs["fusion"].tail(40)


def test_discovers_uav_and_fuses_thesis_frames(rig):
    peer, procs = rig
    peer.uav("/fn1")
    assert peer.wait_matched("/fn1"), "the fusion never subscribed to /fn1 (discovery)"
    for stamp, dets, view in thesis_ch5_frames():
        peer.send_frame("/fn1", stamp, dets, CAMERA, view.pose)
        time.sleep(0.1)
    last = thesis_ch5_frames()[-1][0]

    def done(p):
        f = p.fused[-1] if p.fused else None
        return f if f is not None and f[0] >= last and f[1]["declared"].sum() == 3 else None
    got = peer.wait_for(done, 10.0)
    assert got is not None, f"no fused message with the three spheres; last: {peer.latest_fused()}"
    stamp, recs, frame_id, nbytes = got
    assert frame_id == "map" and nbytes == 33 * len(recs)
    dec = recs[recs["declared"] == 1]
    for n in SPHERES:
        assert nearest(dec, *OBJECTS[n][:2])[0] < 0.3
    # the node fused what the core fuses offline: same targets, same scores
    f = make_fuser("evidence", hand_params(), CLASSES)
    for s, d, v in thesis_ch5_frames():
        f.add_frame("/fn1", s, d, v)
    f.flush()
    ref = f.fused()
    assert np.allclose(np.sort(ref["score"]), np.sort(recs["score"]), atol=1e-6)
    status = peer.wait_for(lambda p: p.statuses.get("/fn1") if p.statuses.get("/fn1", {}).get(
        "frames_fused") == "4" else None, 5.0)
    assert status and int(status["no_view"]) == 0 and status["stale"] == "false", peer.statuses.get("/fn1")
    # markers: DELETEALL, then a box and a label per target, the label with the number of UAVs
    markers = peer.wait_for(lambda p: p.markers[-1] if p.markers and len(p.markers[-1].markers) > 1 else None, 5)
    assert markers.markers[0].action == markers.markers[0].DELETEALL
    labels = [m.text for m in markers.markers if m.type == m.TEXT_VIEW_FACING]
    assert len(labels) == len(recs) and all("(1 UAV)" in t for t in labels)


def test_silent_uav_is_marked_stale_and_fusion_keeps_publishing(rig):
    peer, procs = rig
    peer.uav("/fn2")
    assert peer.wait_matched("/fn2")
    t0 = 50_000_000_000
    for k in range(5):
        peer.send_frame("/fn2", t0 + k * 200_000_000, np.zeros(0, DETECTION_DTYPE))
        time.sleep(0.2)
    ok = peer.wait_for(lambda p: p.statuses.get("/fn2", {}).get("stale") == "false", 5.0)
    assert ok, peer.statuses.get("/fn2")
    n_before = len(peer.fused)
    st = peer.wait_for(lambda p: p.statuses.get("/fn2") if p.statuses.get("/fn2", {}).get("stale") == "true" else None, 6.0)
    assert st is not None and st["level"] == STALE and "stale" in st["message"]
    time.sleep(0.6)
    assert len(peer.fused) >= n_before + 3, "the fusion stopped publishing"
    # and it comes back when the UAV talks again
    peer.send_frame("/fn2", t0 + 10 * 200_000_000, np.zeros(0, DETECTION_DTYPE))
    assert peer.wait_for(lambda p: p.statuses.get("/fn2", {}).get("stale") == "false", 5.0)


def test_bad_messages_are_rejected_and_the_node_goes_on(rig):
    from sensor_msgs.msg import PointCloud2, PointField

    from atr_ros.interfaces.convert import make_header, records_to_pointcloud2
    peer, procs = rig
    pubs = peer.uav("/fn3")
    assert peer.wait_matched("/fn3")
    bad = PointCloud2(header=make_header(70_000_000_000, "map"), height=1, width=1, point_step=4, row_step=4,
                      fields=[PointField(name="x", offset=0, datatype=PointField.FLOAT32, count=1)], data=b"\0\0\0\0")
    pubs["detections"].publish(bad)                                                    # wrong layout
    trunc = records_to_pointcloud2(np.zeros(3, DETECTION_DTYPE), make_header(70_100_000_000, "map"))
    trunc.data = bytes(trunc.data)[:40]
    pubs["detections"].publish(trunc)                                                  # truncated
    other = records_to_pointcloud2(np.zeros(1, DETECTION_DTYPE), make_header(70_200_000_000, "odom"))
    pubs["detections"].publish(other)                                                  # another frame
    st = peer.wait_for(lambda p: p.statuses.get("/fn3") if int(p.statuses.get("/fn3", {}).get(
        "rejected.detections", 0)) >= 3 else None, 6.0)
    assert st is not None, peer.statuses.get("/fn3")
    n = len(peer.fused)
    assert peer.wait_for(lambda p: len(p.fused) > n + 2, 3.0)
    assert procs.procs["fusion"].alive()


def test_parameters_validated_at_run_time(rig):
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    peer, procs = rig
    client = peer.node.create_client(SetParameters, "/fusion/set_parameters")
    assert client.wait_for_service(timeout_sec=10.0)

    def set_(name, value):
        fut = client.call_async(SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()]))
        end = time.monotonic() + 10
        while not fut.done() and time.monotonic() < end:
            time.sleep(0.02)
        return fut.result().results[0]

    r = set_("evidence.p_detect", 1.5)
    assert not r.successful and "evidence.p_detect" in r.reason and "range" in r.reason
    r = set_("evidence.drop_log_odds", 5.0)
    assert not r.successful and "confirm_log_odds" in r.reason
    r = set_("method", "geometric")
    assert not r.successful and "read-only" in r.reason.lower().replace(" ", "-")
    r = set_("publish_rate", 10.0)
    assert r.successful
    time.sleep(0.3)
    n, t = len(peer.fused), time.monotonic()
    time.sleep(1.0)
    rate = (len(peer.fused) - n) / (time.monotonic() - t)
    assert rate > 6.0, f"publish_rate 10 gave {rate:.1f} Hz"
    assert set_("publish_rate", 5.0).successful


def test_bad_start_parameters_exit_with_one_line(tmp_path):
    r = subprocess.run([venv_bin("fusion"), "--ros-args", "-p", "method:=kalman"], capture_output=True,
                       text=True, timeout=30, env=ros_env(tmp_path))
    assert r.returncode != 0
    assert "method" in r.stderr and "kalman" in r.stderr
    bad = tmp_path / "targets.yaml"
    bad.write_text("targets: [\n")
    r = subprocess.run([venv_bin("fusion"), "--ros-args", "-p", f"targets_file:={bad}"], capture_output=True,
                       text=True, timeout=30, env=ros_env(tmp_path))
    assert r.returncode != 0 and str(bad) in r.stderr and "YAML" in r.stderr


def test_fused_message_of_100_targets_is_small():
    from rclpy.serialization import serialize_message

    from atr_ros.nodes.fusion import fused_markers, fused_message
    from atr_ros.interfaces.convert import make_header
    recs = np.zeros(100, FUSED_DTYPE)
    recs["x"], recs["y"] = np.arange(100), np.arange(100)
    recs["declared"], recs["n_uavs"], recs["class_id"] = 1, 3, 1
    size = len(serialize_message(fused_message(recs, 123, "map")))
    assert FUSED_DTYPE.itemsize * 100 <= size < 4096          # 3.3 KB of points + header and fields
    markers = fused_markers(recs, make_header(123, "map"), [c.name for c in CLASSES], [(2, 2, 1), (1.6, 1.6, 1.6)])
    assert len(markers.markers) == 202 and "(3 UAVs)" in markers.markers[3].text   # 2 DELETEALLs, box, label, ...
