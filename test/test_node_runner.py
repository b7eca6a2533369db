"""Both executables refuse a bad configuration the same way: exit status 2, one line naming the
node and the problem, no traceback (atr_ros.nodes.runner)."""
from __future__ import annotations

import subprocess
import time

import pytest

from atr_ros.tools.procs import venv_bin
from test_detector_support import ros_env


@pytest.mark.parametrize("exe, args, words", [
    ("detector", ["-p", "a:=1.5"], "a"),
    ("detector", ["-p", "targets_file:=/nonexistent/targets.yaml"], "targets"),
    ("fusion", ["-p", "method:=telepathy"], "method"),
])
def test_bad_configuration_exits_2_with_one_line(tmp_path, exe, args, words):
    res = subprocess.run([venv_bin(exe), "--ros-args", *args], capture_output=True, text=True,
                         timeout=60, env=ros_env(tmp_path))
    assert res.returncode == 2, (res.returncode, res.stderr[-2000:])
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert "Traceback" not in res.stderr
    assert any(line.startswith(f"{exe}: ") and words in line for line in lines), res.stderr


def _run(tmp_path, exe, *args, env=None, timeout=60):
    return subprocess.run([venv_bin(exe), *args], capture_output=True, text=True, timeout=timeout,
                          env={**ros_env(tmp_path), **(env or {})})


def _one_line(res, exe, *words):
    assert res.returncode == 2, (res.returncode, res.stderr[-2000:])
    assert "Traceback" not in res.stderr, res.stderr
    lines = [line for line in res.stderr.splitlines() if line.strip() and not line.startswith("[")]
    assert len(lines) == 1 and lines[0].startswith(f"{exe}: "), res.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])


@pytest.mark.parametrize("exe, content, words", [
    ("detector", None, ["params file not found"]),
    ("fusion", None, ["params file not found"]),
    ("detector", "", ["params file is empty"]),
    ("detector", "# only a comment\n", ["params file is empty"]),
    ("detector", "/**:\n  ros__parameters: {a: [1, {\n", ["not valid YAML"]),
    ("detector", "/**:\n  ros__parameters:\n    camera_mount: [0, 'x', 0]\n", ["cannot start ROS", "params file"]),
    ("detector", "/**:\n  ros__parameters:\n    max_rnage: 3.0\n", ["unknown parameter max_rnage"]),
    ("fusion", "/**:\n  ros__parameters:\n    max_rnage: 3.0\n", ["unknown parameter max_rnage"]),
])
def test_a_bad_params_file_is_refused_with_one_line_naming_it(tmp_path, exe, content, words):
    path = tmp_path / "params.yaml"
    if content is not None:
        path.write_text(content)
    res = _run(tmp_path, exe, "--ros-args", "--params-file", str(path))
    _one_line(res, exe, str(path), *words)


def test_a_misspelt_command_line_parameter_is_refused(tmp_path):
    _one_line(_run(tmp_path, "detector", "--ros-args", "-p", "max_rnage:=1.0"), "detector", "max_rnage")


def test_security_enforced_without_a_keystore_is_one_line(tmp_path):
    res = _run(tmp_path, "detector", env={"ROS_SECURITY_ENABLE": "true", "ROS_SECURITY_STRATEGY": "Enforce",
                                          "ROS_SECURITY_KEYSTORE": str(tmp_path / "no_keystore")})
    _one_line(res, "detector", "cannot start ROS", "SECURITY")


@pytest.mark.parametrize("exe, words", [("detector", ["thresholds.<class>.t1", "max_range", "qos_overrides"]),
                                        ("fusion", ["method", "qos_overrides"])])
def test_help_describes_the_parameters_without_starting_the_node(tmp_path, exe, words):
    res = _run(tmp_path, exe, "--help", timeout=30)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith(f"usage: {exe} ") and all(w in res.stdout for w in words)
    assert "ready" not in res.stdout + res.stderr


