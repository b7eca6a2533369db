"""The class posterior of the contrast statistic (atr_ros.core.detect.class_posterior): a
candidate whose place another class fits almost as well is less sure of its class, and its
score says so; z1, z2 and the decision stay as they are."""
from __future__ import annotations

import math

import numpy as np
import pytest

from atr_ros.core.detect import class_posterior, compete, competition_rank
from atr_ros.core.types import CANDIDATE_DTYPE


def candidates(rows):
    """Candidate records from (row, col, class_id, polarity, z1) tuples, gates J + K = 20."""
    c = np.zeros(len(rows), CANDIDATE_DTYPE)
    for k, (r, q, cls, pol, z1) in enumerate(rows):
        c[k]["row"], c[k]["col"], c[k]["class_id"], c[k]["polarity"], c[k]["z1"] = r, q, cls, pol, z1
        c[k]["z1_open"] = z1
        c[k]["score"] = z1
        c[k]["declared"] = 1
    return c, np.full(len(rows), 20.0)


def kept_and_posterior(c, gates, temperature, overlap=0.5):
    keep = compete(c, gates, overlap, competition_rank(c, 0.7, "fit"), declared_first=False)
    return keep, class_posterior(c, gates, overlap, keep, temperature)


def test_a_near_tie_halves_the_certainty_and_a_clear_win_keeps_it():
    tau = 0.01
    # a sphere (z1 0.90) and a cylinder (0.89) on one place, 2 px apart (radius 0.5 * 20 = 10 px)
    c, g = candidates([(50, 50, 1, 0, 0.90), (51, 51, 2, 0, 0.89)])
    keep, p = kept_and_posterior(c, g, tau)
    assert keep.tolist() == [True, False]
    # two hypotheses whose evidence differs by 0.01 = tau: odds e : 1
    assert p[0] == pytest.approx(math.e / (math.e + 1.0))
    # a clear winner (0.20 ahead of the box): as good as certain
    c, g = candidates([(50, 50, 1, 0, 0.90), (50, 52, 0, 0, 0.70)])
    _, p = kept_and_posterior(c, g, tau)
    assert p[0] > 1 - 1e-8


def test_three_classes_share_the_odds():
    c, g = candidates([(50, 50, 1, 0, 0.90), (50, 51, 2, 0, 0.90), (51, 50, 0, 0, 0.90)])
    keep, p = kept_and_posterior(c, g, 0.02)
    assert keep.sum() == 1 and p[0] == pytest.approx(1 / 3)


def test_only_rivals_at_the_same_place_and_polarity_count():
    # another class 15 px away (outside the 10 px radius) ...
    c, g = candidates([(50, 50, 1, 0, 0.90), (50, 65, 2, 0, 0.90)])
    keep, p = kept_and_posterior(c, g, 0.01)
    assert np.all(p == 1.0) and keep.sum() == 2
    # ... and one of the other polarity (which the competition settles; its class is no rival)
    c, g = candidates([(50, 50, 1, 0, 0.90), (50, 51, 2, 1, 0.90)])
    keep, p = kept_and_posterior(c, g, 0.01)
    assert np.all(p == 1.0)
    # the class's own duplicates are not rivals either
    c, g = candidates([(50, 50, 1, 0, 0.90), (50, 51, 1, 0, 0.895)])
    _, p = kept_and_posterior(c, g, 0.01, overlap=0.5)
    assert np.all(p == 1.0)


def test_temperature_zero_leaves_every_score_alone():
    c, g = candidates([(50, 50, 1, 0, 0.90), (51, 51, 2, 0, 0.90)])
    keep, p = kept_and_posterior(c, g, 0.0)
    assert np.all(p == 1.0) and len(p) == keep.sum()


def test_the_best_rival_of_each_class_counts_once():
    # two cylinder candidates near the sphere: only the better one (0.88) is the cylinder's fit
    c, g = candidates([(50, 50, 1, 0, 0.90), (51, 50, 2, 0, 0.88), (50, 51, 2, 0, 0.80)])
    _, p = kept_and_posterior(c, g, 0.01)
    assert p[0] == pytest.approx(1 / (1 + math.exp(-2.0)))


