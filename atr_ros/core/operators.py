"""The image operators of the thesis, chapter 2 (section 2.2), in its notation.

X is an M x N grayscale image with pixels in [0, 1] (0 black, 1 white); Y (or T) is a J x K
template. The thesis indexes from 1; this module indexes from 0 and says where that matters:
the window "centred" at (i, q) has its 0-based centre element at (ceil(J/2) - 1, ceil(K/2) - 1).

Unary operators: inversion X' (`inversion`), grayscale expansion X-hat (`expansion`),
thresholding X-bar(T) (`threshold`), windowing X^(i,q) (`window`), the 2-D DFT F(X) and
F(X, m, n) (`dft2`).
Binary operators: the correlation matrix C(X, Y) (eq. 2.2, `correlate`), its frequency-domain
form C_F (eq. 2.3, `correlate_fft`), the decision statistic S (`decision_statistic`),
Z (eq. 2.5, `z_statistic`) and the dual complementary statistic Z_d (eq. 2.4, `dual_statistic`).

Pure numpy / scipy: no ROS here.
"""
from __future__ import annotations

import math

import numpy as np
import scipy.fft as sfft

METHODS = ("fft", "direct")


# --- validation --------------------------------------------------------------------------------

def as_image(x, name: str = "X") -> np.ndarray:
    """`x` as a 2-D real floating array, or ValueError saying what is wrong with it.

    Refused: non-arrays that numpy cannot make numeric, object / complex / integer / bool
    dtypes (the thesis' pixels are reals in [0, 1]; convert mono8 with x / 255 first),
    anything not 2-D, empty arrays, NaN or inf.
    """
    a = np.asarray(x)
    if a.dtype == object:
        raise ValueError(f"{name}: object arrays are not images (dtype object)")
    if a.dtype.kind == "c":
        raise ValueError(f"{name}: complex arrays are not images (dtype {a.dtype})")
    if a.dtype.kind != "f":
        raise ValueError(f"{name}: expected a floating-point image with values in [0, 1], got dtype {a.dtype} "
                         "(convert integer images, e.g. mono8 / 255)")
    if a.ndim != 2:
        raise ValueError(f"{name}: expected a 2-D image, got shape {a.shape}")
    if a.size == 0:
        raise ValueError(f"{name}: empty image (shape {a.shape})")
    lo, hi = a.min(), a.max()           # NaN propagates through min/max: one pass finds both
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError(f"{name}: contains NaN or inf")
    return a


def check_weight(a) -> float:
    """The weight a of eq. 2.4 / 3.1 as a float in [0, 1], or ValueError."""
    if isinstance(a, bool) or not isinstance(a, (int, float, np.floating, np.integer)) or \
            not math.isfinite(float(a)) or not 0.0 <= float(a) <= 1.0:
        raise ValueError(f"weight a must be a number in [0, 1], got {a!r}")
    return float(a)


def _check_method(method: str) -> str:
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    return method


def window_centre(J: int, K: int) -> tuple[int, int]:
    """0-based element of a J x K window that the thesis calls its centre: (ceil(J/2)-1, ceil(K/2)-1)."""
    return (J + 1) // 2 - 1, (K + 1) // 2 - 1


# --- unary operators (section 2.2.1) -----------------------------------------------------------

def inversion(X) -> np.ndarray:
    """Inversion X' = 1 - X (section 2.2.1): bright becomes dark and vice versa."""
    X = as_image(X)
    return (1 - X).astype(X.dtype, copy=False)


def expansion(X) -> np.ndarray:
    """Grayscale expansion X-hat = 2X - 1_{M,N} (section 2.2.1): [0, 1] onto [-1, +1]."""
    X = as_image(X)
    return (2 * X - 1).astype(X.dtype, copy=False)


def threshold(X, T: float) -> np.ndarray:
    """Thresholding X-bar(T) (section 2.2.1): 0 where x < T, 1 otherwise (same dtype as X)."""
    X = as_image(X)
    if isinstance(T, bool) or not isinstance(T, (int, float, np.floating, np.integer)) or not math.isfinite(T):
        raise ValueError(f"threshold T must be a finite number, got {T!r}")
    return (X >= T).astype(X.dtype)