def test_integers_are_taken_for_doubles_from_params_files_the_command_line_and_at_run_time(tmp_path):
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    from atr_ros.tools.procs import ProcessGroup
    from ros_peer import SpinningNode

    params = tmp_path / "p.yaml"
    params.write_text("/**:\n  ros__parameters:\n    a: 1\n    max_range: 300\n")
    with ProcessGroup(tmp_path / "logs", env=ros_env(tmp_path)) as procs:
        procs.start("detector", [venv_bin("detector"), "--ros-args", "-r", "__ns:=/int_params",
                                 "--params-file", str(params), "-p", "camera_mount:=[0, 0, 1, 0, 0, 0]",
                                 "-p", "ground_height:=2"])
        assert procs.wait_for_log("detector", "detector ready", 60), procs.procs["detector"].tail()
        with SpinningNode("int_params_client") as peer:
            peer.start()
            client = AsyncParameterClient(peer.node, "/int_params/detector")
            assert client.wait_for_services(timeout_sec=10.0)

            def call(future):
                end = time.monotonic() + 10
                while not future.done() and time.monotonic() < end:
                    time.sleep(0.02)
                return future.result()

            got = call(client.get_parameters(["a", "max_range", "camera_mount", "ground_height"])).values
            assert [v.double_value for v in got[:2]] == [1.0, 300.0] and got[3].double_value == 2.0
            assert list(got[2].double_array_value) == [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
            (res,) = call(client.set_parameters([Parameter("a", Parameter.Type.INTEGER, 0)])).results
            assert res.successful, res.reason
            (value,) = call(client.get_parameters(["a"])).values
            assert value.type == 3 and value.double_value == 0.0      # PARAMETER_DOUBLE


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_a_signal_during_a_frame_ends_the_node_silently_with_status_0(tmp_path, sig):
    import signal

    from atr_ros.core.camera import CameraPose, PinholeCamera
    from atr_ros.tools.procs import ProcessGroup
    from test_detector_support import DetectorPeer, frame_messages

    import numpy as np
    # an oblique frame of the five shipped classes searched exhaustively (every template
    # correlated over every tile), its templates rendered on the frame (not prepared from the
    # pose sent first: prepare_idle 0): many seconds, longer than the node waits for a frame in
    # progress at shutdown
    camera = PinholeCamera.from_fov(640, 480, 60.0)
    pose = CameraPose.looking_down([0.0, 0.0, 40.0], 60.0)
    gray = (0.15 + 0.03 * np.random.default_rng(3).standard_normal((480, 640))).astype(np.float32)
    ns = f"/sig_{sig.lower()}"
    with ProcessGroup(tmp_path / "logs", env=ros_env(tmp_path)) as procs:
        proc = procs.start("detector", [venv_bin("detector"), "--ros-args", "-r", f"__ns:={ns}",
                                        "-p", "diagnostics_period:=0.1", "-p", "prepare_idle:=0.0",
                                        "-p", "search_mode:=exhaustive"])
        assert procs.wait_for_log("detector", "detector ready", 60), proc.tail()
        peer = DetectorPeer(ns, name=f"sig_peer_{sig.lower()}")
        try:
            assert peer.wait_for_subscribers()
            info, pose_msg, image = frame_messages(gray, camera, pose, 1_000_000_000)
            peer.send(info, pose_msg)          # both sides matched before the image is sent
            time.sleep(0.5)
            peer.send(info, pose_msg, image)
            assert peer.wait_counter("frames_received", 0, timeout=20) == 1
            time.sleep(0.5)
            diag = peer.latest_diagnostics()
            assert diag["frames_processed"] == "0" and not any(k.startswith("skipped.") for k in diag), diag
        finally:
            peer.close()
        procs.kill("detector", getattr(signal, sig))
        rc = proc.popen.wait(15)
        log = proc.log.read_text()
    assert rc == 0, log[-2000:]
    after_ready = log.split("detector ready", 1)[1]
    assert "ERROR" not in after_ready and "Traceback" not in after_ready and "failed" not in after_ready, after_ready
    assert "stopped during a frame, which is abandoned" in after_ready, after_ready


def test_fusion_takes_qos_overrides_of_uavs_that_join_later(tmp_path):
    from atr_ros.tools.procs import ProcessGroup
    p = tmp_path / "fusion.yaml"
    p.write_text("/**:\n  ros__parameters:\n    qos_overrides:\n      /uav9/atr/detections:\n"
                 "        subscription: {reliability: reliable}\n")
    with ProcessGroup(tmp_path / "logs", env=ros_env(tmp_path)) as procs:
        procs.start("fusion", [venv_bin("fusion"), "--ros-args", "--params-file", str(p)])
        assert procs.wait_for_log("fusion", "fusion ready", 60), procs.procs["fusion"].tail()
