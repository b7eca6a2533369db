"""Pausing a detector (`enabled` false, or the ~/enable std_srvs/SetBool service): paused, it has
no subscription on the graph and uses no CPU while images keep coming; enabled again, it
detects. Started with enabled:=false it never subscribes."""
from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest

from atr_ros.core.camera import CameraPose, PinholeCamera
from atr_ros.core.models import load_targets
from atr_ros.tools.procs import ProcessGroup, venv_bin

from test_detector_support import SMALL_TARGETS, DetectorPeer, frame_messages, ros_env, synthetic_frame

NS = "/enable_test"
CAMERA = PinholeCamera.from_fov(320, 240, 60.0)
POSE = CameraPose.looking_down([0.0, 0.0, 30.0], 90.0)


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process (Linux /proc)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def call_enable(peer, value: bool):
    from std_srvs.srv import SetBool
    client = peer.node.create_client(SetBool, f"{NS}/detector/enable")
    assert client.wait_for_service(timeout_sec=10.0)
    future = client.call_async(SetBool.Request(data=value))
    end = time.monotonic() + 10
    while not future.done() and time.monotonic() < end:
        time.sleep(0.02)
    return future.result()


def test_a_paused_detector_subscribes_to_nothing_and_costs_nothing(tmp_path):
    targets = tmp_path / "targets.yaml"
    targets.write_text(SMALL_TARGETS)
    models = load_targets(str(targets))
    gray = synthetic_frame(models, CAMERA, POSE, [(0, 3.0, 2.0, 0.4)], seed=1)
    with ProcessGroup(tmp_path / "logs", env=ros_env(tmp_path)) as procs:
        proc = procs.start("detector", [venv_bin("detector"), "--ros-args", "-r", f"__ns:={NS}",
                                        "-p", f"targets_file:={targets}", "-p", "diagnostics_period:=0.2",
                                        "-p", "max_pose_age:=0.5"])
        assert procs.wait_for_log("detector", "detector ready", 30), proc.tail()
        peer = DetectorPeer(NS, name="enable_peer")
        stop = threading.Event()
        stamps = []

        def stream():        # 10 frames a second, whatever the detector does
            while not stop.is_set():
                stamp = int(time.time() * 1e9)
                stamps.append(stamp)
                peer.send(*frame_messages(gray, CAMERA, POSE, stamp), gap=0.0)
                stop.wait(0.1)

        sender = threading.Thread(target=stream, daemon=True)
        try:
            assert peer.wait_for_subscribers()
            sender.start()
            busy_cpu = cpu_seconds(proc.popen.pid)
            time.sleep(2.0)
            busy_cpu = cpu_seconds(proc.popen.pid) - busy_cpu
            assert peer.wait_counter("frames_processed", 5) > 5
            res = call_enable(peer, False)
            assert res.success and "paused" in res.message
            end = time.monotonic() + 5
            while time.monotonic() < end and (peer.pub_image.get_subscription_count()
                                               or peer.pub_pose.get_subscription_count()
                                               or peer.pub_info.get_subscription_count()):
                time.sleep(0.05)
            assert (peer.pub_image.get_subscription_count(), peer.pub_pose.get_subscription_count(),
                    peer.pub_info.get_subscription_count()) == (0, 0, 0)
            time.sleep(0.5)
            processed = peer.counter("frames_processed")
            idle_cpu = cpu_seconds(proc.popen.pid)
            time.sleep(2.0)
            idle_cpu = cpu_seconds(proc.popen.pid) - idle_cpu
            diag = peer.latest_diagnostics()
            assert diag["message"].startswith("paused") and int(diag["frames_processed"]) == processed
            assert idle_cpu < 0.1 and idle_cpu < 0.25 * busy_cpu, (idle_cpu, busy_cpu)
            res = call_enable(peer, True)
            assert res.success
            assert peer.wait_for_subscribers()
            assert peer.wait_counter("frames_processed", processed, timeout=10) > processed
        finally:
            stop.set()
            sender.join(2.0)
            peer.close()


def test_started_paused_it_never_subscribes(tmp_path):
    with ProcessGroup(tmp_path / "logs", env=ros_env(tmp_path)) as procs:
        proc = procs.start("detector", [venv_bin("detector"), "--ros-args", "-r", f"__ns:={NS}_paused",
                                        "-p", "enabled:=false"])
        assert procs.wait_for_log("detector", "paused (enabled is false)", 30), proc.tail()
        peer = DetectorPeer(f"{NS}_paused", name="paused_peer")
        try:
            assert not peer.wait_for_subscribers(timeout=2.0)
            assert peer.pub_image.get_subscription_count() == 0
            end = time.monotonic() + 5
            while time.monotonic() < end and not peer.latest_diagnostics():
                time.sleep(0.05)
            assert peer.latest_diagnostics()["message"].startswith("paused")
        finally:
            peer.close()