def window(X, i: int, q: int, J: int, K: int) -> np.ndarray:
    """Windowing X^(i,q) (section 2.2.1): the J x K segment of X centred at (i, q).

    The thesis (1-based) takes x^(i,q)_(j,k) = x_(m,n) with m = j + i - ceil(J/2),
    n = k + q - ceil(K/2). With 0-based i, q, j, k here that is m = i + j - (ceil(J/2) - 1),
    n = q + k - (ceil(K/2) - 1): element `window_centre(J, K)` of the window is x_(i,q).
    Elements that fall outside X are set to the mean of all pixels of X, as the thesis says.
    """
    X = as_image(X)
    J, K, i, q = int(J), int(K), int(i), int(q)
    if J < 1 or K < 1:
        raise ValueError(f"window size must be positive, got {J}x{K}")
    M, N = X.shape
    if not (0 <= i < M and 0 <= q < N):
        raise ValueError(f"window centre ({i}, {q}) is outside the {M}x{N} image")
    cj, ck = window_centre(J, K)
    out = np.full((J, K), X.mean(), dtype=X.dtype)
    m0, n0 = i - cj, q - ck
    r0, r1 = max(m0, 0), min(m0 + J, M)
    c0, c1 = max(n0, 0), min(n0 + K, N)
    out[r0 - m0:r1 - m0, c0 - n0:c1 - n0] = X[r0:r1, c0:c1]
    return out


def dft2(X, m: int | None = None, n: int | None = None) -> np.ndarray:
    """2-D DFT F(X) (eq. 2.1 along each column, then each row); F(X, m, n) zero-pads or
    truncates X to m x n first. The result is complex, m x n (X's size without m, n)."""
    X = np.asarray(X)
    if X.ndim != 2 or X.size == 0:
        raise ValueError(f"dft2 needs a non-empty 2-D array, got shape {X.shape}")
    if (m is None) != (n is None):
        raise ValueError("give both m and n, or neither")
    shape = None if m is None else (int(m), int(n))
    if shape is not None and min(shape) < 1:
        raise ValueError(f"DFT size must be positive, got {shape}")
    return sfft.fft2(X, s=shape)


def idft2(A, m: int | None = None, n: int | None = None) -> np.ndarray:
    """Inverse 2-D DFT F^-1(A) (complex), optionally to m x n."""
    shape = None if m is None else (int(m), int(n))
    return sfft.ifft2(np.asarray(A), s=shape)


# --- binary operators (section 2.2.2) ----------------------------------------------------------

def _image_and_template(X, Y) -> tuple[np.ndarray, np.ndarray]:
    """(image, template): correlation is commutative (section 2.2.2), the larger argument is the
    image. Both must be valid 2-D real float arrays and one must fit inside the other."""
    X, Y = as_image(X, "X"), as_image(Y, "Y")
    if Y.shape[0] <= X.shape[0] and Y.shape[1] <= X.shape[1]:
        return X, Y
    if X.shape[0] <= Y.shape[0] and X.shape[1] <= Y.shape[1]:
        return Y, X
    raise ValueError(f"template larger than image: neither of {X.shape} and {Y.shape} fits inside the other")


def correlate(X, Y) -> np.ndarray:
    """Correlation matrix C(X, Y) by its definition, eq. 2.2 (the direct path).

    c_(i,q) = sum_j sum_k x^(i,q)_(j,k) y_(j,k): the J x K window of the image centred at (i, q)
    (mean-padded outside the image, see `window`) times the template, summed. The result has the
    size of the larger argument (the image). Cost O(M N J K): the reference, not the fast path.
    """
    X, Y = _image_and_template(X, Y)
    M, N = X.shape
    J, K = Y.shape
    cj, ck = window_centre(J, K)
    dtype = np.result_type(X, Y)
    # the image embedded in its mean, wide enough for every window centred on a pixel
    P = np.full((M + J - 1, N + K - 1), X.mean(), dtype=dtype)
    P[cj:cj + M, ck:ck + N] = X
    C = np.zeros((M, N), dtype=dtype)
    for j in range(J):              # one shifted copy of the image per template element
        for k in range(K):
            y = Y[j, k]
            if y != 0:
                C += y * P[j:j + M, k:k + N]
    return C


