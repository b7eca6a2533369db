"""The detector node over DDS: a `detector` process and a peer node in this process.

One detector process serves the whole module (started once). Every bad-input case sends its bad
message to that running node and then shows that the node kept working (the next good frame
still yields the right detections) and that the diagnostic counter of the reason moved.
"""
from __future__ import annotations

import copy
import math
import time

import numpy as np
import pytest

from atr_ros.core.camera import CameraPose, PinholeCamera
from atr_ros.core.models import load_targets
from atr_ros.tools.procs import ProcessGroup, venv_bin

from test_detector_support import SMALL_TARGETS, DetectorPeer, frame_messages, match, ros_env, synthetic_frame

NS = "/det_node_test"
CAMERA = PinholeCamera.from_fov(320, 240, 60.0)
POSE = CameraPose.looking_down([0.0, 0.0, 30.0], 90.0)
TRUTH = [(0, 3.0, 2.0, 0.4), (1, -4.0, -3.0, 0.0)]       # box, sphere: (class, x, y, yaw)
GATE = 0.5


class State:
    stamp = 1_000_000_000_000

    def next_stamp(self) -> int:
        self.stamp += 100_000_000
        return self.stamp


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("detector_node")
    targets = tmp / "targets.yaml"
    targets.write_text(SMALL_TARGETS)
    params = tmp / "params.yaml"
    params.write_text("/**:\n  ros__parameters:\n    publish_annotated: true\n    diagnostics_period: 0.2\n"
                      "    max_pose_age: 0.5\n    pose_wait: 0.2\n")
    models = load_targets(str(targets))
    gray = synthetic_frame(models, CAMERA, POSE, TRUTH, seed=1)
    with ProcessGroup(tmp / "logs", env=ros_env(tmp)) as procs:
        procs.start("detector", [venv_bin("detector"), "--ros-args", "-r", f"__ns:={NS}",
                                 "--params-file", str(params), "-p", f"targets_file:={targets}"])
        assert procs.wait_for_log("detector", "detector ready", 30), procs.procs["detector"].tail()
        peer = DetectorPeer(NS)
        try:
            assert peer.wait_for_subscribers(), "the detector's subscriptions never matched"
            state = State()
            # before any camera_info: an image (with its pose) is skipped as no_camera_info
            info, pose, image = frame_messages(gray, CAMERA, POSE, state.next_stamp())
            peer.send(pose=pose, image=image)
            state.no_camera_info = peer.wait_counter("skipped.no_camera_info", 0)
            yield peer, procs, gray, state
        finally:
            peer.close()
            assert procs.procs["detector"].alive(), "the detector died:\n" + procs.procs["detector"].tail(40)


def good_frame(peer, gray, state, pose=POSE, truth=TRUTH):
    """Send one good frame; return its detections (asserting they find the targets)."""
    stamp = state.next_stamp()
    peer.send(*frame_messages(gray, CAMERA, pose, stamp))
    got = peer.wait_detections(stamp)
    assert got is not None, "no detections message for a good frame"
    dets, frame_id = got
    assert frame_id == "map"
    found, false = match(dets, [(c, x, y) for c, x, y, _ in truth], GATE)
    return dets, found, false


def test_no_camera_info_yet_skips_the_frame_and_the_node_goes_on(rig):
    peer, procs, gray, state = rig
    assert state.no_camera_info >= 1
    dets, found, false = good_frame(peer, gray, state)
    assert (found, false) == (2, 0)


def test_good_frame_gives_detections_markers_annotated_image(rig):
    peer, procs, gray, state = rig
    dets, found, false = good_frame(peer, gray, state)
    assert (found, false) == (2, 0)
    box = dets[(dets["declared"] == 1) & (dets["class_id"] == 0)][0]
    assert math.hypot(box["x"] - 3.0, box["y"] - 2.0) < 0.3
    assert box["z"] == pytest.approx(0.0, abs=1e-4)
    assert 0.0 <= box["z1"] <= 1.0 and 0.0 <= box["z2"] <= 1.0
    # the dual statistic (a = 0.7 by default) weighed by the box's significance against its
    # background: a box far brighter than clean ground loses almost nothing to it
    dual = 0.7 * box["z1"] + 0.3 * box["z2"]
    assert 0.9 * dual <= box["score"] <= dual + 1e-6
    # the box is square (symmetry 90 deg): the azimuth is the truth modulo 90 deg, one step off at most
    err = (float(box["azimuth"]) - 0.4 + math.pi / 4) % (math.pi / 2) - math.pi / 4
    assert abs(err) <= math.radians(10.0) + 1e-6
    end = time.monotonic() + 5
    while time.monotonic() < end and (state.stamp not in peer.markers or state.stamp not in peer.annotated):
        time.sleep(0.05)
    markers = peer.markers[state.stamp]
    boxes = [m for m in markers.markers if m.type == m.CUBE]
    assert markers.markers[0].action == markers.markers[0].DELETEALL
    assert len(boxes) == len(dets[np.isfinite(dets["x"])])
    ann = peer.annotated[state.stamp]
    assert (ann.encoding, ann.width, ann.height) == ("bgr8", CAMERA.width, CAMERA.height)
    pix = np.frombuffer(bytes(ann.data), np.uint8).reshape(ann.height, ann.width, 3)
    u, v = int(round(box["u"])), int(round(box["v"]))
    green = (pix[..., 1].astype(int) - pix[..., 0] > 100) & (pix[..., 1].astype(int) - pix[..., 2] > 100)
    assert green[max(0, v - 25):v + 25, max(0, u - 25):u + 25].any()   # the declared box is drawn green


