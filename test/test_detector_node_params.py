"""The detector's ROS-side pieces without DDS: parameter specs and params files, the per-frame
step (camera mount, pose matching, camera_info by stamp), diagnostics counters."""
from __future__ import annotations

import os

import numpy as np
import pytest
from std_msgs.msg import Header

from atr_ros.core.camera import CameraPose, PinholeCamera, euler_to_matrix
from atr_ros.core.models import load_targets
from atr_ros.core.detector_params import DETECTOR_PARAMS
from atr_ros.core.params import ParamSpec, load_params_file, resolve_values
from atr_ros.nodes.detector_step import (DetectorFrameStep, RejectedInput, SkipFrame, build_step,
                                         step_from_params_file_values)
from atr_ros.nodes.diagnostics import PipelineHealth, status_values
from atr_ros.paths import config_path

from test_detector_support import SMALL_TARGETS, frame_messages, match, synthetic_frame

CAM = PinholeCamera.from_fov(320, 240, 60.0)
POSE = CameraPose.looking_down([0.0, 0.0, 30.0], 80.0)
TRUTH = [(0, 3.0, 4.0, 0.4), (1, -4.0, 2.0, 0.0)]


def test_config_file_restates_every_default_so_no_params_file_runs_the_shipped_configuration():
    given = load_params_file(config_path("detector.yaml"), "detector", "/uav1")
    assert set(given) == {s.name for s in DETECTOR_PARAMS}
    for spec in DETECTOR_PARAMS:
        assert spec.validate(given[spec.name]) is None, spec.name
        assert given[spec.name] == spec.default, spec.name       # the file documents the defaults
    with_file = step_from_params_file_values(given, "detector.yaml").pipeline
    without = step_from_params_file_values({}, "no params file").pipeline
    assert with_file.params == without.params
    names = [m.name for m in load_targets(config_path("targets.yaml"))]
    assert set(without.params.thresholds) == set(names)


def test_params_file_sections_match_like_rcl(tmp_path):
    p = tmp_path / "p.yaml"
    p.write_text("/**:\n  ros__parameters: {a: 0.1, polarity: dark}\n"
                 "/**/detector:\n  ros__parameters: {a: 0.2}\n"
                 "/uav1/detector:\n  ros__parameters: {a: 0.3, thresholds: {box: {t1: 0.9}}}\n"
                 "/uav2/detector:\n  ros__parameters: {a: 0.4}\n"
                 "fusion:\n  ros__parameters: {a: 0.5}\n")
    assert load_params_file(str(p), "detector", "/uav1") == {"a": 0.3, "polarity": "dark", "thresholds.box.t1": 0.9}
    assert load_params_file(str(p), "detector", "/uav3") == {"a": 0.2, "polarity": "dark"}
    assert load_params_file(str(p), "fusion", "/") == {"a": 0.5, "polarity": "dark"}
    for text, words in (("[1, 2]", "mapping of node names"), ("/**:\n  a: 1\n", "'ros__parameters'"),
                        ("/**: {ros__parameters: [}", "not valid YAML"),
                        ("a: 0.5\npolarity: dark\n", "'a' is not a node section")):
        p.write_text(text)
        with pytest.raises(ValueError, match=words):
            load_params_file(str(p), "detector")
    with pytest.raises(ValueError, match="params file not found"):
        load_params_file(str(tmp_path / "nope.yaml"), "detector")


@pytest.mark.parametrize("spec, value, words", [
    (ParamSpec("a", 0.5, "", range=(0.0, 1.0)), 1.5, r"a must be in \[0, 1\]"),
    (ParamSpec("a", 0.5, "", range=(0.0, 1.0)), "x", "a expects a double, got string 'x'"),
    (ParamSpec("a", 0.5, "", range=(0.0, 1.0)), 2, r"a must be in \[0, 1\], got 2.0"),
    (ParamSpec("a", 0.5, "", range=(0.0, 1.0)), float("nan"), "NaN"),
    (ParamSpec("p", "bright", "", choices=("bright", "dark")), "grey", "p must be one of bright, dark"),
    (ParamSpec("m", [0.0] * 6, "", length=(6,)), [0.0] * 5, "m must have 6 elements"),
    (ParamSpec("m", [0.0] * 6, "", length=(6,)), [0.0] * 5 + [float("inf")], "finite numbers"),
    (ParamSpec("n", 8, "", range=(1, 100)), True, "n expects a integer, got bool"),
    (ParamSpec("n", 8, "", range=(1, 100)), 2.0, "n expects a integer, got double 2.0"),
])
def test_param_specs_refuse_bad_values_with_the_reason(spec, value, words):
    import re
    reason = spec.validate(value)
    assert reason is not None and re.search(words, reason), reason
    assert spec.validate(spec.default) is None


