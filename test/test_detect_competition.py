"""The class competition (atr_ros.core.detect.compete): which class a bright object is declared
as when the templates of several classes pass both thresholds on it."""
from __future__ import annotations

import numpy as np
import pytest

from atr_ros.core.detect import compete, competition_rank, detect
from atr_ros.core.types import CANDIDATE_DTYPE, ClassTemplates, Template
from test_detect_support import thesis_config, box_class, paste, rectangle_mask


def hull_class(t1=0.5, t2=0.8) -> ClassTemplates:
    """A 13 x 25 'tank' hull, yaw 0 (class 3)."""
    return ClassTemplates(3, "tank", [Template(rectangle_mask(24, 12, 0.0), 0.0, (0.0, 0.0))], t1=t1, t2=t2)


def shaded_tank_scene():
    """Dark ground (0.1), a 13 x 25 hull whose shaded sides (0.45) stay below the binarisation
    threshold 0.5, with a sunlit 9 x 9 top (0.9) in the middle, and a separate lit 9 x 9 box."""
    r = np.random.default_rng(3)
    X = (0.1 + 0.01 * r.standard_normal((80, 120))).astype(np.float32)
    paste(X, rectangle_mask(24, 12, 0.0), 30, 40, 0.45)
    paste(X, rectangle_mask(8, 8, 0.0), 30, 40, 0.9)
    paste(X, rectangle_mask(8, 8, 0.0), 50, 100, 0.9)
    return X.clip(0, 1)


@pytest.mark.parametrize("mode", ["fast", "exhaustive"])
def test_large_target_with_a_small_template_inside_is_declared_as_the_large_class(mode):
    X = shaded_tank_scene()
    classes = [box_class(8, t1=0.6, t2=0.8), hull_class()]
    # both classes pass both thresholds on the tank: the box on its lit top (the shaded sides in
    # its ring are below T = 0.5, so its z2 is 1), the hull template over the whole body
    free = detect(X, classes, thesis_config(mode=mode, class_overlap=0.0))
    at_tank = free[(np.hypot(free["row"] - 30, free["col"] - 40) < 3) & (free["declared"] == 1)]
    assert set(at_tank["class_id"].tolist()) == {0, 3}
    box, tank = at_tank[at_tank["class_id"] == 0][0], at_tank[at_tank["class_id"] == 3][0]
    assert box["z1"] > 0.85 and box["z2"] == 1.0
    assert 0.5 <= tank["z1"] < 0.65 and tank["z2"] == 1.0
    # the normalised score prefers the small, all-bright template ...
    assert box["score"] > tank["score"] + 0.1
    # ... the raw dual statistic of eq. 3.1 prefers the template that explains the whole object
    assert competition_rank(tank[None], 0.5, "raw")[0] > 3 * competition_rank(box[None], 0.5, "raw")[0]
    for rule, winner in (("score", 0), ("raw", 3)):
        c = detect(X, classes, thesis_config(mode=mode, competition=rule))
        dec = c[c["declared"] == 1]
        near = dec[np.hypot(dec["row"] - 30, dec["col"] - 40) < 8]
        assert near["class_id"].tolist() == [winner], rule
        # the lone box is a box under either rule: the hull template over it is mostly dark
        lone = dec[np.hypot(dec["row"] - 50, dec["col"] - 100) < 3]
        assert lone["class_id"].tolist() == [0], rule
        assert len(dec) == 2


def test_declared_beats_undeclared_before_any_rank():
    c = np.zeros(2, CANDIDATE_DTYPE)
    c["row"], c["col"] = (10, 11), (10, 10)
    c["class_id"] = (0, 1)
    c["declared"] = (0, 1)
    c["Z1"], c["Z2"], c["score"] = (900, 50), (900, 50), (0.9, 0.6)
    gates = np.array([20.0, 20.0])
    for rule in ("raw", "score"):
        assert compete(c, gates, 0.5, competition_rank(c, 0.5, rule)).tolist() == [False, True]
    c["declared"] = 1
    assert compete(c, gates, 0.5, competition_rank(c, 0.5, "raw")).tolist() == [True, False]
    assert compete(c, gates, 0.5, competition_rank(c, 0.5, "score")).tolist() == [True, False]
    c["Z1"], c["Z2"] = (50, 900), (50, 900)        # now class 1 has the larger raw statistic
    assert compete(c, gates, 0.5, competition_rank(c, 0.5, "raw")).tolist() == [False, True]
    assert compete(c, gates, 0.5).tolist() == [True, False]          # default rank: the score
    with pytest.raises(ValueError, match="competition"):
        thesis_config(competition="loudest")
