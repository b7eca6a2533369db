"""A bright target's cast shadow is not a dark target (`detect.cast_shadows`,
`DetectorConfig.cast_shadow_factor`): with polarity both, the dark polarity finds the shadow
beside a bright target as a dark blob of the target's size; beside a stronger bright candidate
it keeps a fifth of its score and is never declared."""
from __future__ import annotations

import numpy as np
import pytest

from atr_ros.baselines.frames import TruthBag
from atr_ros.core.detect import DetectorConfig, cast_shadows, mark_cast_shadows
from atr_ros.core.types import CANDIDATE_DTYPE
from atr_ros.nodes.detector_step import step_from_params_file_values
from atr_ros.sim import simulate
from atr_ros.sim.scenario import scenario_from_dict

SUITE_TARGETS = "config/suite_targets.yaml"


def candidates(*rows):
    """(row, col, polarity, score) -> candidate records, all declared."""
    out = np.zeros(len(rows), CANDIDATE_DTYPE)
    for rec, (r, c, pol, score) in zip(out, rows):
        rec["row"], rec["col"], rec["polarity"], rec["score"], rec["declared"] = r, c, pol, score, 1
    return out


def test_a_dark_candidate_beside_a_stronger_bright_one_is_its_shadow():
    c = candidates((50, 50, 0, 0.9),      # a bright target
                   (60, 56, 1, 0.6),      # beside it, weaker: its shadow
                   (58, 44, 1, 0.95),     # beside it, stronger: a dark target of its own
                   (120, 120, 1, 0.5))    # far from it
    gates = np.full(len(c), 20.0)         # J + K of each: reach 0.5 x (20 + 20) = 20 px
    assert cast_shadows(c, gates).tolist() == [False, True, False, False]
    assert not cast_shadows(c[[1, 2, 3]], gates[:3]).any(), "no bright candidate: no shadow"
    assert not cast_shadows(c, np.full(len(c), 5.0)).any(), "out of reach of small gates"


def test_marking_lowers_the_score_and_undeclares_only_the_shadow():
    c = candidates((50, 50, 0, 0.9), (60, 56, 1, 0.6), (120, 120, 1, 0.5))
    gates = np.full(len(c), 20.0)
    off = c.copy()
    mark_cast_shadows(off, gates, 1.0)
    assert np.array_equal(off, c), "factor 1 leaves every candidate as it is"
    mark_cast_shadows(c, gates, 0.2)
    assert c["score"].tolist() == pytest.approx([0.9, 0.12, 0.5])
    assert c["declared"].tolist() == [1, 0, 1]


@pytest.mark.parametrize("bad", [-0.1, 1.5, float("nan"), "0.2", True])
def test_a_bad_factor_is_refused_by_name(bad):
    with pytest.raises(ValueError, match="cast_shadow_factor"):
        DetectorConfig(cast_shadow_factor=bad)


def test_the_shadow_of_a_rendered_sphere_under_a_low_sun(tmp_path):
    # a box, a sphere and a cylinder on light concrete, sun 30 degrees up, little ambient light:
    # each casts a long dark shadow on the side away from the sun
    doc = {"name": "cast_shadows", "seed": 11, "frames": 2, "targets_file": SUITE_TARGETS,
           "ground": {"material": "concrete"}, "appearance": {"polarity": "bright", "contrast": 0.6},
           "lighting": {"sun_azimuth_deg": 120, "sun_elevation_deg": 30, "intensity": 0.8, "ambient": 0.25,
                        "shadows": True},
           "targets": [{"class": "box", "position": [-4, 2], "yaw_deg": 20},
                       {"class": "sphere", "position": [4, -2]}, {"class": "cylinder", "position": [3, 5]}],
           "uavs": [{"name": "uav1", "camera": {"width": 320, "height": 240, "hfov_deg": 50, "rate_hz": 1},
                     "trajectory": {"type": "straight", "start": [0, 0], "heading_deg": 90, "speed": 1.0,
                                    "altitude": 25}}]}
    bag = tmp_path / "shadows.mcap"
    simulate(scenario_from_dict(doc, source="cast_shadows"), str(bag), progress=False)
    frames = list(TruthBag(str(bag)).images())
    assert len(frames) == 2
    results = {}
    for factor in (1.0, None):
        values = {} if factor is None else {"cast_shadow_factor": factor}
        step = step_from_params_file_values(values, "uav1", SUITE_TARGETS)
        results[factor] = [step.pipeline.process(gray, fr.camera, fr.pose) for fr, gray, _ in frames]
    for k, (fr, _, _) in enumerate(frames):
        truth = [(float(t["u"]), float(t["v"])) for t in fr.truth]
        off, on = results[1.0][k], results[None][k]

        def at_target(d):
            return min(np.hypot(d["u"] - u, d["v"] - v) for u, v in truth) <= 8

        # the targets: found, declared and scored alike with and without the rule
        hits = lambda dets: sorted((int(d["class_id"]), round(float(d["score"]), 6), int(d["declared"]))
                                   for d in dets if at_target(d))
        assert len(hits(off)) == 3 and all(h[2] for h in hits(off))
        assert hits(on) == hits(off)
        # without the rule: a candidate on a target's shadow, next after the three targets
        others = [d for d in off if not at_target(d)]
        shadow = max(others, key=lambda d: d["score"])
        sphere = truth[1]
        assert np.hypot(shadow["u"] - sphere[0], shadow["v"] - sphere[1]) < 40 and shadow["score"] > 0.4
        # with it (the default): the same place keeps a fifth of its score, undeclared
        same = [d for d in on if abs(d["u"] - shadow["u"]) < 1 and abs(d["v"] - shadow["v"]) < 1]
        assert len(same) == 1 and not same[0]["declared"]
        assert same[0]["score"] == pytest.approx(0.2 * shadow["score"], rel=1e-5)
