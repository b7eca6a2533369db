"""Every class at every declared place (`rival_fits`, `contrast_search.rival_s1` /
`rival_records`): a class whose own silhouette proposes nothing at a place is fitted there all
the same and competes for it."""
from __future__ import annotations

import numpy as np
import pytest

from atr_ros.core import contrast_search as cs
from atr_ros.core.detect import DetectorConfig, detect
from atr_ros.core.search import prepare
from atr_ros.core.types import ClassTemplates, Template
from test_detect_support import disk_mask, paste, rectangle_mask


def test_a_rival_fit_is_each_template_s_best_near_where_it_puts_the_place():
    """Against the dense (FFT) evaluation: the best z1 of the polarity over each template's
    window centres within RIVAL_REACH of where its offset puts the footprint centre, inside the
    rectangle of the tile that holds the place."""
    rng = np.random.default_rng(8)
    X = rng.random((60, 90)).astype(np.float32)
    masks = [disk_mask(5), rectangle_mask(7, 11, 0.4), disk_mask(4)]
    offsets = [(0.0, 0.0), (2.0, -3.0), (-1.5, 1.0)]
    prep = prepare(ClassTemplates(0, "t", [Template(m, 0.5 * k, o) for k, (m, o) in enumerate(zip(masks, offsets))]),
                   0.0)
    prep.margins[:] = 2
    img = cs.FrameImage(X, 24)
    dense_r, _ = cs.dense_tile(img, prep, (0, 60, 0, 90))
    tiles = [cs.TileClass((0, 30, 0, 90), prep), cs.TileClass((30, 60, 0, 90), prep)]
    places = np.array([[20.0, 40.0], [31.0, 10.0], [58.0, 88.0], [1.0, 1.0]])
    R = cs.RIVAL_REACH
    for polarity in (0, 1):
        s1, at = cs.rival_s1(img, tiles, places[:, 0], places[:, 1], polarity)
        assert at.tolist() == [0, 1, 2, 3]
        assert s1.tile.tolist() == [0, 1, 1, 0]
        for k, (r, c) in enumerate(places):
            r0, r1, c0, c1 = tiles[int(s1.tile[k])].rect
            best = -np.inf
            for a in range(len(masks)):
                wr, wc = int(np.rint(r - prep.offsets[a, 0])), int(np.rint(c - prep.offsets[a, 1]))
                near = dense_r[a, max(wr - R, r0):min(wr + R + 1, r1), max(wc - R, c0):min(wc + R + 1, c1)]
                if near.size:
                    best = max(best, float((near if polarity == 0 else -near).max()))
            assert float(s1.z1[k]) == pytest.approx(best, abs=1e-4)
            assert r0 <= s1.rows[k] < r1 and c0 <= s1.cols[k] < c1
            a = int(s1.template[k])
            assert (1 if polarity == 0 else -1) * dense_r[a, s1.rows[k], s1.cols[k]] == pytest.approx(best, abs=1e-4)


def test_a_class_under_its_t1_is_fitted_where_another_class_declared_and_wins_by_its_fit():
    """A bright square on noisy ground, two classes: 'square' (its T1 out of reach) and 'disk'
    (the disk inscribed in it). Only the disk passes its T1; with rival_fits the square class is
    fitted at the disk's declared place, fits it better and takes the place; without, the disk
    names it."""
    rng = np.random.default_rng(4)
    X = (0.3 + 0.05 * rng.standard_normal((90, 110))).clip(0.1, 0.9).astype(np.float32)
    paste(X, rectangle_mask(12, 12, 0.0), 45, 55, 0.6)
    classes = [ClassTemplates(0, "square", [Template(rectangle_mask(12, 12, 0.0), 0.0, (0.0, 0.0))], t1=0.999, t2=0.3),
               ClassTemplates(1, "disk", [Template(disk_mask(6), 0.0, (0.0, 0.0))], t1=0.5, t2=0.3)]
    found = {}
    for rival in (False, True):
        found[rival] = detect(X, classes, DetectorConfig(polarity="bright", rival_fits=rival, false_alarm_budget=0.0))
        assert len(found[rival]) == 1
        assert (found[rival]["row"][0], found[rival]["col"][0], found[rival]["declared"][0]) == (45, 55, 1)
    assert found[False]["class_id"][0] == 1 and found[False]["z1"][0] < 0.8
    assert found[True]["class_id"][0] == 0 and found[True]["z1"][0] > 0.95
    with pytest.raises(ValueError, match="rival_fits"):
        DetectorConfig(rival_fits="yes")


def test_a_class_whose_silhouette_passes_no_t1_at_a_place_still_competes_for_it():
    """Two spheres and two upright cylinders at nadir (the simulator's renderer, a 60 degree sun),
    the spheres' T1 out of reach: a sphere's own silhouette never proposes its place, the
    cylinder's (a smaller disk inside the sphere's) does. With rival_fits the sphere class is
    fitted at every declared place all the same and its shading names the spheres; without,
    the only class there is the cylinder."""
    from test_detector_support import named_at_nadir

    named = {rival: named_at_nadir({"rival_fits": rival, "thresholds.sphere.t1": 0.99}, (0.0, 200.0))
             for rival in (False, True)}
    assert named[False]["sphere"] == 0
    assert named[True]["sphere"] >= 2
    assert named[True]["cylinder"] == named[False]["cylinder"] == 4