def _bad_image(kind, gray, stamp):
    info, pose, image = frame_messages(gray, CAMERA, POSE, stamp)
    if kind == "encoding":
        image.encoding = "yuv422"
    elif kind == "step":
        image.step = image.width - 1
    elif kind == "truncated":
        image.data = bytes(image.data)[: len(image.data) // 2]
    elif kind == "empty":
        image.height, image.width, image.step, image.data = 0, 0, 0, b""
    elif kind == "nan32":
        arr = gray.copy()
        arr[10, 10] = np.nan
        _, _, image = frame_messages(arr, CAMERA, POSE, stamp, encoding="32FC1")
    return info, pose, image


BAD_CASES = {
    # name: (how to spoil the frame, the diagnostic counter that must move)
    "unsupported encoding": ("encoding", "skipped.bad_image"),
    "step smaller than a row": ("step", "skipped.bad_image"),
    "data shorter than step*height": ("truncated", "skipped.bad_image"),
    "empty image": ("empty", "skipped.bad_image"),
    "32FC1 with NaN": ("nan32", "skipped.bad_image"),
    "NaN quaternion": ("nan_q", "skipped.bad_pose"),
    "zero-norm quaternion": ("zero_q", "skipped.bad_pose"),
    "pose in another frame": ("frame", "skipped.bad_pose"),
    "zero focal length": ("zero_f", "skipped.bad_camera_info"),
    "pose looking above the horizon": ("up", "skipped.above_horizon"),
    "no pose within max_pose_age": ("old_pose", "skipped.no_pose"),
    "image size differs from camera_info": ("size", "skipped.image_size_mismatch"),
    "camera 1 cm above the ground": ("low", "skipped.unusable_geometry"),
    "lens distortion k1 = -5": ("fold", "skipped.unusable_geometry"),
}


@pytest.mark.parametrize("case", list(BAD_CASES))
def test_bad_input_is_skipped_counted_and_the_node_keeps_working(rig, case):
    peer, procs, gray, state = rig
    kind, counter = BAD_CASES[case]
    before = peer.counter(counter)
    stamp = state.next_stamp()
    if kind in ("encoding", "step", "truncated", "empty", "nan32"):
        msgs = _bad_image(kind, gray, stamp)
    else:
        info, pose, image = frame_messages(gray, CAMERA, POSE, stamp)
        if kind in ("nan_q", "zero_q"):
            o = pose.pose.orientation
            o.x, o.y, o.z, o.w = (float("nan"), 0.0, 0.0, 1.0) if kind == "nan_q" else (0.0, 0.0, 0.0, 0.0)
        elif kind == "frame":
            pose.header.frame_id = "odom"
        elif kind == "zero_f":
            info.k = [0.0] * 9
        elif kind == "up":
            _, pose, _ = frame_messages(gray, CAMERA, CameraPose.looking_down([0, 0, 30.0], -60.0), stamp)
        elif kind == "old_pose":
            pose = None                           # the last pose is 0.1 s old; make the image 3 s newer
            stamp = state.stamp = state.stamp + 3_000_000_000
            info, _, image = frame_messages(gray, CAMERA, POSE, stamp)
        elif kind == "low":
            _, pose, _ = frame_messages(gray, CAMERA, CameraPose.looking_down([0, 0, 0.01], 60.0), stamp)
        elif kind == "fold":
            info.d = [-5.0, 0.0, 0.0, 0.0, 0.0]
        elif kind == "size":
            small = gray[:120, :160].copy()
            _, _, image = frame_messages(small, CAMERA, POSE, stamp)
        msgs = (info, pose, image)
    peer.send(*msgs)
    after = peer.wait_counter(counter, before)
    assert after == before + 1, f"{counter} did not move ({before} -> {after})"
    assert peer.counter("skipped.detector_error") == 0          # named, not a bug
    assert peer.wait_detections(stamp, timeout=0.5) is None      # nothing published for the bad frame
    dets, found, false = good_frame(peer, gray, state)
    assert (found, false) == (2, 0)
    assert procs.procs["detector"].alive()


def _set(peer, **values):
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    client = AsyncParameterClient(peer.node, f"{NS}/detector")
    assert client.wait_for_services(timeout_sec=10.0)
    future = client.set_parameters([Parameter(k, value=v) for k, v in values.items()])
    end = time.monotonic() + 10
    while not future.done() and time.monotonic() < end:
        time.sleep(0.02)
    assert future.done()
    return future.result().results


def test_run_time_parameters_are_validated_and_applied(rig):
    peer, procs, gray, state = rig
    for name, value, words in (("a", 1.5, "a out of range"), ("polarity", "sideways", "polarity must be one of"),
                               ("thresholds.box.t1", -0.1, "thresholds.box.t1 out of range"),
                               ("a", "high", "Wrong parameter type"),
                               ("targets_file", "/nonexistent.yaml", "read-only")):
        (res,) = _set(peer, **{name: value})
        assert not res.successful and words in res.reason, (name, res.reason)
    # a threshold above any z1 the box reaches: it is no longer declared, the sphere still is
    (res,) = _set(peer, **{"thresholds.box.t1": 0.999})
    assert res.successful, res.reason
    dets, found, false = good_frame(peer, gray, state)
    assert found == 1 and false == 0
    assert not dets[(dets["class_id"] == 0) & (dets["declared"] == 1)].size
    (res,) = _set(peer, **{"thresholds.box.t1": 0.8})
    assert res.successful
    dets, found, false = good_frame(peer, gray, state)
    assert (found, false) == (2, 0)
    # the weight a changes the score of the next frame: score = a z1 + (1 - a) z2
    (res,) = _set(peer, a=0.2)
    assert res.successful
    dets, _, _ = good_frame(peer, gray, state)
    assert dets["score"] == pytest.approx(0.2 * dets["z1"] + 0.8 * dets["z2"], abs=1e-5)
    (res,) = _set(peer, a=0.5)
    assert res.successful


def test_overload_drops_the_oldest_frames_and_latency_stays_bounded(rig):
    peer, procs, gray, state = rig
    dropped_before = peer.counter("frames_dropped")
    stamps = []
    for _ in range(40):                     # far faster than the node processes them
        stamp = state.next_stamp()
        info, pose, image = frame_messages(gray, CAMERA, POSE, stamp)
        peer.send(info, pose, image, gap=0.0)
        stamps.append(stamp)
        time.sleep(0.003)
    assert peer.wait_detections(stamps[-1], timeout=15) is not None   # the newest frame is processed
    processed = [s for s in stamps if s in peer.detections]
    assert len(processed) < len(stamps)
    dropped = peer.wait_counter("frames_dropped", dropped_before)
    assert dropped > dropped_before
    time.sleep(0.5)
    diag = peer.latest_diagnostics()
    # bounded: latency stays near one frame time, far below 40 frames' worth of queueing
    frame_ms = float(diag["frame_time_ms_max"])
    assert float(diag["latency_ms_max"]) < max(10 * frame_ms, 2000.0)
    dets, found, false = good_frame(peer, gray, state)
    assert (found, false) == (2, 0)


def test_every_publisher_and_subscription_takes_qos_overrides(rig):
    from rclpy.parameter_client import AsyncParameterClient
    peer, procs, gray, state = rig
    client = AsyncParameterClient(peer.node, f"{NS}/detector")
    assert client.wait_for_services(timeout_sec=10.0)
    future = client.list_parameters(prefixes=["qos_overrides"], depth=0)
    end = time.monotonic() + 10
    while not future.done() and time.monotonic() < end:
        time.sleep(0.02)
    names = future.result().result.names
    topics = {}
    for n in names:                      # qos_overrides.<topic>.<publisher|subscription>.<policy>
        topic, entity, policy = n[len("qos_overrides."):].rsplit(".", 2)
        topics.setdefault((topic, entity), set()).add(policy)
    want = {(f"{NS}/{t}", "subscription") for t in ("camera/image_raw", "camera/camera_info", "pose")}
    want |= {(f"{NS}/{t}", "publisher") for t in ("atr/detections", "atr/markers", "atr/annotated", "atr/classes")}
    want |= {("/diagnostics", "publisher")}
    assert set(topics) == want
    assert all(p == {"history", "depth", "reliability"} for p in topics.values())
