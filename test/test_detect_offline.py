"""`atr detect`: the detector pipeline offline over a bag, run as the real command line."""
from __future__ import annotations

import subprocess

import numpy as np
import pytest

from atr_ros.bag.reader import BagReader
from atr_ros.core.models import load_targets
from atr_ros.core.records import DETECTION_DTYPE
from atr_ros.interfaces.convert import pointcloud2_to_records, stamp_to_ns
from atr_ros.tools.procs import venv_bin

from test_detector_support import SMALL_TARGETS, match, write_synthetic_bag

TRUTH = [(0, 4.0, 2.0, 0.3), (1, -6.0, 6.0, 0.0), (0, 8.0, -8.0, 1.0)]   # farther apart than J + K
FRAMES = 5


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("detect_offline")
    targets = tmp / "targets.yaml"
    targets.write_text(SMALL_TARGETS)
    path = tmp / "in.mcap"
    stamps = write_synthetic_bag(path, load_targets(str(targets)), TRUTH, frames=FRAMES,
                                 spoil={("/uav2", 2): "nan_pose"})
    return tmp, path, targets, stamps


def atr_detect(*args, timeout=120):
    return subprocess.run([venv_bin("atr"), "detect", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def read_detections(path) -> dict[str, dict[int, tuple[int, np.ndarray]]]:
    """topic -> stamp -> (log_time, records)."""
    out: dict[str, dict] = {}
    with BagReader(path) as r:
        topics = [t for t in r.topics if t.endswith("/atr/detections")]
        for topic, msg, log_time in r.decoded(topics=topics):
            assert msg.header.frame_id == "map"
            out.setdefault(topic, {})[stamp_to_ns(msg.header.stamp)] = (log_time, pointcloud2_to_records(msg, DETECTION_DTYPE))
    return out


def test_every_namespace_gets_detections_stamped_like_its_images(bag):
    tmp, path, targets, stamps = bag
    out = tmp / "all.mcap"
    res = atr_detect(path, "-o", out, "--targets", targets)
    assert res.returncode == 0, res.stderr
    assert "/uav1: 5 frames, 5 processed" in res.stderr
    assert "/uav2: 5 frames, 4 processed" in res.stderr and "skipped 1 (bad_pose)" in res.stderr
    with BagReader(out) as r:
        topics = r.topics
        counts = {t: r.message_count(t) for t in topics}
    assert topics == {
        "/uav1/atr/detections": "sensor_msgs/msg/PointCloud2", "/uav1/atr/markers": "visualization_msgs/msg/MarkerArray",
        "/uav1/pose": "geometry_msgs/msg/PoseStamped", "/uav1/camera/camera_info": "sensor_msgs/msg/CameraInfo",
        "/uav2/atr/detections": "sensor_msgs/msg/PointCloud2", "/uav2/atr/markers": "visualization_msgs/msg/MarkerArray",
        "/uav2/pose": "geometry_msgs/msg/PoseStamped", "/uav2/camera/camera_info": "sensor_msgs/msg/CameraInfo"}
    # every pose and camera_info is copied (the bad pose too: the bag keeps what was seen)
    assert counts["/uav1/pose"] == counts["/uav2/pose"] == counts["/uav1/camera/camera_info"] == FRAMES
    assert counts["/uav1/atr/markers"] == FRAMES and counts["/uav2/atr/markers"] == FRAMES - 1
    dets = read_detections(out)
    assert sorted(dets["/uav1/atr/detections"]) == stamps
    assert sorted(dets["/uav2/atr/detections"]) == [s for k, s in enumerate(stamps) if k != 2]
    found = false = n = 0
    for topic in dets:
        for stamp, (log_time, rec) in dets[topic].items():
            assert log_time == stamp
            f, fa = match(rec, [(c, x, y) for c, x, y, _ in TRUTH], gate=2.0)
            found, false, n = found + f, false + fa, n + 1
    assert found / (n * len(TRUTH)) >= 0.9 and false / n <= 0.2


def test_only_the_named_namespaces_and_the_params_file_applies(bag):
    tmp, path, targets, stamps = bag
    params = tmp / "strict.yaml"
    params.write_text(f"/**:\n  ros__parameters:\n    targets_file: {targets}\n"
                      "    thresholds:\n      box: {t1: 0.999, t2: 0.7}\n      zeppelin: {t1: 0.5, t2: 0.5}\n")
    out = tmp / "uav1.mcap"
    res = atr_detect(path, "-o", out, "--params", params, "--ns", "uav1")
    assert res.returncode == 0, res.stderr
    assert "warning: " in res.stderr and "ignoring thresholds.zeppelin.t1: no class 'zeppelin'" in res.stderr
    assert "no section of this params file applies" not in res.stderr
    dets = read_detections(out)
    assert list(dets) == ["/uav1/atr/detections"]
    for _, rec in dets["/uav1/atr/detections"].values():
        assert not rec[(rec["class_id"] == 0) & (rec["declared"] == 1)].size   # box is never declared
        assert rec[rec["class_id"] == 1]["declared"].sum() == 1               # the sphere still is


def _bad(tmp, name, text):
    p = tmp / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("case", ["missing bag", "corrupt bag", "bag without images", "unknown namespace",
                                  "bad params value", "params not YAML", "unknown parameter",
                                  "params at the top level",
                                  "bad targets file", "output is the input"])
def test_bad_input_one_line_nonzero_exit_no_output(bag, case, capsys):
    tmp, path, targets, stamps = bag
    out = tmp / f"bad_{case.replace(' ', '_')}.mcap"
    args = [path, "-o", out, "--targets", targets]
    expect = None
    if case == "missing bag":
        args[0], expect = tmp / "nope.mcap", "nope.mcap"
    elif case == "corrupt bag":
        junk = tmp / "junk.mcap"
        junk.write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)) * 8)
        args[0], expect = junk, "junk.mcap"
    elif case == "bag without images":
        from atr_ros.bag.writer import BagWriter
        from std_msgs.msg import String
        empty = tmp / "strings.mcap"
        with BagWriter(empty) as w:
            w.write("/chatter", String(data="hi"), 1)
        args[0], expect = empty, "camera/image_raw"
    elif case == "unknown namespace":
        args += ["--ns", "/uav9"]
        expect = "no namespace /uav9"
    elif case == "bad params value":
        args += ["--params", _bad(tmp, "p1.yaml", "/**:\n  ros__parameters:\n    a: 2.0\n")]
        expect = "p1.yaml: a must be in [0, 1]"
    elif case == "params not YAML":
        args += ["--params", _bad(tmp, "p2.yaml", "/**: [unclosed\n")]
        expect = "p2.yaml: not valid YAML"
    elif case == "unknown parameter":
        args += ["--params", _bad(tmp, "p3.yaml", "/**:\n  ros__parameters:\n    alpha: 0.5\n")]
        expect = "p3.yaml: unknown parameter(s) alpha"
    elif case == "params at the top level":       # no node section: nothing would apply
        args += ["--params", _bad(tmp, "p4.yaml", "a: 0.5\n")]
        expect = "p4.yaml: 'a' is not a node section"
    elif case == "bad targets file":
        args[4], expect = _bad(tmp, "t.yaml", "targets:\n  - name: blob\n    shape: blob\n"), "t.yaml"
    elif case == "output is the input":
        args[2], expect = path, "must not be an input"
    # the command line's own entry point, in this process (a subprocess per case costs seconds)
    from atr_ros.cli import main
    rc = main(["detect", *map(str, args)])
    err = capsys.readouterr().err
    assert rc == 1, err
    lines = [l for l in err.splitlines() if l.strip()]
    assert len(lines) == 1 and lines[0].startswith("atr detect: "), err
    assert expect in lines[0], lines[0]
    assert not out.exists()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}")]   # no temp file left


def test_a_params_file_for_other_nodes_only_is_said_not_silently_ignored(bag, capsys):
    tmp, path, targets, stamps = bag
    params = _bad(tmp, "fusion_only.yaml", "fusion:\n  ros__parameters:\n    a: 0.5\n")
    out = tmp / "defaults.mcap"
    from atr_ros.cli import main
    assert main(["detect", str(path), "-o", str(out), "--targets", str(targets), "--params", str(params),
                 "--ns", "uav1", "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "fusion_only.yaml: no section of this params file applies to /uav1/detector" in err, err
    assert len(read_detections(out)["/uav1/atr/detections"]) == len(stamps)
