"""Large images reach the detector, and their loss is visible (Fast DDS shared memory, see
config/fastdds.xml and docs/detector.md "Large images"). A real bag of 1920x1080 rgb8 frames
(6.2 MB each) offered reliable, as a camera driver and a simulated bag offer them, is played by
`atr play` to a `detector` process:

- without the shipped profile the detector's best-effort subscription receives few of them,
  and its /diagnostics says so: camera_info arrives but no image, or fewer images than camera_infos;
- with the profile (what the launch files set) every image arrives;
- without the profile but with a qos_overrides params file making the image subscription
  reliable, every image arrives too.
"""
from __future__ import annotations

import subprocess
import threading
import time

import numpy as np
import pytest

from atr_ros.core.camera import CameraPose, PinholeCamera
from atr_ros.interfaces.convert import array_to_image, camera_pose_to_pose, camera_to_camera_info, make_header
from atr_ros.interfaces.qos import reliable_qos
from atr_ros.paths import config_path
from atr_ros.tools.procs import ProcessGroup, venv_bin

from ros_peer import SpinningNode
from test_detector_support import ros_env

NS = "/big"
FRAMES = 4
PERIOD_NS = 500_000_000
START_NS = 1_800_000_000_000_000_000


@pytest.fixture(scope="module")
def big_bag(tmp_path_factory):
    from atr_ros.bag.writer import BagWriter
    path = tmp_path_factory.mktemp("big") / "big.mcap"
    camera = PinholeCamera.from_fov(1920, 1080, 60.0)
    pose = CameraPose.looking_down([0.0, 0.0, 30.0], 90.0)
    with BagWriter(path) as w:             # reliable, keep last 10: what a camera driver offers
        for k in range(FRAMES):
            stamp = START_NS + k * PERIOD_NS
            rgb = np.full((1080, 1920, 3), 30 + k, np.uint8)
            w.write(f"{NS}/camera/camera_info", camera_to_camera_info(camera, make_header(stamp, "cam")), stamp,
                    qos=reliable_qos(10))
            w.write(f"{NS}/pose", camera_pose_to_pose(pose, make_header(stamp, "map")), stamp, qos=reliable_qos())
            w.write(f"{NS}/camera/image_raw", array_to_image(rgb, "rgb8", make_header(stamp, "cam")), stamp,
                    qos=reliable_qos(10))
    return path


class DiagnosticsListener(SpinningNode):
    def __init__(self):
        from diagnostic_msgs.msg import DiagnosticArray

        from atr_ros.nodes.diagnostics import status_values
        super().__init__("big_image_listener")
        self.lock = threading.Lock()
        self.seen: list[dict] = []

        def on_diag(msg):
            for st in msg.status:
                if st.name.endswith(f"{NS}/detector"):
                    with self.lock:
                        self.seen.append({"level": st.level, "message": st.message, **status_values(st)})

        self.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, reliable_qos(50))
        self.start()

    def last(self) -> dict:
        with self.lock:
            return dict(self.seen[-1]) if self.seen else {}


def run_case(tmp_path, bag, profile: bool, params: str | None = None, diagnostics_period: float = 0.2
             ) -> tuple[dict, list[dict]]:
    env = ros_env(tmp_path)
    env.pop("FASTRTPS_DEFAULT_PROFILES_FILE", None)
    if profile:
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = config_path("fastdds.xml")
    args = ["-p", f"diagnostics_period:={diagnostics_period}", "-p", "enabled:=true"]
    if params is not None:
        p = tmp_path / "params.yaml"
        p.write_text(params)
        args += ["--params-file", str(p)]
    with ProcessGroup(tmp_path / "logs", env=env) as procs, DiagnosticsListener() as listener:
        procs.start("detector", [venv_bin("detector"), "--ros-args", "-r", f"__ns:={NS}", *args])
        assert procs.wait_for_log("detector", "detector ready", 30), procs.procs["detector"].tail()
        play = subprocess.run([venv_bin("atr"), "play", str(bag), "--wait-for-subscribers", "30",
                               "--no-progress", "--topics", f"{NS}/camera/image_raw", f"{NS}/camera/camera_info"],
                              capture_output=True, text=True, timeout=60, env=env)
        assert play.returncode == 0, play.stderr
        end = time.monotonic() + 3.0
        while time.monotonic() < end and listener.last().get("frames_received") != str(FRAMES):
            time.sleep(0.1)
        time.sleep(0.3)
        with listener.lock:
            during = list(listener.seen)
        return listener.last(), during


#: Plays of the no-profile case: one must lose images (under load all may arrive in one play).
LOSS_TRIES = 3


def test_without_the_profile_large_images_are_lost_and_diagnostics_say_so(tmp_path, big_bag):
    # how many of the fragmented samples Fast DDS drops depends on the machine's load: without
    # the profile some are lost (most, on a quiet machine; on a loaded one a play may get them
    # all, so it is played again, up to LOSS_TRIES times), and /diagnostics must say so. A 3 s
    # window holds every camera_info of the 2 s play; one image fewer than camera_infos is within
    # the count's slack (the image of the latest camera_info may be on its way), two or more are not
    plays = []
    for k in range(LOSS_TRIES):
        (tmp_path / f"play{k}").mkdir()
        last, during = run_case(tmp_path / f"play{k}", big_bag, profile=False, diagnostics_period=0.6)
        received = int(last["frames_received"])
        plays.append(received)
        if received < FRAMES:
            break
    assert received < FRAMES, f"every image arrived in each of {LOSS_TRIES} plays without the profile: {plays}"
    # the detector knows of a loss by the camera_infos that came without their images: every
    # status whose window holds two or more such camera_infos must say so (the fragments of the
    # images can take the small camera_infos with them, and then fewer of them tell)
    told = [d for d in during if int(d.get("camera_info_in_window", 0)) - int(d.get("received_in_window", 0)) >= 2]
    said = [d for d in told if d["level"] in (b"\x01", b"\x02") and
            ("while camera_info arrives" in d["message"] or "below the expected" in d["message"])]
    assert len(said) == len(told), [(d["level"], d["message"]) for d in told if d not in said]
    assert told or received >= FRAMES - 1 or max(int(d.get("camera_info_in_window", 0)) for d in during) < FRAMES, \
        [(d["level"], d["message"], d.get("camera_info_in_window")) for d in during]


def test_with_the_shipped_profile_every_large_image_arrives(tmp_path, big_bag):
    last, _ = run_case(tmp_path, big_bag, profile=True)
    assert last["frames_received"] == str(FRAMES), last


def test_a_reliable_image_subscription_by_qos_overrides_gets_every_large_image(tmp_path, big_bag):
    params = (f"{NS}/detector:\n  ros__parameters:\n    qos_overrides:\n"
              f"      {NS}/camera/image_raw:\n        subscription:\n          reliability: reliable\n")
    last, _ = run_case(tmp_path, big_bag, profile=False, params=params)
    assert last["frames_received"] == str(FRAMES), last


def test_a_misspelt_qos_override_is_refused(tmp_path):
    p = tmp_path / "params.yaml"
    p.write_text(f"/**:\n  ros__parameters:\n    qos_overrides:\n      {NS}/camera/image_rwa:\n"
                 "        subscription: {reliability: reliable}\n")
    res = subprocess.run([venv_bin("detector"), "--ros-args", "-r", f"__ns:={NS}", "--params-file", str(p)],
                         capture_output=True, text=True, timeout=60, env=ros_env(tmp_path))
    assert res.returncode == 2 and f"unknown parameter qos_overrides.{NS}/camera/image_rwa" in res.stderr, res.stderr
