"""The detector of chapter 3: the worked example of Fig. 3.7/3.8, clustering, several classes,
polarity, the binarisation rules, the single-target detector (eq. 3.1) and validation."""
from __future__ import annotations

import math

import numpy as np
import pytest

from atr_ros.core import operators as op
from atr_ros.core.detect import DetectorConfig, detect, detect_single
from atr_ros.core.types import CANDIDATE_DTYPE, ClassTemplates, Template
from test_detect_support import thesis_config, box_class, disk_class, disk_mask, paste, rectangle_mask

BOTH_MODES = [thesis_config(mode="fast"), thesis_config(mode="exhaustive")]


def box_template():
    """A 10 x 10 box inside a 14 x 14 window: 2 px of background all round, like Fig. 3.4's T'."""
    m = np.zeros((14, 14), np.float32)
    m[2:12, 2:12] = 1
    return ClassTemplates(0, "box", [Template(m, 0.0, (0.5, 0.5))], t1=0.8, t2=0.7)


def figure_3_7_scene():
    """Dark ground (0.1), two bright 10 x 10 boxes (0.9) and a big bright 16 x 34 stripe (0.9)."""
    X = np.full((120, 160), 0.1, np.float32)
    X[20:30, 20:30] = 0.9
    X[80:90, 120:130] = 0.9
    X[60:76, 40:74] = 0.9
    return X


@pytest.mark.parametrize("mode", ["fast", "exhaustive"])
def test_worked_example_first_threshold_takes_the_stripe_second_removes_it(mode):
    X = figure_3_7_scene()
    cfg = thesis_config(mode=mode, margin=0.0)      # the template exactly as given (thesis)
    # T1 alone (t2 = 0: everything that passes T1 is declared): two boxes and the stripe
    first_only = detect(X, [ClassTemplates(0, "box", box_template().templates, t1=0.8, t2=0.0)], cfg)
    assert len(first_only) == 3 and first_only["declared"].sum() == 3
    # with T2: the same three cluster maxima of S1, only the two boxes are declared (S2)
    c = detect(X, [box_template()], cfg)
    assert len(c) == 3
    dec = c[c["declared"] == 1]
    assert sorted(zip(dec["wrow"].tolist(), dec["wcol"].tolist())) == [(24, 24), (84, 124)]
    # footprint centre = window centre + offset: the middle of the 10 x 10 box
    assert sorted(zip(dec["row"].tolist(), dec["col"].tolist())) == [(24.5, 24.5), (84.5, 124.5)]
    assert np.allclose(dec["z1"], 0.9, atol=1e-6) and np.allclose(dec["z2"], 1.0)
    assert np.allclose(dec["score"], 0.95, atol=1e-6)
    assert np.allclose(dec["Z1"], 196 - 100 + 90, atol=1e-4)     # JK - |T| + |T| z1
    assert np.allclose(dec["Z2"], 196)                            # |T| + |T'| z2, nothing bright outside
    stripe = c[c["declared"] == 0][0]
    # the stripe's cluster maximum (first in raster order among equal z1): its 14 x 14 window
    # at (64, 44) holds 144 bright pixels, 100 inside the box, 44 of the 96 outside
    assert (int(stripe["wrow"]), int(stripe["wcol"])) == (64, 44)
    assert stripe["z1"] == pytest.approx(0.9, abs=1e-6)
    assert stripe["z2"] == pytest.approx(1 - 44 / 96, abs=1e-6)
    assert stripe["Z2"] == pytest.approx(100 + 96 * (1 - 44 / 96), abs=1e-3)
    assert stripe["z2"] < 0.7 <= dec["z2"].min()


def test_margin_widens_the_second_metric_window():
    """A tightly cropped 10 x 10 box (all ones: |T'| = 0) cannot reject the stripe; the default
    margin of 0.2 * (J + K) / 2 = 2 px restores the worked example."""
    X = figure_3_7_scene()
    tight = ClassTemplates(0, "box", [Template(np.ones((10, 10), np.float32), 0.0, (0.5, 0.5))], t1=0.8, t2=0.7)
    # J + K = 20 now, so the 34 px long stripe holds two cluster maxima: 2 boxes + 2 stripe points
    literal = detect(X, [tight], thesis_config(margin=0.0))
    assert len(literal) == 4 and literal["declared"].sum() == 4 and np.all(literal["z2"] == 1)
    c = detect(X, [tight], thesis_config())
    assert len(c) == 4 and c["declared"].sum() == 2
    assert sorted(c[c["declared"] == 1]["wcol"].tolist()) == [24, 124]
    assert np.allclose(c[c["declared"] == 1]["Z2"], 196)         # 14 x 14 window: |T| + |T'| * 1


