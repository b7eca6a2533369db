"""Class names reach the ground station: `atr/classes` (latched) holds the targets list with
names, shapes, sizes and thresholds, and a subscriber that joins after the detector published it
still receives it; the optional vision_msgs/Detection3DArray output names classes by name."""
from __future__ import annotations

import subprocess
import time

import numpy as np
import pytest

from atr_ros.core.records import DETECTION_DTYPE
from atr_ros.interfaces.classes import parse_classes
from atr_ros.interfaces.vision import detection3d_fields, vision_msgs_available
from atr_ros.tools.procs import ProcessGroup, venv_bin

from ros_peer import SpinningNode
from test_detector_support import SMALL_TARGETS, ros_env


class LateListener(SpinningNode):
    def __init__(self, ns):
        from std_msgs.msg import String

        from atr_ros.interfaces.qos import latched_qos
        super().__init__("ground_station", namespace=ns)
        self.got = []
        self.node.create_subscription(String, "atr/classes", self.got.append, latched_qos())
        self.start()


def test_a_late_subscriber_receives_the_class_list(tmp_path):
    targets = tmp_path / "targets.yaml"
    targets.write_text(SMALL_TARGETS)
    with ProcessGroup(tmp_path / "logs", env=ros_env(tmp_path)) as procs:
        procs.start("detector", [venv_bin("detector"), "--ros-args", "-r", "__ns:=/classes_test",
                                 "-p", f"targets_file:={targets}", "-p", "thresholds.sphere.t1:=0.55"])
        assert procs.wait_for_log("detector", "detector ready", 30), procs.procs["detector"].tail()
        time.sleep(1.0)                                   # published long before we join
        with LateListener("/classes_test") as late:
            end = time.monotonic() + 10
            while not late.got and time.monotonic() < end:
                time.sleep(0.05)
            assert late.got, "the late subscriber never received atr/classes"
            data = parse_classes(late.got[-1])
    assert data["targets_file"] == str(targets)
    box, sphere = data["classes"]
    assert (box["class_id"], box["name"], box["shape"], box["size"]) == (0, "box", "box", [2.0, 2.0, 1.0])
    assert (sphere["class_id"], sphere["name"], sphere["shape_params"]) == (1, "sphere", {"radius": 0.8})
    assert sphere["size"] == pytest.approx([1.6, 1.6, 1.6], abs=0.02)
    assert (box["t1"], box["t2"], sphere["t1"], sphere["t2"]) == (0.8, 0.7, 0.55, 0.7)


def _records():
    recs = np.zeros(3, DETECTION_DTYPE)
    recs["x"], recs["y"], recs["z"] = [1.0, 2.0, np.nan], [3.0, 4.0, np.nan], 0.0
    recs["class_id"], recs["score"], recs["azimuth"], recs["declared"] = [0, 1, 0], [0.9, 0.4, 0.7], [0.5, 0.0, 0.0], [1, 0, 0]
    return recs


def test_detection3d_conversion_names_classes_and_centres_boxes():
    fields = detection3d_fields(_records(), ["box", "sphere"], [(2.0, 2.0, 1.0), (1.6, 1.6, 1.6)])
    assert [f["class_id"] for f in fields] == ["box", "sphere"]          # no world position: left out
    assert fields[0]["center"] == (1.0, 3.0, 0.5) and fields[0]["size"] == (2.0, 2.0, 1.0)
    assert fields[0]["yaw"] == pytest.approx(0.5) and fields[1]["score"] == pytest.approx(0.4)


@pytest.mark.skipif(not vision_msgs_available(), reason="vision_msgs is not installed here (not a wheel)")
def test_detection3d_array_message():
    from atr_ros.interfaces.convert import make_header
    from atr_ros.interfaces.vision import detection3d_array
    msg = detection3d_array(_records(), make_header(5, "map"), ["box", "sphere"], [(2.0, 2.0, 1.0), (1.6, 1.6, 1.6)])
    assert len(msg.detections) == 2 and msg.detections[0].results[0].hypothesis.class_id == "box"
    assert msg.detections[1].bbox.center.position.z == pytest.approx(0.8)


@pytest.mark.skipif(vision_msgs_available(), reason="vision_msgs is installed: the output is available")
def test_detection3d_output_without_vision_msgs_is_refused_with_one_line(tmp_path):
    res = subprocess.run([venv_bin("detector"), "--ros-args", "-p", "publish_detection3d:=true"],
                         capture_output=True, text=True, timeout=60, env=ros_env(tmp_path))
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "detector: publish_detection3d is true but vision_msgs is not installed" in res.stderr
