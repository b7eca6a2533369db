"""The Haar-feature boosted cascade (thesis chapter 4): features as scikit-image computes them,
a cascade trained in seconds on tiny synthetic data, exported to OpenCV's cascade XML, loaded by
cv2.CascadeClassifier, deciding exactly as our evaluator does, and finding a planted target."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from skimage.feature import haar_like_feature
from skimage.transform import integral_image

from atr_ros.baselines.haar import (EXTENDED_TYPES, SKIMAGE_TYPES, TILTED_TYPES, FeatureTable, HaarCascade,
                                    Stage, Stump, haar_features, integrals, tilted_integrals,
                                    train_cascade)

W = 16


def target(rng, n):
    """Bright rotated 10 x 5 rectangles on noisy dark ground, centred in the window."""
    out = []
    for _ in range(n):
        img = rng.normal(60, 20, (W, W))
        box = cv2.boxPoints(((W / 2 - 0.5 + rng.normal(0, 0.4), W / 2 - 0.5 + rng.normal(0, 0.4)), (10, 5),
                             rng.uniform(0, 180)))
        m = np.zeros((W, W), np.uint8)
        cv2.fillPoly(m, [np.round(box).astype(np.int32)], 1)
        img[m > 0] = rng.normal(200, 15, int(m.sum())) * rng.uniform(0.7, 1.0)
        out.append(np.clip(img, 0, 255).astype(np.uint8))
    return np.array(out)


def clutter(rng, n):
    """Noise, edges, stripes and bright squares of other sizes: what a cascade must reject."""
    out = []
    for _ in range(n):
        img = rng.normal(60, 20, (W, W))
        k = rng.integers(4)
        if k == 1:
            img[:, rng.integers(W):] += 120
        elif k == 2:
            r = rng.integers(W)
            img[r:r + rng.integers(2, 6)] += 140
        elif k == 3:
            c, s = rng.integers(0, W, 2), rng.integers(3, 12)
            img[c[0]:c[0] + s, c[1]:c[1] + s] += rng.uniform(60, 150)
        out.append(np.clip(img, 0, 255).astype(np.uint8))
    return np.array(out)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    rng = np.random.default_rng(0)
    cascade = train_cascade(target(rng, 250), clutter(rng, 2500), n_stages=6, max_weak=20, n_features=1200, seed=1)
    path = str(tmp_path_factory.mktemp("haar") / "cascade.xml")
    cascade.to_xml(path)
    return cascade, path


def test_features_are_scikit_image_values_and_extensions_are_balanced():
    rng = np.random.default_rng(5)
    win = rng.integers(0, 256, (3, 8, 8)).astype(np.uint8)
    for kind in SKIMAGE_TYPES:
        feats = [f for f in haar_features(8, 8) if f.kind == kind]
        for w in win:
            want = haar_like_feature(integral_image(w.astype(float)), 0, 0, 8, 8, kind)
            got = [sum(wt * _rect_sum(w, x, y, ww, hh) for x, y, ww, hh, wt in f.rects) for f in feats]
            assert got == pytest.approx(want), kind
        assert FeatureTable(feats, 8, 8).values(win).shape == (3, len(feats))
    # Lienhart's additions (upright and 45-degree) are balanced: a flat window gives 0
    flat = np.full((1, 8, 8), 90, np.uint8)
    extra = [f for f in haar_features(8, 8) if f.kind not in SKIMAGE_TYPES]
    assert {f.kind for f in extra} == set(EXTENDED_TYPES) | set(TILTED_TYPES)
    assert np.all(FeatureTable(extra, 8, 8).values(flat) == 0)


def test_tilted_integral_is_opencvs():
    rng = np.random.default_rng(1)
    win = rng.integers(0, 256, (4, 9, 13)).astype(np.uint8)
    ours = tilted_integrals(win.astype(float))
    for w, t in zip(win, ours):
        assert np.array_equal(t, cv2.integral3(w)[2].astype(float))


def _rect_sum(w, x, y, ww, hh):
    return float(w[y:y + hh, x:x + ww].astype(float).sum())


def test_values_are_normalised_like_opencv():
    """value = weighted rect sums / sqrt(A sum(x^2) - sum(x)^2) over the window less a 1 px border."""
    rng = np.random.default_rng(2)
    w = rng.integers(0, 256, (1, 12, 12)).astype(np.uint8)
    f = haar_features(12, 12)[100]
    inner = w[0, 1:-1, 1:-1].astype(float)
    nf = np.sqrt(inner.size * (inner ** 2).sum() - inner.sum() ** 2)
    raw = sum(wt * _rect_sum(w[0], x, y, ww, hh) for x, y, ww, hh, wt in f.rects)
    assert FeatureTable([f], 12, 12).values(w)[0, 0] == pytest.approx(raw / nf, rel=1e-6)


@pytest.fixture(scope="module")
def all_features():
    return haar_features(W, W)


@pytest.mark.parametrize("kind", ["type-3-y", "center-surround", *TILTED_TYPES])
def test_each_feature_kind_has_opencvs_value(kind, all_features, tmp_path):
    """A one-stump cascade flips exactly at our value: OpenCV computes the same number."""
    rng = np.random.default_rng(len(kind))
    feats = [f for f in all_features if f.kind == kind]
    for f in [feats[i] for i in rng.choice(len(feats), 3, replace=False)]:
        w = rng.integers(0, 256, (1, W, W)).astype(np.uint8)
        v = float(FeatureTable([f], W, W).values(w)[0, 0])
        for thr, expect in ((v - 1e-4 * max(1, abs(v)), True), (v + 1e-4 * max(1, abs(v)), False)):
            c = HaarCascade(W, W, [f], [Stage([Stump(0, thr, -1.0, 1.0)], 0.0)])
            path = str(tmp_path / "one.xml")
            c.to_xml(path)
            found = cv2.CascadeClassifier(path).detectMultiScale(_one_window(w[0]), scaleFactor=1.5, minNeighbors=0,
                                                                 minSize=(W, W), maxSize=(W, W))
            assert (len(found) > 0) == expect, (kind, f.rects, v, thr)


def test_cascade_trains_and_generalises(trained):
    cascade, _ = trained
    rng = np.random.default_rng(99)
    hit = cascade.accepts(target(rng, 300)).mean()
    fa = cascade.accepts(clutter(rng, 3000)).mean()
    assert cascade.meta["train_seconds"] < 30
    assert len(cascade.stages) >= 2
    assert hit >= 0.9 and fa <= 0.02, (hit, fa)


def _one_window(w):
    """An image in which detectMultiScale evaluates exactly one window, at (0, 0), scale 1."""
    img = np.zeros((W + 1, W + 1), np.uint8)
    img[:W, :W] = w
    return img


def test_opencv_loads_the_xml_and_decides_as_we_do(trained):
    cascade, path = trained
    clf = cv2.CascadeClassifier(path)
    assert not clf.empty()
    rng = np.random.default_rng(7)
    windows = np.concatenate([target(rng, 100), clutter(rng, 300)])
    ours = cascade.accepts(windows)
    theirs = np.array([len(clf.detectMultiScale(_one_window(w), scaleFactor=1.5, minNeighbors=0,
                                                minSize=(W, W), maxSize=(W, W))) > 0 for w in windows])
    assert ours.sum() > 50
    assert np.mean(ours == theirs) >= 0.995
    again = HaarCascade.from_xml(path)
    assert np.array_equal(again.accepts(windows), ours)


def test_sweep_xml_reports_the_last_stage_sum(trained, tmp_path):
    cascade, _ = trained
    sweep = str(tmp_path / "sweep.xml")
    offset = cascade.to_xml(sweep, sweep=True)
    clf = cv2.CascadeClassifier(sweep)
    rng = np.random.default_rng(8)
    windows = target(rng, 40)
    passed, last = cascade.evaluate(windows)
    n = len(cascade.stages)
    checked = 0
    for w, p, s in zip(windows, passed, last):
        if p < n - 1:
            continue                      # rejected before the last stage: not reported
        rects, _, weights = clf.detectMultiScale3(_one_window(w), scaleFactor=1.5, minNeighbors=0, minSize=(W, W),
                                                 maxSize=(W, W), outputRejectLevels=True)
        assert len(rects) == 1
        assert float(np.ravel(weights)[0]) - offset == pytest.approx(s, abs=1e-4)
        checked += 1
    assert checked >= 30


def test_planted_target_is_found_by_detect_multiscale(trained):
    _, path = trained
    clf = cv2.CascadeClassifier(path)
    rng = np.random.default_rng(11)
    scene = np.clip(rng.normal(60, 20, (120, 160)), 0, 255).astype(np.uint8)
    scene[20:24, :] = 200                          # a bright stripe across the image
    planted = cv2.resize(target(rng, 1)[0], (24, 24), interpolation=cv2.INTER_LINEAR)  # 1.5x the window
    scene[60:84, 90:114] = planted
    rects = clf.detectMultiScale(scene, scaleFactor=1.1, minNeighbors=2, minSize=(W, W), maxSize=(32, 32))
    assert len(rects) >= 1
    centres = [(x + w / 2, y + h / 2) for x, y, w, h in rects]
    best = min(centres, key=lambda c: np.hypot(c[0] - 102, c[1] - 72))
    assert np.hypot(best[0] - 102, best[1] - 72) <= 4
    assert all(abs(c[1] - 22) > 8 for c in centres)   # nothing on the stripe


def test_bad_training_input_is_refused():
    with pytest.raises(ValueError, match="positive"):
        train_cascade(np.zeros((2, W, W), np.uint8), np.zeros((50, W, W), np.uint8))
    with pytest.raises(ValueError, match="negative pool"):
        train_cascade(np.zeros((10, W, W), np.uint8), np.zeros((50, 8, 8), np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        integrals(np.zeros((1, 4, 4), np.float32))
    with pytest.raises(ValueError, match="at least 4x4"):
        haar_features(3, 8)


def test_each_boosting_round_takes_the_stump_of_least_weighted_error():
    """StumpBooster against a brute force over every feature, threshold and side, with the
    booster's own weights, for several rounds; and the SAMME weight update."""
    from atr_ros.baselines.haar import StumpBooster
    rng = np.random.default_rng(4)
    X = rng.normal(size=(80, 6)).astype(np.float32)
    X[:, 2] = np.round(X[:, 2])                           # ties: only thresholds between distinct values
    y = (X[:, 0] + 0.5 * X[:, 1] + rng.normal(0, 0.7, 80) > 0).astype(int)
    b = StumpBooster(X, y, chunk=4)                       # features split across chunks too
    for _ in range(5):
        w = b.w.copy()
        brute = np.inf
        for f in range(X.shape[1]):
            vals = np.unique(X[:, f])
            for t in (vals[:-1] + vals[1:]) / 2:
                left = X[:, f] < np.float32(t)
                for left_positive in (True, False):
                    said = left if left_positive else ~left
                    brute = min(brute, float(w[said != (y == 1)].sum()))
        st = b.round()
        assert b.errors[-1] == pytest.approx(brute, abs=1e-12)
        said = np.where(X[:, st.feature] < st.threshold, st.left, st.right) > 0
        err = float(w[said != (y == 1)].sum())
        assert err == pytest.approx(brute, abs=1e-12)
        alpha = abs(st.left)
        assert alpha == pytest.approx(np.log((1 - err) / err)) and st.right == -st.left
        new = w * np.exp(alpha * (said != (y == 1)))
        assert np.allclose(b.w, new / new.sum())
    assert StumpBooster(np.zeros((4, 2), np.float32), np.array([0, 1, 0, 1])).round() is None