def test_clustering_keeps_candidates_at_least_j_plus_k_apart():
    cls = box_template()                                         # J + K = 28
    for gap, expect in ((20, 1), (27, 1), (28, 2), (40, 2)):
        X = np.full((80, 160), 0.1, np.float32)
        X[30:40, 30:40] = 0.9
        X[30:40, 30 + gap:40 + gap] = 0.85                       # the second one is a little dimmer
        for cfg in BOTH_MODES:
            c = detect(X, [cls], thesis_config(mode=cfg.mode, margin=0.0))
            c = c[c["z1"] > 0.84]
            assert len(c) == expect, (gap, cfg.mode)
            assert c["wcol"].min() == 34                         # the brighter one always survives
    # cluster_factor scales the distance
    X = np.full((80, 160), 0.1, np.float32)
    X[30:40, 30:40] = 0.9
    X[30:40, 50:60] = 0.85
    c = detect(X, [cls], thesis_config(margin=0.0, cluster_factor=0.5))
    assert len(c[c["z1"] > 0.84]) == 2


def test_several_classes_with_their_own_thresholds_compete():
    r = np.random.default_rng(5)
    X = (0.15 + 0.02 * r.standard_normal((90, 120))).astype(np.float32).clip(0, 1)
    paste(X, rectangle_mask(11, 11, math.radians(20)), 30, 30, 0.9)
    paste(X, disk_mask(5.5), 60, 90, 0.9)
    boxes = box_class(11, t1=0.8, t2=0.7)
    disks = disk_class(5.5, t1=0.8, t2=0.7)
    for cfg in BOTH_MODES:
        c = detect(X, [boxes, disks], cfg)
        dec = c[c["declared"] == 1]
        assert len(dec) == 2
        box = dec[dec["class_id"] == 0][0]
        disk = dec[dec["class_id"] == 1][0]
        assert (box["row"], box["col"]) == (30, 30) and box["azimuth"] == pytest.approx(math.radians(20))
        assert (disk["row"], disk["col"]) == (60, 90)
        # the disk template fits inside the box too, but the box explains it better: the disk
        # class's candidate there lost the competition and is gone
        near_box = c[np.hypot(c["row"] - 30, c["col"] - 30) < 6]
        assert set(near_box["class_id"].tolist()) == {0}
    # without competition the disk class also declares the box (only the box's corners lie
    # outside the disk's window), with a lower score than the box class
    c = detect(X, [boxes, disks], thesis_config(class_overlap=0.0))
    inside = c[(c["class_id"] == 1) & (np.hypot(c["row"] - 30, c["col"] - 30) < 6)]
    box = c[c["class_id"] == 0][0]
    assert len(inside) == 1 and inside["z1"][0] >= 0.8 and inside["score"][0] < box["score"]
    # a class's own t1 decides its S1: above the disk's z1 its candidate disappears
    strict = disk_class(5.5, t1=0.97, t2=0.7)
    c = detect(X, [boxes, strict], thesis_config())
    assert set(c[c["declared"] == 1]["class_id"].tolist()) == {0}
    assert not np.any(c["class_id"] == 1)


def test_polarity_dark_targets_on_bright_ground():
    X = np.full((70, 90), 0.85, np.float32)
    paste(X, rectangle_mask(11, 11, 0.0), 35, 45, 0.1)
    cls = box_class(11)
    assert detect(X, [cls], thesis_config(polarity="bright"))["declared"].sum() == 0
    for mode in ("fast", "exhaustive"):
        for pol in ("dark", "both"):
            c = detect(X, [cls], thesis_config(polarity=pol, mode=mode))
            dec = c[c["declared"] == 1]
            assert len(dec) == 1 and dec["polarity"][0] == 1
            assert (dec["row"][0], dec["col"][0]) == (35, 45)
            assert dec["z1"][0] == pytest.approx(0.9, abs=1e-5)   # on the inverted image 1 - X


def test_binarisation_rule_matters_on_bright_ground():
    """Ground at 0.55 is 'bright' for T = 0.5, so no window is clean outside the target; Otsu's
    threshold of the frame separates target (0.95) from ground."""
    X = np.full((70, 90), 0.55, np.float32)
    paste(X, rectangle_mask(11, 11, 0.0), 35, 45, 0.95)
    cls = box_class(11, t1=0.9, t2=0.7)
    c = detect(X, [cls], thesis_config(binarize_threshold=0.5))
    assert c["declared"].sum() == 0 and c["z2"].max() == pytest.approx(0.0)
    for rule in ("otsu", "mean+1std"):
        c = detect(X, [cls], thesis_config(binarize_threshold=rule))
        dec = c[c["declared"] == 1]
        assert len(dec) == 1 and (dec["row"][0], dec["col"][0]) == (35, 45) and dec["z2"][0] == 1.0