def correlate_fft(X, Y) -> np.ndarray:
    """Frequency-domain correlation C_F(X, Y) = Re(F^-1[F(X) F(Y_r, m, n)]) (eq. 2.3), made to
    give exactly the values of eq. 2.2 (same size, same mean-padded borders).

    Y_r is Y rotated by 180 degrees, so the product of spectra is a correlation. Two details make
    C_F equal C: (1) m x n is at least (M + J - 1) x (N + K - 1) (a fast FFT length), so the
    circular correlation never wraps; (2) the thesis pads windows with the image mean mu, and
    correlating the zero-padded (X - mu) then adding mu * sum(Y) is exactly that mean padding
    (every window element outside X contributes mu * y, inside (x - mu) * y + mu * y).
    Real FFTs (rfft2 / irfft2) are used: the inputs are real, so that is Re(...) at half the cost.
    """
    X, Y = _image_and_template(X, Y)
    M, N = X.shape
    J, K = Y.shape
    cj, ck = window_centre(J, K)
    dtype = np.result_type(X, Y)
    mu = X.mean(dtype=np.float64)
    m, n = sfft.next_fast_len(M + J - 1, real=True), sfft.next_fast_len(N + K - 1, real=True)
    spectrum = sfft.rfft2((X - mu).astype(dtype, copy=False), s=(m, n))
    spectrum *= sfft.rfft2(Y[::-1, ::-1].astype(dtype, copy=False), s=(m, n))
    conv = sfft.irfft2(spectrum, s=(m, n))
    # the convolution with Y_r at (i - cj + J - 1, q - ck + K - 1) is the window sum at (i, q)
    r0, c0 = J - 1 - cj, K - 1 - ck
    C = conv[r0:r0 + M, c0:c0 + N] + mu * Y.sum(dtype=np.float64)
    return C.astype(dtype, copy=False)


def _corr(X, Y, method: str) -> np.ndarray:
    return correlate_fft(X, Y) if _check_method(method) == "fft" else correlate(X, Y)


def decision_statistic(X, Y, method: str = "fft") -> np.ndarray:
    """Decision statistic S(X, Y) = C(X-hat, Y-hat) (section 2.2.2), in [-JK, +JK]."""
    X, Y = _image_and_template(X, Y)
    return _corr(expansion(X), expansion(Y), method)


def z_statistic(X, Y, method: str = "fft") -> np.ndarray:
    """Z(X, Y) = JK 1_{M,N} - C(X, Y) (eq. 2.5), J x K the smaller argument's size; in [0, JK]
    for X, Y in [0, 1]."""
    X, Y = _image_and_template(X, Y)
    J, K = Y.shape
    return (J * K - _corr(X, Y, method)).astype(np.result_type(X, Y), copy=False)


def dual_statistic(X, Y, a: float, binarize_threshold: float = 0.5, method: str = "fft") -> np.ndarray:
    """Dual complementary decision statistic (eq. 2.4):

        Z_d(X, Y, a) = a Z(X', Y) + (1 - a) Z(X-bar, Y'),

    X the image, Y the template (1 inside the target, 0 outside), X-bar = X thresholded at
    `binarize_threshold`, a in [0, 1]. The first term is large when the template's inside is
    bright, the second when the window has no bright pixel outside the silhouette.
    """
    a = check_weight(a)
    X, Y = as_image(X, "X"), as_image(Y, "Y")
    if Y.shape[0] > X.shape[0] or Y.shape[1] > X.shape[1]:
        raise ValueError(f"template larger than image: template {Y.shape}, image {X.shape}")
    first = z_statistic(inversion(X), Y, method)
    second = z_statistic(threshold(X, binarize_threshold), inversion(Y), method)
    return a * first + (1 - a) * second
