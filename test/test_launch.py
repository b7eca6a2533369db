"""The launch files (launch/*.launch.xml) run with `atr launch`: the subset of the ROS 2 launch
XML front-end it reads (substitutions, conditions, includes and their scoping, command-line
splitting) and what it refuses by name, then real bring-ups: the detector launch file starts a
detector that publishes and detects, the swarm launch file starts N detectors, the fusion and the
recorder, and Ctrl-C stops them all with a complete bag."""
from __future__ import annotations

import os
import signal
import subprocess
import time

import numpy as np
import pytest

from atr_ros.paths import share_dir
from atr_ros.tools.launch import LaunchError, load_launch, parse_substitutions, safe_eval
from atr_ros.tools.procs import venv_bin

from test_detector_support import SMALL_TARGETS, DetectorPeer, frame_messages, ros_env, synthetic_frame

LAUNCH = os.path.join(share_dir(), "launch")


def write(tmp_path, text: str, name: str = "t.launch.xml") -> str:
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def argv_of(launch, name):
    return next(p for p in launch.processes if p.name == name).argv


def test_the_shipped_launch_files_resolve_to_our_executables():
    det = load_launch(os.path.join(LAUNCH, "detector.launch.xml"), {"namespace": "uav7", "image": "cam/image"})
    (proc,) = det.processes
    assert proc.name == "uav7_detector" and proc.argv[0] == venv_bin("detector")
    assert proc.argv[1:] == ["--ros-args", "-r", "__node:=detector", "-r", "__ns:=/uav7", "--params-file",
                             os.path.join(share_dir(), "config", "detector.yaml"), "-r", "camera/image_raw:=cam/image",
                             "-r", "camera/camera_info:=camera/camera_info", "-r", "pose:=pose"]
    assert proc.env["FASTRTPS_DEFAULT_PROFILES_FILE"] == os.path.join(share_dir(), "config", "fastdds.xml")
    swarm = load_launch(os.path.join(LAUNCH, "swarm.launch.xml"), {"uavs": "4", "record": "true", "bag": "b.mcap"})
    assert [p.name for p in swarm.processes] == ["recorder", "uav1_detector", "uav2_detector", "uav3_detector",
                                                 "uav4_detector", "fusion"]
    assert argv_of(swarm, "recorder")[1:6] == ["record", "-o", "b.mcap", "--all", "--exclude"]
    assert "__ns:=/uav4" in argv_of(swarm, "uav4_detector")
    assert [p.name for p in load_launch(os.path.join(LAUNCH, "swarm.launch.xml"), {"uavs": "1"}).processes] == \
        ["uav1_detector", "fusion"]


def test_substitutions_conditions_and_scoping_follow_ros2_launch(tmp_path):
    inner = write(tmp_path, '<launch><arg name="who" default="inner"/><let name="leaked" value="yes"/>'
                            '<node pkg="atr_ros" exec="fusion" name="$(var who)"/></launch>', "inner.launch.xml")
    outer = write(tmp_path, f'''<launch>
  <arg name="n" default="2"/>
  <arg name="flag" default="false"/>
  <set_env name="ATR_TEST_ENV" value="$(env ATR_TEST_MISSING fallback)"/>
  <group>
    <push-ros-namespace namespace="team"/>
    <include file="inner.launch.xml"><arg name="who" value="a"/></include>
  </group>
  <include file="{inner}" if="$(eval &quot;$(var n) &gt;= 2 and '$(var flag)' == 'false'&quot;)"><arg name="who" value="b"/></include>
  <node pkg="atr_ros" exec="detector" name="d" namespace="/abs" unless="$(var flag)"
        args="x$(var n) 'two words' $(var leaked)">
    <param name="a" value="1"/>
    <env name="ATR_NODE_ENV" value="$(dirname)"/>
  </node>
  <executable cmd="$(exec-in-package atr atr_ros) --help" name="help"/>
</launch>''')
    launch = load_launch(outer, {"n": "3"}, env={"PATH": os.environ["PATH"]})
    assert [p.name for p in launch.processes] == ["team_a", "b", "abs_d", "help"]
    assert "__ns:=/team" in argv_of(launch, "team_a") and "__ns:=/team" not in argv_of(launch, "b")
    d = next(p for p in launch.processes if p.name == "abs_d")
    assert d.argv[1:4] == ["x3", "two words", "yes"]            # the include's <let> leaked, as in ros2 launch
    assert d.argv[4:] == ["--ros-args", "-r", "__node:=d", "-r", "__ns:=/abs", "-p", "a:=1"]
    assert d.env["ATR_TEST_ENV"] == "fallback" and d.env["ATR_NODE_ENV"] == str(tmp_path)
    assert argv_of(launch, "help") == [venv_bin("atr"), "--help"]
    assert parse_substitutions("a$(var x)b") == ["a", parse_substitutions("$(var x)")[0], "b"]
    assert safe_eval("3 >= 2 and 'a' != 'b'", "f") is True