def test_detect_single_is_the_argmax_of_equation_3_1():
    r = np.random.default_rng(11)
    X = (0.2 + 0.05 * r.random((40, 50))).astype(np.float32)
    paste(X, rectangle_mask(9, 9, math.radians(30)), 20, 31, 0.9)
    paste(X, rectangle_mask(9, 9, 0.0), 8, 8, 0.6)              # a dimmer decoy
    cls = box_class(9, step_deg=30.0)
    a = 0.4
    best, where = -np.inf, None
    for k, t in enumerate(cls.templates):                       # eq. 3.1 straight from the operators
        Zd = op.dual_statistic(X.astype(np.float64), t.mask.astype(np.float64), a, 0.5)
        if Zd.max() > best:
            best, where = Zd.max(), (np.unravel_index(np.argmax(Zd), Zd.shape), k)
    c = detect_single(X, [cls], thesis_config(a=a, margin=0.0))
    assert len(c) == 1
    (i, q), k = where
    assert (int(c["wrow"][0]), int(c["wcol"][0]), int(c["template"][0])) == (i, q, k) == (20, 31, 1)
    assert a * c["Z1"][0] + (1 - a) * c["Z2"][0] == pytest.approx(best, rel=1e-5)
    assert c["declared"][0] == 1
    n = detect_single(X, [cls], thesis_config(a=a, margin=0.0), normalized=True)
    assert (int(n["wrow"][0]), int(n["wcol"][0])) == (20, 31)
    assert n["score"][0] == pytest.approx(a * n["z1"][0] + (1 - a) * n["z2"][0])


def test_targets_at_the_border_use_mean_padding():
    X = np.full((60, 80), 0.1, np.float32)
    X[0:6, 30:41] = 0.9                              # an 11 x 11 box cut by the top border: 6 rows show
    cls = ClassTemplates(0, "box", [Template(np.ones((11, 11), np.float32), 0.0, (0.0, 0.0))], t1=0.8, t2=0.0)
    for mode in ("fast", "exhaustive"):
        assert len(detect(X, [cls], thesis_config(mode=mode))) == 0
    low = ClassTemplates(0, "box", cls.templates, t1=0.5, t2=0.0)
    c = [detect(X, [low], thesis_config(mode=mode)) for mode in ("fast", "exhaustive")]
    assert np.array_equal(c[0], c[1]) and len(c[0]) == 1
    # best window centre (0, 35): 6 image rows of 0.9, 5 rows outside the image at the image mean
    assert (int(c[0]["wrow"][0]), int(c[0]["wcol"][0])) == (0, 35)
    mean = float(X.astype(np.float64).mean())
    assert c[0]["z1"][0] == pytest.approx((66 * 0.9 + 55 * mean) / 121, abs=1e-5)


def test_output_layout_and_empty_results():
    X = np.full((30, 30), 0.1, np.float32)
    c = detect(X, [box_class(7)], thesis_config())
    assert c.dtype == CANDIDATE_DTYPE and len(c) == 0
    assert len(detect(X, [], thesis_config())) == 0
    # a class the template bank refused for this view (no templates) is skipped
    empty = ClassTemplates(3, "refused", [])
    assert len(detect(X, [empty, box_class(7)], thesis_config())) == 0
    X[10:17, 10:17] = 0.9
    c = detect(X.astype(np.float64), [empty, box_class(7)], thesis_config())
    assert len(c) == 1 and c["class_id"][0] == 0


@pytest.mark.parametrize("image,needle", [
    (np.zeros((20, 20), np.uint8), "floating-point"),
    (np.zeros((20, 20), complex), "complex"),
    (np.zeros((0, 20), np.float32), "empty"),
    (np.full((20, 20), np.nan, np.float32), "NaN"),
    (np.full((20, 20), 1.5, np.float32), r"\[0, 1\]"),
    (np.zeros((20, 20, 3), np.float32), "2-D"),
])
def test_bad_images_are_refused(image, needle):
    with pytest.raises(ValueError, match=needle):
        detect(image, [box_class(7)])
    with pytest.raises(ValueError, match=needle):
        detect_single(image, [box_class(7)])


def test_bad_templates_and_config_are_refused():
    X = np.zeros((20, 20), np.float32)
    with pytest.raises(ValueError, match="larger than image"):
        detect(X, [ClassTemplates(0, "big", [Template(np.ones((21, 5), np.float32), 0.0, (0, 0))])])
    with pytest.raises(ValueError, match="only 0 and 1"):
        detect(X, [ClassTemplates(0, "grey", [Template(np.full((3, 3), 0.5, np.float32), 0.0, (0, 0))])])
    with pytest.raises(ValueError, match="no pixel inside"):
        detect(X, [ClassTemplates(0, "void", [Template(np.zeros((3, 3), np.float32), 0.0, (0, 0))])])
    with pytest.raises(ValueError, match="t1"):
        detect(X, [ClassTemplates(0, "x", box_class(5).templates, t1=1.2)])
    with pytest.raises(ValueError, match="sequence of ClassTemplates"):
        detect(X, box_class(5))
    for kwargs, needle in (({"a": 1.5}, "weight a"), ({"polarity": "grey"}, "polarity"),
                           ({"mode": "lazy"}, "mode"), ({"binarize_threshold": "median"}, "binarize_threshold"),
                           ({"screen_scale": 0}, "screen_scale"), ({"screen_offset": 1.0}, "screen_offset"),
                           ({"margin": -1}, "margin"), ({"cluster_factor": 0}, "cluster_factor"),
                           ({"class_overlap": 2}, "class_overlap")):
        with pytest.raises(ValueError, match=needle):
            DetectorConfig(**kwargs)
