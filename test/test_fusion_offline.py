"""`atr fuse` over hand-made detection bags (as `atr detect` writes them), the params file, and
bad input."""
from __future__ import annotations

import os

import numpy as np
import pytest
from test_fusion_helpers import CAMERA, OBJECTS, SPHERES, nearest, thesis_ch5_frames, write_params_file

from atr_ros.bag.reader import BagReader
from atr_ros.bag.writer import BagWriter
from atr_ros.core.fusion import PARAMETERS, FusionParams
from atr_ros.core.records import FUSED_DTYPE
from atr_ros.interfaces.convert import camera_pose_to_pose, camera_to_camera_info, make_header, pointcloud2_to_records
from atr_ros.interfaces.convert import records_to_pointcloud2
from atr_ros.tools import fuse

SEC = 1_000_000_000


def write_detection_bag(path, ns="/uav1", detections_first=False, frames=None):
    """A bag like `atr detect`'s: NS/atr/detections plus NS/pose and NS/camera/camera_info copies."""
    with BagWriter(str(path)) as w:
        for stamp, dets, view in frames or thesis_ch5_frames():
            h = make_header(stamp, "map")
            msgs = [(f"{ns}/camera/camera_info", camera_to_camera_info(CAMERA, h)),
                    (f"{ns}/pose", camera_pose_to_pose(view.pose, h)),
                    (f"{ns}/atr/detections", records_to_pointcloud2(dets, h))]
            for topic, msg in (msgs[::-1] if detections_first else msgs):
                w.write(topic, msg, stamp)
    return str(path)


def read_fused(path):
    with BagReader(str(path)) as r:
        assert r.topics["/atr/fused"] == "sensor_msgs/msg/PointCloud2"
        assert r.topics["/atr/fused_markers"] == "visualization_msgs/msg/MarkerArray"
        return [(t, pointcloud2_to_records(m, FUSED_DTYPE), m.header) for _, m, t in r.decoded(topics=["/atr/fused"])]