@pytest.mark.parametrize("body, words", [
    ('<timer period="1"/>', "<timer> is not supported by atr launch"),
    ('<node pkg="atr_ros" exec="detector" respawn="true"/>', "attribute(s) respawn are not supported"),
    ('<node pkg="usb_cam" exec="usb_cam_node_exe"/>', "runs only atr_ros's executables"),
    ('<node pkg="atr_ros" exec="detector" args="$(command ls)"/>', "substitution $(command) is not supported"),
    ('<arg name="must"/>', "argument 'must' is required"),
    ('<let name="x" value="$(eval &quot;__import__(\'os\').getcwd()&quot;)"/>', "does not evaluate"),
    ('<node pkg="atr_ros" exec="detector" if="maybe"/>', "not true/false/1/0"),
    ('<node pkg="atr_ros" exec="detector" args="$(var nope)"/>', "no argument 'nope' is set here"),
    ('<include file="missing.launch.xml"/>', "missing.launch.xml: launch file not found"),
    ('<node pkg="atr_ros" exec="detector"', "not valid XML"),
])
def test_what_atr_launch_does_not_support_is_refused_by_name(tmp_path, body, words):
    path = write(tmp_path, f"<launch>{body}</launch>")
    with pytest.raises(LaunchError, match=None) as e:
        load_launch(path, {})
    assert words in str(e.value), str(e.value)


def test_python_and_yaml_launch_files_are_refused_by_name(tmp_path):
    for name in ("x.launch.py", "x.launch.yaml"):
        path = write(tmp_path, "launch: []\n", name)
        with pytest.raises(LaunchError, match="atr launch reads XML launch files"):
            load_launch(path, {})


def test_the_command_refuses_an_undeclared_argument_with_one_line(tmp_path):
    res = subprocess.run([venv_bin("atr"), "launch", "swarm.launch.xml", "uvas:=2"], capture_output=True,
                         text=True, timeout=30)
    assert res.returncode == 2 and res.stderr.count("\n") == 1
    assert "argument(s) uvas are not declared" in res.stderr


def _params(tmp_path, extra: str = "") -> str:
    targets = tmp_path / "targets.yaml"
    targets.write_text(SMALL_TARGETS)
    p = tmp_path / "detector.yaml"
    p.write_text(f"/**:\n  ros__parameters:\n    targets_file: {targets}\n    diagnostics_period: 0.2\n"
                 f"    max_pose_age: 0.5\n{extra}")
    return str(p)


def _stop(proc) -> str:
    os.killpg(proc.pid, signal.SIGINT)
    out, _ = proc.communicate(timeout=40)
    return out


def test_detector_launch_file_brings_up_a_detector_that_publishes(tmp_path):
    from atr_ros.core.camera import CameraPose, PinholeCamera
    from atr_ros.core.models import load_targets
    camera, pose = PinholeCamera.from_fov(320, 240, 60.0), CameraPose.looking_down([0.0, 0.0, 30.0], 90.0)
    params = _params(tmp_path)
    proc = subprocess.Popen([venv_bin("atr"), "launch", "detector.launch.xml", "namespace:=launched",
                             f"params_file:={params}", "--log-dir", str(tmp_path / "logs")],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=ros_env(tmp_path), start_new_session=True)
    peer = DetectorPeer("/launched", name="launch_peer")
    try:
        assert peer.wait_for_subscribers(timeout=30), "the launched detector never subscribed"
        gray = synthetic_frame(load_targets(str(tmp_path / "targets.yaml")), camera, pose, [(0, 3.0, 2.0, 0.4)])
        for k in range(3):          # the first frame may meet a reader that has not matched yet
            stamp = 1_000_000_000 * (k + 1)
            peer.send(*frame_messages(gray, camera, pose, stamp))
            got = peer.wait_detections(stamp, timeout=10)
            if got is not None:
                break
        assert got is not None and (got[0]["declared"] == 1).any()
        assert peer.latest_diagnostics()["hardware_id"] == "/launched"
    finally:
        peer.close()
        out = _stop(proc)
    assert proc.returncode == 0, out
    assert "[uav1_detector]" not in out and "[launched_detector]" in out and "detector ready" in out
    assert (tmp_path / "logs" / "launched_detector.log").is_file()


def test_swarm_launch_file_brings_up_detectors_fusion_and_recorder(tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray

    from atr_ros.bag.reader import BagReader
    from atr_ros.interfaces.qos import reliable_qos
    from ros_peer import SpinningNode

    bag = tmp_path / "swarm.mcap"
    proc = subprocess.Popen([venv_bin("atr"), "launch", "swarm.launch.xml", "uavs:=2", "record:=true",
                             f"bag:={bag}", f"detector_params:={_params(tmp_path)}", "--log-dir", str(tmp_path / "logs")],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=ros_env(tmp_path), start_new_session=True)
    names = set()
    with SpinningNode("swarm_watch") as watch:
        watch.node.create_subscription(DiagnosticArray, "/diagnostics",
                                       lambda m: names.update(s.name for s in m.status), reliable_qos(50))
        watch.start()
        want = {"atr_ros detector: /uav1/detector", "atr_ros detector: /uav2/detector", "atr_ros fusion: /fusion"}
        end = time.monotonic() + 60
        while time.monotonic() < end and not want <= names:
            time.sleep(0.1)
        time.sleep(1.5)                          # the recorder subscribes to what it discovers
    out = _stop(proc)
    assert want <= names, (names, out[-3000:])
    assert proc.returncode == 0, out
    with BagReader(bag) as r:
        assert r.message_count("/diagnostics") > 0 and r.message_count("/atr/fused") > 0, r.topics
        assert not any("/camera/" in t for t in r.topics)
