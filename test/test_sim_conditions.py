"""The robustness suite's conditions: each seed draws one valid scenario, the same every time,
with the ranges docs/suite.md promises."""
import math

import numpy as np
import pytest

from atr_ros.core.models import load_targets
from atr_ros.paths import config_path
from atr_ros.sim.conditions import CONDITIONS, condition_scenario
from atr_ros.sim.frames import Simulator
from atr_ros.sim.scenario import scenario_from_dict

TARGETS = config_path("suite_targets.yaml")
MODELS = load_targets(TARGETS)
DEPRESSION = {"thesis": (80, 90), "oblique": (55, 70)}


def draw(cond, seed, **kw):
    return condition_scenario(cond, seed, MODELS, TARGETS, **kw)


def test_suite_targets_have_the_outsiders_classes_and_no_thresholds():
    assert [(m.name, m.shape) for m in MODELS] == [("box", "box"), ("sphere", "sphere"), ("cylinder", "cylinder")]
    with open(TARGETS) as f:
        assert "thresholds" not in f.read().split("targets:")[1]


@pytest.mark.parametrize("cond", CONDITIONS)
def test_each_condition_draws_a_valid_scenario_in_its_ranges(cond):
    for seed in (11, 12, 13):
        doc = draw(cond, seed)
        sc = scenario_from_dict(doc, source=f"{cond}.yaml")
        uav = sc.uavs[0]
        f = 320.0 / math.tan(math.radians(uav.camera.hfov_deg) / 2)
        assert (uav.camera.width, uav.camera.height) == (640, 480) and 500 <= f <= 540
        assert 30 <= uav.trajectory.altitude <= 45
        lo, hi = DEPRESSION.get(cond, (60, 90))
        assert lo <= uav.camera.depression_deg <= hi
        assert 2 <= len(sc.targets) <= 5 and uav.pose_noise.position_std_m > 0
        assert 0.5 <= sc.sensor.gain <= 1.5 and 0.6 <= sc.sensor.gamma <= 1.6
        assert 20 <= sc.lighting.sun_elevation_deg <= 90
        assert all(t.placement.position is not None and t.specular is not None for t in sc.targets)
        if cond == "dark":
            assert all(t.albedo <= 0.2 for t in sc.targets) and sc.ground.base.albedo >= 0.45
        elif cond == "textured":
            assert sc.ground.photo is not None
        else:
            assert all(t.albedo >= 0.55 for t in sc.targets)


def test_same_seed_same_scene_and_frames_other_seed_or_condition_other_scene():
    a, b = draw("cluttered", 5), draw("cluttered", 5)
    assert a == b
    assert draw("cluttered", 6) != a
    assert draw("oblique", 5)["targets"] != a["targets"]
    sa = Simulator(scenario_from_dict(a, source="a.yaml"))
    sb = Simulator(scenario_from_dict(b, source="b.yaml"))
    fa, fb = sa.frame(0, 1), sb.frame(0, 1)
    assert np.array_equal(fa.image, fb.image) and np.array_equal(fa.ground_truth, fb.ground_truth)
    assert fa.pose.t.tolist() == fb.pose.t.tolist()


def test_every_frame_sees_every_target_and_targets_keep_apart():
    for cond in CONDITIONS:
        sc = scenario_from_dict(draw(cond, 21, frames=2), source="t.yaml")
        sim = Simulator(sc)
        for k in range(2):
            f = sim.frame(0, k)
            assert len(f.ground_truth) == len(sc.targets), (cond, k)
            assert np.all((f.ground_truth["u"] >= 0) & (f.ground_truth["u"] < 640))
        pos = np.array([t.placement.position for t in sc.targets])
        d = np.hypot(*(pos[:, None, :] - pos[None, :, :]).transpose(2, 0, 1))
        assert np.all(d[np.triu_indices(len(pos), 1)] >= 5.0)


def test_bad_requests_are_refused():
    with pytest.raises(ValueError, match="unknown condition 'foggy'"):
        draw("foggy", 1)
    with pytest.raises(ValueError, match="seed must be >= 0"):
        draw("thesis", -1)