@pytest.mark.parametrize("method", ["geometric", "relative", "evidence"])
def test_fuse_bag_reproduces_thesis_ch5(tmp_path, method, capsys):
    bag = write_detection_bag(tmp_path / "det.mcap", detections_first=True)
    out = tmp_path / "fused.mcap"
    hand = write_params_file(tmp_path / "hand.yaml")      # the hand-made scores' thresholds
    assert fuse.main([bag, "-o", str(out), "--params", hand, "--method", method]) == 0
    fused = read_fused(out)
    # 2 Hz in bag time over the 3 s from the first to the last frame (ticks 1.0 .. 3.5 s), plus the final state
    assert [t for t, _, _ in fused] == [SEC + k * SEC // 2 for k in range(6)] + [4 * SEC]
    assert all(h.frame_id == "map" and h.stamp.sec * SEC + h.stamp.nanosec == t for t, _, h in fused)
    final = fused[-1][1]
    dec = final[final["declared"] == 1]
    assert len(dec) == 3 and all(nearest(dec, *OBJECTS[n][:2])[0] < 0.3 for n in SPHERES)
    assert "3 declared" in capsys.readouterr().err


def test_fuse_two_bags_two_uavs(tmp_path):
    frames = thesis_ch5_frames()
    a = write_detection_bag(tmp_path / "a.mcap", "/uav1", frames=frames[:2])
    b = write_detection_bag(tmp_path / "b.mcap", "/uav2", frames=frames[2:])
    out = tmp_path / "fused.mcap"
    assert fuse.main([a, b, "-o", str(out), "--params", write_params_file(tmp_path / "hand.yaml"),
                      "--method", "geometric", "--quiet"]) == 0
    final = read_fused(out)[-1][1]
    dec = final[final["declared"] == 1]
    assert len(dec) == 3 and set(dec["n_uavs"]) == {2} and set(dec["n_obs"]) == {4}


def test_config_fusion_yaml_declares_every_parameter_with_its_default():
    import yaml
    doc = yaml.safe_load(open("config/fusion.yaml"))["/**"]["ros__parameters"]
    flat = {}
    for k, v in doc.items():
        if isinstance(v, dict):
            flat.update({f"{k}.{kk}": vv for kk, vv in v.items()})
        else:
            flat[k] = v
    assert set(flat) == {s.name for s in PARAMETERS} - {"input_topics"}
    assert fuse.params_from_file("config/fusion.yaml") == FusionParams()
    assert all(getattr(FusionParams(), s.attr) == (tuple(s.default) if isinstance(s.default, list) else s.default)
               for s in PARAMETERS)


@pytest.mark.parametrize("case", ["missing_bag", "corrupt_bag", "no_detections", "bad_yaml", "bad_value",
                                  "unknown_param", "same_output", "missing_topic"])
def test_bad_input_one_line_and_no_output(tmp_path, capsys, case):
    good = write_detection_bag(tmp_path / "det.mcap")
    out = tmp_path / "out.mcap"
    args = [good, "-o", str(out)]
    if case == "missing_bag":
        args = [str(tmp_path / "nope.mcap"), "-o", str(out)]
        expect = "nope.mcap"
    elif case == "corrupt_bag":
        bad = tmp_path / "bad.mcap"
        bad.write_bytes(open(good, "rb").read()[:300])
        args, expect = [str(bad), "-o", str(out)], "bad.mcap"
    elif case == "no_detections":
        with BagWriter(str(tmp_path / "empty.mcap")) as w:
            w.write("/uav1/pose", camera_pose_to_pose(thesis_ch5_frames()[0][2].pose, make_header(1, "map")), 1)
        args, expect = [str(tmp_path / "empty.mcap"), "-o", str(out)], "atr/detections"
    elif case in ("bad_yaml", "bad_value", "unknown_param", "missing_topic"):
        p = tmp_path / "p.yaml"
        p.write_text({"bad_yaml": "/**:\n  ros__parameters: [\n",
                      "bad_value": "/**:\n  ros__parameters:\n    evidence:\n      p_detect: 2.0\n",
                      "unknown_param": "/**:\n  ros__parameters:\n    gate_sigmas: 2.0\n",
                      "missing_topic": "/**:\n  ros__parameters:\n    input_topics: [/uav9/atr/detections]\n"}[case])
        args += ["--params", str(p)]
        expect = {"bad_yaml": "p.yaml", "bad_value": "evidence.p_detect", "unknown_param": "gate_sigmas",
                  "missing_topic": "/uav9/atr/detections"}[case]
    elif case == "same_output":
        args, expect = [good, "-o", good], "must not be an input"
    assert fuse.main(args) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and expect in err, err
    assert not out.exists() and not [f for f in os.listdir(tmp_path) if f.startswith("out")]
    if case == "same_output":
        assert os.path.getsize(good) > 0


def test_atr_cli_dispatches_fuse(tmp_path):
    import subprocess
    import sys
    bag = write_detection_bag(tmp_path / "det.mcap")
    out = tmp_path / "f.mcap"
    r = subprocess.run([os.path.join(os.path.dirname(sys.executable), "atr"), "fuse", bag, "-o", str(out),
                        "--params", write_params_file(tmp_path / "hand.yaml"), "--method", "relative"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    final = read_fused(out)[-1][1]
    assert int(final["declared"].sum()) == 3
    assert np.isfinite(final["x"]).all()


def test_camera_mount_turns_body_poses_into_the_optical_views(tmp_path):
    """With NS/pose the body pose, `camera_mount` (the detector's parameter and mount_transform)
    gives the fusion the same views, so the same fused result, as the optical poses; without it
    the views are wrong and the negative evidence differs."""
    from atr_ros.core.camera import CameraPose
    from atr_ros.core.footprint import FrameView
    from atr_ros.core.camera import mount_transform
    from test_fusion_helpers import hand_params
    mount = [0.2, -0.1, 0.3, 0.05, -0.4, 1.2]
    R_m, t_m = mount_transform(mount)
    body_frames = []
    for stamp, dets, view in thesis_ch5_frames():
        R_b = view.pose.R @ R_m.T
        body = CameraPose(R_b, view.pose.t - R_b @ t_m)
        assert np.allclose(body.compose(R_m, t_m).R, view.pose.R) and np.allclose(body.compose(R_m, t_m).t, view.pose.t)
        body_frames.append((stamp, dets, FrameView(CAMERA, body, 0.0, 500.0)))
    optical = write_detection_bag(tmp_path / "optical.mcap")
    body = write_detection_bag(tmp_path / "body.mcap", frames=body_frames)
    p_plain = write_params_file(tmp_path / "plain.yaml")
    p_mount = write_params_file(tmp_path / "mount.yaml", hand_params(camera_mount=tuple(mount)))
    results = {}
    for name, bag, params in (("optical", optical, p_plain), ("body+mount", body, p_mount), ("body", body, p_plain)):
        out = tmp_path / f"fused_{name}.mcap"
        assert fuse.main([bag, "-o", str(out), "--params", params, "--method", "evidence", "--quiet"]) == 0
        results[name] = read_fused(out)[-1][1]
    a, b, c = results["optical"], results["body+mount"], results["body"]
    assert len(a) == len(b) == 4
    for f in ("x", "y", "score", "declared", "n_obs"):
        assert np.allclose(a[f], b[f], atol=1e-6), f
    # without the mount the body poses' views do not see the box's missed frame: another score
    assert len(c) != len(a) or not np.allclose(a["score"], c["score"], atol=1e-3)
    # a bad mount is refused with the parameter's name
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    camera_mount: [0.0, 1.0]\n")
    with pytest.raises(ValueError, match="camera_mount"):
        fuse.params_from_file(str(bad))
