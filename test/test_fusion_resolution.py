"""The evidence method's negative evidence depends on what a frame could resolve: a miss weighs
log(1 - p_d(a)) with a the target's apparent size (f * longer side / slant range), so a near miss
counts (almost) the full log(1 - p_detect) and a target far below the detector's resolution
gives (almost) no evidence against it; and the size curve is fitted by maximum likelihood."""
from __future__ import annotations

import math

import numpy as np
import pytest
from test_fusion_helpers import make_detections

from atr_ros.core.camera import CameraPose, PinholeCamera
from atr_ros.core.footprint import FrameView
from atr_ros.core.fusion import ClassInfo, FusionParams, detection_probability, make_fuser
from atr_ros.core.fusion.calibrate import fit_detection_curve

SEC = 1_000_000_000
CAM = PinholeCamera.from_fov(640, 480, 60.0)          # f = 554.3 px
TARGET = (10.0, 20.0)
CLASSES = [ClassInfo("sphere", 2.0, 0.0)]


def nadir_view(altitude: float) -> FrameView:
    return FrameView(CAM, CameraPose.looking_down([TARGET[0], TARGET[1], altitude]), 0.0, 500.0)


def miss_after_hit(altitude: float, params: FusionParams) -> float:
    """Log-odds change when a second UAV looks down on a target from `altitude` and sees nothing
    (its first frame on it, so the change is that one frame's miss LLR)."""
    f = make_fuser("evidence", params, CLASSES)
    near = nadir_view(60.0)
    hit = make_detections([(*TARGET, 0, 0.8, 1.0)], near.pose, np.random.default_rng(0), camera=CAM)
    f.add_frame("/uav1", SEC, hit, near)
    f.flush()
    (track,) = f.tracks.values()
    before = f.log_odds(track)
    f.add_frame("/uav2", 2 * SEC, hit[:0], nadir_view(altitude))
    f.flush()
    assert f.stats()["no_view"] == 0 and len(f.tracks) == 1
    return f.log_odds(track) - before


def test_detection_probability_numbers():
    # p_detect / (1 + (a50 / a) ** k) with the shipped a50 = 4 px, k = 4
    assert detection_probability(40.0, 0.75, 4.0, 4.0) == pytest.approx(0.75 / 1.0001, rel=1e-9)
    assert detection_probability(4.0, 0.75, 4.0, 4.0) == pytest.approx(0.375)
    assert detection_probability(2.0, 0.75, 4.0, 4.0) == pytest.approx(0.75 / 17.0)
    assert detection_probability(1.0, 0.75, 4.0, 4.0) < 0.003
    assert detection_probability(0.0, 0.75, 4.0, 4.0) == 0.0
    assert detection_probability(float("nan"), 0.75, 4.0, 4.0) == 0.0
    assert detection_probability(0.5, 0.75, 0.0, 4.0) == 0.75     # resolution 0: one p_detect everywhere


def test_near_miss_outweighs_far_miss_and_below_resolution_is_nearly_nothing():
    p = FusionParams().with_ros({"evidence.p_detect": 0.75, "evidence.resolution_px": 4.0,
                                 "evidence.resolution_slope": 4.0})  # the test's own, not the shipped tuning
    near = miss_after_hit(60.0, p)                                   # 2 m at 60 m: 18.5 px
    mid = miss_after_hit(250.0, p)                                   # 4.43 px
    far = miss_after_hit(480.0, p)                                   # 2.31 px, inside max_range 500
    a = [CAM.fx * 2.0 / r for r in (60.0, 250.0, 480.0)]
    expect = [math.log1p(-0.75 / (1 + (4.0 / x) ** 4)) for x in a]
    assert near == pytest.approx(expect[0], abs=1e-4) and near == pytest.approx(-1.380, abs=2e-3)
    assert mid == pytest.approx(expect[1], abs=1e-4) and mid == pytest.approx(-0.600, abs=2e-3)
    assert far == pytest.approx(expect[2], abs=1e-4) and -0.1 < far < 0.0
    assert near < mid < far
    # without the size model every miss weighs log(1 - 0.75) = -1.386, near or far
    flat = p.with_ros({"evidence.resolution_px": 0.0})
    assert miss_after_hit(60.0, flat) == pytest.approx(math.log(0.25), abs=1e-9)
    assert miss_after_hit(480.0, flat) == pytest.approx(math.log(0.25), abs=1e-9)


def test_resolution_parameters_are_validated():
    with pytest.raises(ValueError, match="evidence.resolution_px"):
        FusionParams().with_ros({"evidence.resolution_px": -1.0})
    with pytest.raises(ValueError, match="evidence.resolution_slope"):
        FusionParams().with_ros({"evidence.resolution_slope": 0.0})
    with pytest.raises(ValueError, match="evidence.resolution_px"):
        FusionParams().with_ros({"evidence.resolution_px": float("nan")})


def test_fit_detection_curve_recovers_a_known_curve_and_sees_none_in_flat_data():
    rng = np.random.default_rng(3)
    a = np.exp(rng.uniform(np.log(1.0), np.log(60.0), 4000))
    truth = 0.8 / (1.0 + (6.0 / a) ** 3.0)
    fit = fit_detection_curve(a, rng.random(a.size) < truth)
    assert fit["p_detect"] == pytest.approx(0.8, abs=0.03)
    assert fit["resolution_px"] == pytest.approx(6.0, rel=0.1)
    assert fit["resolution_slope"] == pytest.approx(3.0, rel=0.25)
    assert fit["gain"] > 100 and fit["smallest_px"] == pytest.approx(a.min())
    # sizes all well above resolution, one detection rate: no size dependence to find
    b = rng.uniform(10.0, 80.0, 400)
    flat = fit_detection_curve(b, rng.random(b.size) < 0.75)
    assert flat["gain"] < 2.0 and flat["p_detect"] == pytest.approx(0.75, abs=0.07)
    with pytest.raises(ValueError):
        fit_detection_curve([1.0, -2.0], [1, 0])
    with pytest.raises(ValueError):
        fit_detection_curve([], [])
