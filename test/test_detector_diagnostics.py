"""/diagnostics graded as diagnostic_updater's FrequencyStatus does (atr_ros.nodes.diagnostics):
the rules on a health record fed with known times, then a running detector seen by a
/diagnostics subscriber: STALE without input, ERROR when camera_info arrives but no image,
WARN/ERROR when images come slower than expected, OK when they flow."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus

from atr_ros.core.camera import CameraPose, PinholeCamera
from atr_ros.nodes.diagnostics import PipelineHealth, status_values
from atr_ros.tools.procs import ProcessGroup, venv_bin

from test_detector_support import SMALL_TARGETS, DetectorPeer, frame_messages, ros_env

OK, WARN, ERROR, STALE = (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR,
                          DiagnosticStatus.STALE)


def health(**kw) -> PipelineHealth:
    return PipelineHealth.for_period("atr_ros detector: /uav1/detector", 1.0, hardware_id="/uav1",
                                     input_name="image", reference_name="camera_info", **kw)


def feed(h, t0: float, t1: float, rate: float, image=True, info=True, process=True) -> float:
    """Frames at `rate` Hz in [t0, t1): camera_info, image, processed at once. Returns the time
    of the last frame fed (t0 + k / rate, computed without accumulating rounding)."""
    k, last = 0, t0
    while t0 + k / rate < t1:
        t = t0 + k / rate
        if info:
            h.note_reference(t)
        if image:
            h.note_received(t)
            if process:
                h.begin_frame(t)
                h.note_processed(0.01, 0.02, now=t + 0.02)
        last, k = t, k + 1
    return last


def test_no_input_is_stale_and_camera_info_without_images_is_an_error():
    h = health()
    level, message, _ = h.grade(now=h.received._start + 1.0)
    assert level == STALE and message == "no image received yet"
    t0 = h.received._start
    feed(h, t0, t0 + 6.0, 5.0, image=False)
    level, message, snap = h.grade(now=t0 + 6.0)
    assert level == ERROR and "no image in the last 5 s while camera_info arrives" in message
    assert snap["expected_rate_hz"] == pytest.approx(5.0, abs=0.25) and snap["expected_rate_source"] == "camera_info"
    h2 = health()
    last = feed(h2, t0, t0 + 6.0, 5.0)
    assert h2.grade(now=t0 + 20.0)[:2] == (STALE, f"no image for {t0 + 20.0 - last:.1f} s")


@pytest.mark.parametrize("image_rate, level, words", [
    (5.0, OK, "processing at"),
    (4.0, WARN, "below the expected 5.00 Hz (camera_info): about 20 % do not arrive"),
    (2.0, ERROR, "below the expected 5.00 Hz (camera_info): about 60 % do not arrive"),
])
def test_the_image_rate_is_graded_against_the_camera_info_rate(image_rate, level, words):
    h = health()
    t0 = h.received._start
    feed(h, t0, t0 + 8.0, 5.0, image=False)
    feed(h, t0, t0 + 8.0, image_rate, info=False)
    got, message, _ = h.grade(now=t0 + 8.0)
    assert got == level and words in message, message


def test_images_fewer_than_their_camera_infos_are_seen_before_a_window_has_passed_and_at_low_rates():
    h = health()                                  # a 5 s window, 2 Hz: the rate's slack hides 1 Hz
    t0 = h.received._start
    for k in range(4):
        h.note_reference(t0 + 0.5 * k)
    h.note_received(t0 + 0.1)
    h.begin_frame(t0 + 0.1)
    h.note_processed(0.01, 0.02, now=t0 + 0.12)
    level, message, _ = h.grade(now=t0 + 1.6)
    assert level == ERROR and "only 1 of 4 images arrived in the last 5 s (one per camera_info): below the " \
                              "expected, about 75 % do not arrive" in message, message
    h.note_received(t0 + 0.6)
    h.note_received(t0 + 1.1)
    level, message, _ = h.grade(now=t0 + 1.6)      # one image in flight is not a loss
    assert "do not arrive" not in message, message


def test_an_expected_rate_parameter_wins_and_a_faster_input_is_a_warning():
    h = health()
    h.expected_rate_hz = 2.0
    t0 = h.received._start
    feed(h, t0, t0 + 8.0, 5.0)
    level, message, snap = h.grade(now=t0 + 8.0)
    assert level == WARN and "above the expected 2.00 Hz (parameter)" in message
    assert snap["max_acceptable_rate_hz"] == pytest.approx(2.0 * 1.1 + 0.2)


def test_one_long_frame_is_a_warning_that_says_so_not_an_error_nor_ok():
    h = health()
    t0 = h.received._start
    feed(h, t0, t0 + 1.0, 3.0, process=False)      # the first frame is taken and takes 12 s
    h.begin_frame(t0)
    feed(h, t0 + 1.0, t0 + 12.0, 3.0, process=False)
    h.note_dropped(30, now=t0 + 11.0)
    level, message, snap = h.grade(now=t0 + 12.0)
    assert level == WARN and "one frame in progress for 12.0 s" in message and "dropped" in message
    assert snap["frames_processed"] == 0 and "processing" not in message.split(";")[0]
    h.note_processed(12.0, 12.0, now=t0 + 12.0)
    level, message, _ = h.grade(now=t0 + 12.1)
    assert level == WARN and "in progress" not in message


def test_every_frame_skipped_is_an_error_and_some_skipped_a_warning():
    h = health()
    t0 = h.received._start
    t = t0
    while t < t0 + 6.0:
        h.note_reference(t)
        h.note_received(t)
        h.begin_frame(t)
        h.note_skipped("no_pose", now=t)
        t += 0.2
    level, message, _ = h.grade(now=t0 + 6.0)
    assert level == ERROR and "every frame of the last 5 s was skipped (no_pose 25)" in message
    feed(h, t0 + 6.0, t0 + 12.0, 5.0)
    h.note_skipped("bad_image", now=t0 + 11.5)
    level, message, _ = h.grade(now=t0 + 12.0)
    assert level == WARN and "skipped: bad_image 1" in message
    h.set_paused(True)
    assert h.grade(now=t0 + 12.0)[:2] == (OK, "paused (enabled is false): subscribed to nothing")


# --- a running detector, seen from a /diagnostics subscriber -----------------------------------

NS = "/diag_test"
CAMERA = PinholeCamera.from_fov(160, 120, 60.0)
POSE = CameraPose.looking_down([0.0, 0.0, 30.0], 90.0)


class FrameSender:
    """Publishes camera_info + pose at 10 Hz from a thread, with an image every `image_every`
    frames (0: none)."""

    def __init__(self, peer, gray):
        self.peer, self.gray, self.image_every = peer, gray, 1
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self):
        self._thread.start()

    def _run(self):
        k = 0
        while not self._stop.is_set():
            info, pose, image = frame_messages(self.gray, CAMERA, POSE, int(time.time() * 1e9))
            every = self.image_every
            self.peer.send(info, pose, image if every and k % every == 0 else None, gap=0.0)
            k += 1
            self._stop.wait(0.1)

    def stop(self):
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)


def _wait_level(peer, level, words, timeout=10.0) -> dict:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        d = peer.latest_diagnostics()
        if d and d["level"] == level and words in d["message"]:
            return d
        time.sleep(0.05)
    raise AssertionError(f"no status {level!r} with {words!r}; last: {peer.latest_diagnostics()}")


def test_a_running_detector_reports_stale_lost_images_slow_input_and_ok(tmp_path):
    targets = tmp_path / "targets.yaml"
    targets.write_text(SMALL_TARGETS)
    gray = np.full((120, 160), 0.15, np.float32)
    with ProcessGroup(tmp_path / "logs", env=ros_env(tmp_path)) as procs:
        # the three topics of a frame keep no order between them: on a loaded machine an image
        # often comes before its pose, so it waits for it (pose_wait) rather than being skipped
        procs.start("detector", [venv_bin("detector"), "--ros-args", "-r", f"__ns:={NS}",
                                 "-p", f"targets_file:={targets}", "-p", "diagnostics_period:=0.2",
                                 "-p", "pose_wait:=0.5"])
        assert procs.wait_for_log("detector", "detector ready", 30), procs.procs["detector"].tail()
        peer = DetectorPeer(NS, name="diag_peer")
        sender = FrameSender(peer, gray)
        try:
            assert peer.wait_for_subscribers()
            st = _wait_level(peer, STALE, "no image received yet")
            assert st["hardware_id"] == NS
            sender.image_every = 0                         # camera_info and pose only
            sender.start()
            _wait_level(peer, ERROR, "while camera_info arrives")
            # meanwhile the view of those poses is prepared for the images to come (prepare_idle)
            end = time.monotonic() + 10.0
            while int((peer.latest_diagnostics() or {}).get("views_prepared", 0)) < 1 and time.monotonic() < end:
                time.sleep(0.05)
            st = peer.latest_diagnostics()
            assert int(st.get("views_prepared", 0)) == 1 and float(st["prepare_ms"]) > 0, st
            sender.image_every = 4                         # a quarter of the images
            _wait_level(peer, ERROR, "below the expected")
            sender.image_every = 1
            st = _wait_level(peer, OK, "processing at")
            assert float(st["expected_rate_hz"]) == pytest.approx(10.0, rel=0.3)
            assert st["expected_rate_source"] == "camera_info"
            from atr_ros.core.pipeline import STAGES
            stages = {k.split(".", 1)[1]: float(v) for k, v in st.items() if k.startswith("stage_ms.")}
            assert set(stages) == {"decode", "view", *STAGES} and all(v >= 0 for v in stages.values())
            assert sum(stages.values()) > 0
        finally:
            sender.stop()
            peer.close()