def test_a_dark_candidate_weighs_its_rivals_with_the_dark_temperature():
    # the same near tie (0.01 apart) as a bright and as a dark pair
    c, g = candidates([(50, 50, 1, 0, 0.90), (51, 51, 2, 0, 0.89), (150, 50, 1, 1, 0.90), (151, 51, 2, 1, 0.89)])
    keep = compete(c, g, 0.5, competition_rank(c, 0.7, "fit"), declared_first=False)
    p = class_posterior(c, g, 0.5, keep, 0.01, dark_temperature=0.02)
    assert keep.tolist() == [True, False, True, False]
    assert p[0] == pytest.approx(math.e / (math.e + 1.0))
    assert p[1] == pytest.approx(math.exp(0.5) / (math.exp(0.5) + 1.0))
    # each temperature 0 leaves its own polarity alone
    p = class_posterior(c, g, 0.5, keep, 0.01, dark_temperature=0.0)
    assert p[1] == 1.0 and p[0] < 1.0
    p = class_posterior(c, g, 0.5, keep, 0.0, dark_temperature=0.02)
    assert p[0] == 1.0 and p[1] < 1.0


def test_a_bad_temperature_is_refused_with_its_name():
    from atr_ros.core.detect import DetectorConfig
    from atr_ros.core.detector_params import DetectorParams
    for name in ("class_temperature", "dark_class_temperature"):
        for bad in (-0.01, 1.5, float("nan")):
            with pytest.raises(ValueError, match=f"{name} must be"):
                DetectorParams(**{name: bad})
            with pytest.raises(ValueError, match=name):
                DetectorConfig(**{name: bad})
        assert getattr(DetectorParams().detector_config(), name) == getattr(DetectorParams(), name)


@pytest.mark.parametrize("bag, classes, tau, rivals", [("ch5_four_frames", ["box", "sphere"], 0.02, True),
                                                       ("dark_targets", ["box", "sphere", "tractor"], 0.005, True),
                                                       ("dark_targets", ["box"], 0.005, False)])
def test_the_pipeline_scores_carry_the_doubt_and_nothing_else_changes(tmp_path, bag, classes, tau, rivals):
    """Sample bags' frames through the detector as `atr detect` builds it, the posterior on and
    off: the same candidates, z1, z2, classes and declarations; no score higher; where another
    class fitted the place nearly as well (chapter 5's box, a sphere candidate too; a faint dark
    sphere of dark_targets, undeclared), lower; with one class, nowhere."""
    from atr_ros.core.params import load_params_file
    from atr_ros.nodes.detector_step import step_from_params_file_values
    from atr_ros.paths import config_path
    from test_detect_modes_sim import REPO, bag_frames, scenario_targets
    params = load_params_file(config_path("detector.yaml"), "detector")
    step = step_from_params_file_values(params, "config/detector.yaml", scenario_targets(tmp_path, classes),
                                        warn=lambda text: None)
    lowered = total = 0
    for info, pose, image in bag_frames(REPO / "bags" / f"{bag}.mcap")[:2]:
        step.add_camera_info(info)
        step.add_pose(pose)
        out = {}
        for t in (tau, 0.0):
            step.pipeline.update(class_temperature=t, dark_class_temperature=2 * t)
            d = step.process_image(image).detections
            out[t] = d[np.lexsort((d["v"], d["u"], d["class_id"]))]
        on, off = out[tau], out[0.0]
        assert len(on) == len(off) > 0
        for f in ("u", "v", "z1", "z2", "class_id", "declared"):
            assert np.array_equal(on[f], off[f]), f
        assert np.all(on["score"] <= off["score"] + 1e-6)
        lowered += int(np.sum(on["score"] < off["score"] - 1e-4))     # by more than a certain p (1 - 1e-6) does
        total += len(on)
    assert lowered < total and (lowered > 0) == rivals