def test_offline_values_are_checked_like_the_node(tmp_path):
    with pytest.raises(ValueError, match="f.yaml: unknown parameter\\(s\\) alhpa"):
        resolve_values(DETECTOR_PARAMS, {"alhpa": 0.5}, "f.yaml")
    targets = tmp_path / "t.yaml"
    targets.write_text(SMALL_TARGETS)
    warned = []
    step = step_from_params_file_values({"targets_file": str(targets), "thresholds.box.t1": 0.9,
                                         "thresholds.blimp.t2": 0.3, "use_sim_time": False}, "f.yaml",
                                        warn=warned.append)
    assert step.pipeline.class_thresholds() == [(0.9, 0.7), (0.8, 0.7)]
    assert warned == ["f.yaml: ignoring thresholds.blimp.t2: no class 'blimp' in the targets file"]
    with pytest.raises(ValueError, match="thresholds.box.t1 must be in"):
        step_from_params_file_values({"targets_file": str(targets), "thresholds.box.t1": 1.5}, "f.yaml")
    with pytest.raises(ValueError, match="unknown parameter thresholds.box.t3"):
        step_from_params_file_values({"targets_file": str(targets), "thresholds.box.t3": 0.5}, "f.yaml")


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    p = tmp_path_factory.mktemp("targets") / "t.yaml"
    p.write_text(SMALL_TARGETS)
    return str(p), load_targets(str(p))


def make_step(targets_file, **overrides) -> DetectorFrameStep:
    values = resolve_values(DETECTOR_PARAMS, {"targets_file": targets_file, **overrides}, "test")
    return build_step(values)[0]


def test_camera_mount_turns_a_body_pose_into_the_camera_pose(models):
    path, ms = models
    gray = synthetic_frame(ms, CAM, POSE, TRUTH, seed=2)
    mount = [0.4, -0.1, -0.3, 0.05, 1.2, -0.3]             # x, y, z, roll, pitch, yaw
    R_bc = euler_to_matrix(*mount[3:])
    # the body pose whose composition with the mount is POSE: R_wb = R_wc R_bc^T, t_wb = t_wc - R_wb t_bc
    R_wb = POSE.R @ R_bc.T
    body = CameraPose(R_wb, POSE.t - R_wb @ np.array(mount[:3]))
    plain, mounted = make_step(path), make_step(path, camera_mount=mount)
    for step, pose in ((plain, POSE), (mounted, body)):
        info, pose_msg, image = frame_messages(gray, CAM, pose, 5_000_000_000)
        step.add_camera_info(info)
        got = step.add_pose(pose_msg)
        assert np.allclose(got.R, POSE.R, atol=1e-6) and np.allclose(got.t, POSE.t, atol=1e-6)
        result = step.process_image(image)
        assert match(result.detections, [(c, x, y) for c, x, y, _ in TRUTH], 0.5) == (2, 0)


def test_images_get_the_pose_interpolated_at_their_stamp(models):
    path, ms = models
    step = make_step(path, max_pose_age=0.2)
    p0 = CameraPose.looking_down([-1.0, 0.0, 30.0], 80.0)
    p1 = CameraPose.looking_down([1.0, 0.0, 30.0], 80.0)
    gray = synthetic_frame(ms, CAM, POSE, TRUTH, seed=3)       # rendered from the midpoint
    info, m0, _ = frame_messages(gray, CAM, p0, 1_000_000_000)
    _, m1, _ = frame_messages(gray, CAM, p1, 1_200_000_000)
    step.add_camera_info(info)
    step.add_pose(m1)                                         # out of order is fine
    step.add_pose(m0)
    _, _, image = frame_messages(gray, CAM, POSE, 1_100_000_000)
    result = step.process_image(image)
    assert np.allclose(result.pose.t, [0.0, 0.0, 30.0], atol=1e-9)
    assert match(result.detections, [(c, x, y) for c, x, y, _ in TRUTH], 0.5) == (2, 0)
    _, _, late = frame_messages(gray, CAM, POSE, 1_500_000_000)   # 0.3 s after the newest pose
    with pytest.raises(SkipFrame) as e:
        step.process_image(late)
    assert e.value.reason == "no_pose" and "0.300 s away" in str(e.value)


