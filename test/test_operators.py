"""The thesis' image operators (chapter 2): definitions, the frequency path against the direct
path, and input validation."""
from __future__ import annotations

import math

import numpy as np
import pytest

from atr_ros.core import operators as op


def rng():
    return np.random.default_rng(1234)


def window_by_thesis(X, i1, q1, J, K):
    """x^(i,q)_(j,k) = x_(m,n), m = j + i - ceil(J/2), n = k + q - ceil(K/2), all 1-based."""
    M, N = X.shape
    out = np.empty((J, K))
    for j in range(1, J + 1):
        for k in range(1, K + 1):
            m, n = j + i1 - math.ceil(J / 2), k + q1 - math.ceil(K / 2)
            out[j - 1, k - 1] = X[m - 1, n - 1] if 1 <= m <= M and 1 <= n <= N else X.mean()
    return out


def test_unary_operators_values():
    X = np.array([[0.0, 0.25], [0.5, 1.0]])
    assert np.array_equal(op.inversion(X), [[1.0, 0.75], [0.5, 0.0]])
    assert np.array_equal(op.expansion(X), [[-1.0, -0.5], [0.0, 1.0]])
    assert np.array_equal(op.threshold(X, 0.5), [[0, 0], [1, 1]])     # x < T -> 0, else 1
    assert np.array_equal(op.threshold(X, 0.26), [[0, 0], [1, 1]])
    assert op.inversion(X.astype(np.float32)).dtype == np.float32


@pytest.mark.parametrize("J,K", [(3, 3), (4, 4), (3, 4), (5, 2), (1, 1), (6, 7)])
def test_window_matches_thesis_definition_with_mean_padding(J, K):
    X = rng().random((6, 7))
    for i1 in (1, 2, 4, 6):
        for q1 in (1, 3, 7):
            got = op.window(X, i1 - 1, q1 - 1, J, K)      # 0-based centre
            assert np.allclose(got, window_by_thesis(X, i1, q1, J, K), rtol=0, atol=1e-15)
    # the centre element of the window is the pixel itself
    cj, ck = op.window_centre(J, K)
    assert op.window(X, 2, 3, J, K)[cj, ck] == X[2, 3]
    assert op.window_centre(4, 5) == (1, 2) and op.window_centre(3, 1) == (1, 0)


def test_correlation_hand_computed():
    # 3x3 image, mean 0.5; 2x2 template, window centre (0, 0) of the 2x2 (ceil(2/2) - 1 = 0)
    X = np.array([[0.0, 1.0, 0.0], [1.0, 0.5, 0.5], [0.5, 0.0, 1.0]])
    Y = np.array([[1.0, 2.0], [0.0, 1.0]])
    C = op.correlate(X, Y)
    # c(0,0) = 1*x00 + 2*x01 + 0*x10 + 1*x11 = 0 + 2 + 0 + 0.5
    assert C[0, 0] == pytest.approx(2.5)
    # c(2,2): window rows 2..3, cols 2..3: x22 = 1 and three mean-padded 0.5's
    assert C[2, 2] == pytest.approx(1 * 1.0 + 2 * 0.5 + 0 * 0.5 + 1 * 0.5)
    assert np.allclose(op.correlate_fft(X, Y), C, rtol=0, atol=1e-12)


def test_correlation_equals_window_sum_everywhere():
    r = rng()
    X, Y = r.random((9, 11)), r.random((4, 3))
    C = op.correlate(X, Y)
    for i in range(9):
        for q in range(11):
            assert C[i, q] == pytest.approx((op.window(X, i, q, 4, 3) * Y).sum(), abs=1e-12)


@pytest.mark.parametrize("J,K", [(3, 3), (4, 4), (3, 4), (4, 3), (5, 8), (1, 6), (7, 7), (8, 10)])
def test_frequency_path_equals_direct_path(J, K):
    r = rng()
    for M, N in ((20, 23), (32, 17)):
        X = r.random((M, N))
        Y = r.uniform(-1, 1, (J, K))                  # any real template, not only 0/1
        direct, freq = op.correlate(X, Y), op.correlate_fft(X, Y)
        rel = np.abs(freq - direct).max() / np.abs(direct).max()
        assert rel < 1e-5, (J, K, rel)
        # float32 inputs keep float32 and still meet 1e-5 relative
        d32 = op.correlate(X.astype(np.float32), Y.astype(np.float32))
        f32 = op.correlate_fft(X.astype(np.float32), Y.astype(np.float32))
        assert f32.dtype == np.float32
        assert np.abs(f32 - d32).max() / np.abs(d32).max() < 1e-5


