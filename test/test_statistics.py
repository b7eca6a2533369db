"""The two metrics, raw (eq. 2.5 / 3.2 / 3.3) and normalised, and the binarisation rules."""
from __future__ import annotations

import numpy as np
import pytest

from atr_ros.core import operators as op
from atr_ros.core import statistics as st


def rng():
    return np.random.default_rng(99)


def random_template(r, J, K):
    T = (r.random((J, K)) > 0.4).astype(np.float32)
    T[J // 2, K // 2] = 1.0
    return T


@pytest.mark.parametrize("method", ["fft", "direct"])
def test_normalised_metrics_relate_to_raw_z(method):
    r = rng()
    X = r.random((18, 21))
    for J, K in ((5, 4), (4, 7), (3, 3)):
        T = random_template(r, J, K)
        inside, outside = st.template_counts(T)
        assert inside + outside == J * K
        z1 = st.normalized_first(X, T, method)
        z2 = st.normalized_second(X, T, 0.5, method)
        Z1 = st.first_metric(X, T, method)
        Z2 = st.second_metric(X, T, 0.5, method)
        assert np.allclose(Z1, J * K - op.correlate(1 - X, T), atol=1e-9)        # eq. 2.5 with X'
        assert np.allclose(Z2, J * K - op.correlate((X >= 0.5) * 1.0, 1 - T), atol=1e-9)
        assert np.allclose(Z1, st.raw_first(z1, J, K, inside), atol=1e-9)        # JK - |T| + |T| z1
        assert np.allclose(Z2, st.raw_second(z2, J, K, inside), atol=1e-9)       # |T| + |T'| z2
        assert np.allclose(z1, op.correlate(X, T) / inside, atol=1e-9)           # mean brightness inside
        assert z1.min() >= -1e-9 and z1.max() <= 1 + 1e-9 and z2.min() >= -1e-9 and z2.max() <= 1 + 1e-9


def test_metrics_on_known_pictures():
    T = np.zeros((5, 5), np.float32)
    T[1:4, 1:4] = 1                                   # |T| = 9, |T'| = 16
    X = np.full((12, 12), 0.3)
    assert np.allclose(st.normalized_first(X, T), 0.3)   # uniform image: z1 = its value, borders too
    X = np.zeros((12, 12))
    X[4:7, 5:8] = 1.0                                 # a bright 3x3 square, window centre (5, 6)
    z1, z2 = st.normalized_first(X, T), st.normalized_second(X, T)
    assert z1[5, 6] == pytest.approx(1.0) and z2[5, 6] == pytest.approx(1.0)
    # one pixel to the right: 6 of 9 inside bright, 3 bright outside of 16
    assert z1[5, 7] == pytest.approx(6 / 9) and z2[5, 7] == pytest.approx(1 - 3 / 16)
    X[:, :] = 1.0                                     # everything bright: z2 = 0, Z(Xbar, T') = |T|
    assert np.allclose(st.normalized_second(X, T), 0.0)
    assert np.allclose(st.second_metric(X, T), 9.0)
    full = np.ones((4, 4), np.float32)                # no outside pixel: z2 = 1 by definition
    assert np.allclose(st.normalized_second(X, full), 1.0)


def test_dual_score_is_weighted_mean():
    assert st.dual_score(0.9, 0.5, 0.25) == pytest.approx(0.25 * 0.9 + 0.75 * 0.5)
    with pytest.raises(ValueError, match="weight a"):
        st.dual_score(0.9, 0.5, 1.2)


def test_otsu_and_mean_std_rules():
    r = rng()
    X = np.concatenate([r.normal(0.2, 0.03, 3000), r.normal(0.8, 0.03, 1000)]).clip(0, 1).reshape(40, 100)
    t = st.otsu_threshold(X)
    assert 0.35 < t < 0.65
    assert st.binarization_threshold(X, "otsu") == t
    expect = X.mean() + 2.0 * X.std()
    assert st.binarization_threshold(X, "mean+2std") == pytest.approx(expect)
    assert st.binarization_threshold(X, "mean + 1.5*std") == pytest.approx(X.mean() + 1.5 * X.std())
    assert st.binarization_threshold(X, 0.3) == 0.3
    assert st.otsu_threshold(np.full((4, 4), 0.4)) == pytest.approx(0.4)
    assert st.binarization_threshold(np.full((4, 4), 0.9), "mean+5std") == pytest.approx(0.9)
    for bad in ("median", "mean+std+", 1.5, -0.1, float("nan"), None, True):
        with pytest.raises(ValueError, match="binarize_threshold"):
            st.check_binarization_rule(bad)


def test_bad_templates_are_refused():
    X = np.ones((6, 6))
    with pytest.raises(ValueError, match="only 0 and 1"):
        st.normalized_first(X, np.full((2, 2), 0.5))
    with pytest.raises(ValueError, match=r"\|T\| = 0"):
        st.normalized_first(X, np.zeros((2, 2)))
    with pytest.raises(ValueError, match="larger than image"):
        st.normalized_second(X, np.ones((7, 2)))
    with pytest.raises(ValueError, match="floating-point"):
        st.first_metric(X, np.ones((2, 2), np.uint8))