def test_camera_info_is_matched_by_stamp(models):
    path, ms = models
    step = make_step(path)
    gray = synthetic_frame(ms, CAM, POSE, TRUTH, seed=4)
    info, pose, image = frame_messages(gray, CAM, POSE, 2_000_000_000)
    step.add_pose(pose)
    with pytest.raises(SkipFrame) as e:
        step.process_image(image)
    assert e.value.reason == "no_camera_info"
    step.add_camera_info(info)
    bad, _, image2 = frame_messages(gray, CAM, POSE, 2_000_000_001)
    bad.k = [0.0] * 9
    with pytest.raises(RejectedInput) as r:
        step.add_camera_info(bad)
    assert r.value.what == "camera_info" and "focal lengths must be positive" in str(r.value)
    with pytest.raises(SkipFrame) as e:                      # the frame whose own camera_info is bad
        step.process_image(image2)
    assert e.value.reason == "bad_camera_info"
    _, _, image3 = frame_messages(gray, CAM, POSE, 2_000_000_002)   # no camera_info of its own: the latest good
    assert len(step.process_image(image3).detections)


def test_pipeline_health_counts_and_reports():
    h = PipelineHealth("atr_ros detector: /uav1/detector", hardware_id="/uav1", window_s=2.0)
    st = h.status()
    assert st.level == st.STALE and st.message == "no input received yet"
    for _ in range(4):
        h.note_received()
    h.note_dropped()
    h.note_skipped("no_pose")
    h.note_skipped("no_pose")
    h.note_rejected("pose")
    h.note_processed(0.020, 0.030)
    h.note_processed(0.040, 0.050)
    v = status_values(h.status())
    assert (v["frames_received"], v["frames_processed"], v["frames_dropped"]) == ("4", "2", "1")
    assert v["skipped.no_pose"] == "2" and v["rejected.pose"] == "1"
    assert float(v["frame_time_ms_mean"]) == pytest.approx(30.0) and float(v["latency_ms_max"]) == pytest.approx(50.0)
    assert float(v["input_rate_hz"]) > 0
    assert h.status().level == h.status().WARN                # problems within the window
    arr = h.array(Header())
    assert arr.status[0].hardware_id == "/uav1"


def _faults_of_a_frame_like_burst() -> int:
    """Page faults of allocating, touching and freeing five 8 MiB arrays, as a frame does."""
    import resource
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    arrays = [np.ones(1 << 20) for _ in range(5)]
    del arrays
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before


def test_building_a_step_keeps_the_memory_a_frame_frees_for_the_next_one(models):
    """After a 12 MiB block's free, glibc serves smaller blocks from its heap and hands back
    to the kernel what lies free at its top beyond 24 MiB: of a burst of 40 MiB of short-lived
    arrays, some 1,500 pages were faulted in again every time. A step (keep_freed_memory) keeps
    them."""
    make_step(models[0])
    big = np.ones(3 << 19)
    del big
    _faults_of_a_frame_like_burst()
    faults = [_faults_of_a_frame_like_burst() for _ in range(3)]
    assert max(faults) < 100, faults


def test_glibc_s_own_settings_in_the_environment_are_left_as_the_user_made_them():
    import subprocess
    import sys
    probe = "from atr_ros.nodes.detector_step import keep_freed_memory; print(keep_freed_memory())"
    for env, want in (({}, "True"), ({"MALLOC_TRIM_THRESHOLD_": "131072"}, "False"),
                      ({"MALLOC_MMAP_THRESHOLD_": "131072"}, "False")):
        out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120,
                             env={**{k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}, **env})
        assert out.returncode == 0 and out.stdout.strip() == want, (env, out.stdout, out.stderr)