def test_correlation_is_commutative_and_has_the_larger_size():
    r = rng()
    X, Y = r.random((12, 10)), r.random((5, 4))
    assert op.correlate(Y, X).shape == (12, 10)
    assert np.array_equal(op.correlate(X, Y), op.correlate(Y, X))
    assert np.allclose(op.correlate_fft(Y, X), op.correlate_fft(X, Y))


def test_decision_statistics_ranges_and_composition():
    r = rng()
    X, Y = r.random((15, 14)), (r.random((5, 6)) > 0.5).astype(float)
    J, K = Y.shape
    S = op.decision_statistic(X, Y)
    assert np.allclose(S, op.correlate(2 * X - 1, 2 * Y - 1))
    assert np.all(S >= -J * K - 1e-9) and np.all(S <= J * K + 1e-9)
    ones = np.ones((15, 14))
    assert np.allclose(op.decision_statistic(ones, np.ones((5, 6))), J * K)   # perfect match: +JK
    Z = op.z_statistic(X, Y)
    assert np.allclose(Z, J * K - op.correlate(X, Y))
    assert Z.min() >= -1e-9 and Z.max() <= J * K + 1e-9
    for a in (0.0, 0.35, 1.0):
        Zd = op.dual_statistic(X, Y, a, 0.5)
        expect = a * (J * K - op.correlate(1 - X, Y)) + (1 - a) * (J * K - op.correlate((X >= 0.5) * 1.0, 1 - Y))
        assert np.allclose(Zd, expect, atol=1e-9)
        assert np.allclose(op.dual_statistic(X, Y, a, 0.5, method="direct"), expect, atol=1e-12)


def test_dft_pads_and_truncates():
    X = rng().random((5, 6))
    assert np.allclose(op.dft2(X), np.fft.fft2(X))
    A = op.dft2(X, 8, 4)
    assert A.shape == (8, 4)
    padded = np.zeros((8, 4))
    padded[:5, :4] = X[:, :4]
    assert np.allclose(A, np.fft.fft2(padded))
    assert A[0, 0] == pytest.approx(X[:, :4].sum())           # DC term = sum (eq. 2.1, k = 1)
    assert np.allclose(op.idft2(op.dft2(X)).real, X)


@pytest.mark.parametrize("bad,needle", [
    (np.zeros((4, 4), np.uint8), "floating-point"),
    (np.zeros((4, 4), np.int64), "floating-point"),
    (np.zeros((4, 4), bool), "floating-point"),
    (np.zeros((4, 4), complex), "complex"),
    (np.array([[0.1, None]], dtype=object), "object"),
    (np.zeros((0, 4)), "empty"),
    (np.zeros((3, 4, 2)), "2-D"),
    (np.array([[0.1, np.nan], [0.2, 0.3]]), "NaN"),
    (np.array([[0.1, np.inf], [0.2, 0.3]]), "NaN or inf"),
])
def test_bad_images_are_refused(bad, needle):
    with pytest.raises(ValueError, match=needle):
        op.correlate(bad, np.ones((2, 2)))
    with pytest.raises(ValueError, match=needle):
        op.correlate_fft(np.ones((6, 6)), bad) if bad.ndim == 2 and bad.size and bad.shape[0] <= 6 \
            else op.correlate_fft(bad, np.ones((1, 1)))


def test_template_larger_than_image_and_bad_weight():
    with pytest.raises(ValueError, match="larger than image"):
        op.correlate(np.ones((4, 8)), np.ones((6, 3)))
    with pytest.raises(ValueError, match="larger than image"):
        op.dual_statistic(np.ones((4, 4)), np.ones((5, 5)), 0.5)
    for a in (-0.1, 1.5, float("nan"), "0.5", True):
        with pytest.raises(ValueError, match="weight a"):
            op.dual_statistic(np.ones((4, 4)), np.ones((2, 2)), a)
    with pytest.raises(ValueError, match="threshold T"):
        op.threshold(np.ones((2, 2)), float("nan"))
    with pytest.raises(ValueError, match="method"):
        op.z_statistic(np.ones((4, 4)), np.ones((2, 2)), method="slow")
    with pytest.raises(ValueError, match="outside"):
        op.window(np.ones((4, 4)), 4, 0, 3, 3)
