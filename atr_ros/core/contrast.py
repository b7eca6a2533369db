"""The contrast-invariant dual statistic: the thesis' two ideas (chapter 3) without its absolute
brightness scale (section 6.2 names that weakness).

For a binary silhouette T in its window W (the silhouette's box plus the surround ring of the
second metric), with n = |T| pixels inside, W \\ T outside and p = n / |W|:

- **first metric** (the target fills its silhouette and stands out of its surround): the
  zero-mean normalised correlation of the window with T,

        r = sqrt(p (1 - p)) (mu_in - mu_out) / sigma_W,

  in [-1, 1]: +1 when the inside is uniformly brighter than a uniform surround, -1 for a dark
  target, invariant to gain and offset (a * X + b gives the same r). z1 = r for bright targets,
  -r for dark ones. It needs one correlation per template (the sum of X inside T) plus window
  sums of X and X^2 (box sums).
- **second metric** (the surround is free of target-like structure, and the inside is free of
  background-like holes), evaluated at the candidates only (eq. 3.3's S2): with the midpoint
  m = (mu_in + b) / 2 between the inside's mean and the surround's median b,

        z2 = min(fraction of the surround on the background's side of m,
                 fraction of the inside on the target's side of m).

  A runway stripe through the window puts bright pixels in the surround; a stripe narrower than
  a disk leaves the disk half filled; both score low. The binarisation is the candidate's own
  midpoint, so no fixed threshold (the thesis' 0.5) decides what "bright" is.

Honest borders: pixels outside the image are missing, not padded. Every sum runs over the
window's pixels inside the image, with the counts they have there (`valid_counts`); the
fraction of the surround inside the image is returned so a caller can refuse to declare a
candidate whose surround is mostly unknown.

Pure numpy / scipy: no ROS here.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.fft as sfft

#: Variance below which a window is flat (no contrast: r = 0). Pixel values are in [0, 1]; an
#: 8-bit image's quantisation step alone has a variance of (1/255)^2 / 12 ~ 1.3e-6.
FLAT_VARIANCE = 1e-7


def integral(X: np.ndarray) -> np.ndarray:
    """(M + 1) x (N + 1) float64 integral image: I[i, j] = sum of X[:i, :j]."""
    out = np.zeros((X.shape[0] + 1, X.shape[1] + 1), np.float64)
    np.cumsum(np.cumsum(X, axis=0, dtype=np.float64), axis=1, out=out[1:, 1:])
    return out


def _spans(n: int, size: int, anchor: int, centres: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For window centres `centres` along one axis of an image of `n` pixels and a window of
    `size` elements whose centre element is `anchor`: the first and one-past-last window element
    inside the image."""
    lo = np.clip(anchor - centres, 0, size)
    hi = np.clip(n + anchor - centres, 0, size)
    return lo, np.maximum(hi, lo)


def valid_counts(shape: tuple[int, int], mask_integral: np.ndarray, anchor: tuple[int, int],
                 rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Number of the mask's pixels inside an image of `shape` for a window centred at each
    (rows[k], cols[k]) (broadcast), from the mask's integral image: exact, O(1) per centre."""
    J, K = mask_integral.shape[0] - 1, mask_integral.shape[1] - 1
    r0, r1 = _spans(shape[0], J, anchor[0], rows)
    c0, c1 = _spans(shape[1], K, anchor[1], cols)
    I = mask_integral
    return I[r1, c1] - I[r0, c1] - I[r1, c0] + I[r0, c0]


def box_sums(I: np.ndarray, shape: tuple[int, int], size: tuple[int, int], anchor: tuple[int, int],
             rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Sum of an image (integral `I`) over a size[0] x size[1] window whose centre element is
    `anchor`, at centres (rows, cols) (broadcast), over the window's pixels inside the image."""
    r0 = np.clip(rows - anchor[0], 0, shape[0])
    r1 = np.clip(rows - anchor[0] + size[0], 0, shape[0])
    c0 = np.clip(cols - anchor[1], 0, shape[1])
    c1 = np.clip(cols - anchor[1] + size[1], 0, shape[1])
    return I[r1, c1] - I[r0, c1] - I[r1, c0] + I[r0, c0]


def correlation_from_sums(s_in, n_in, s_w, q_w, n_w) -> np.ndarray:
    """r = sqrt(p (1 - p)) (mu_in - mu_out) / sigma_W from window sums (module docstring): s_in,
    n_in the sum and count inside the silhouette, s_w, q_w, n_w the window's sums of X, X^2 and
    its count (all over pixels inside the image). 0 where the window is flat or a part is empty."""
    s_in, n_in = np.asarray(s_in, np.float64), np.asarray(n_in, np.float64)
    s_w, q_w, n_w = np.asarray(s_w, np.float64), np.asarray(q_w, np.float64), np.asarray(n_w, np.float64)
    n_out = n_w - n_in
    ok = (n_in > 0) & (n_out > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_w = s_w / n_w
        var_w = q_w / n_w - mean_w * mean_w
        ok &= var_w > FLAT_VARIANCE
        # sqrt(p (1 - p)) (mu_in - mu_out) = (s_in - n_in mean_w) / sqrt(n_in n_out): one division
        r = (s_in - n_in * mean_w) / np.sqrt(n_in * n_out * var_w)
    return np.where(ok, np.clip(r, -1.0, 1.0), 0.0)


class FrameSums:
    """One image's integral images (X, X^2), shared by every template and class searched in it."""

    def __init__(self, X: np.ndarray):
        self.X = X
        self.shape = X.shape
        self.I1 = integral(X)
        self.I2 = integral(np.square(X, dtype=np.float64))
        self._spectra: dict = {}

    def spectrum(self, fft_shape: tuple[int, int]) -> np.ndarray:
        """rfft2 of the zero-padded image at `fft_shape` (cached: one per size)."""
        spec = self._spectra.get(fft_shape)
        if spec is None:
            spec = sfft.rfft2(self.X, s=fft_shape)
            self._spectra[fft_shape] = spec
        return spec


def template_fft_shape(shape: tuple[int, int], mask_shape: tuple[int, int],
                       anchor: tuple[int, int]) -> tuple[int, int]:
    """A real-FFT size at which correlating a zero-padded image with a mask anchored at
    `anchor` never wraps."""
    (M, N), (J, K) = shape, mask_shape
    return (sfft.next_fast_len(M + max(anchor[0], J - 1 - anchor[0]), real=True),
            sfft.next_fast_len(N + max(anchor[1], K - 1 - anchor[1]), real=True))


def dense_correlation(frame: FrameSums, mask: np.ndarray, anchor: tuple[int, int], margin: int,
                      spectrum_of) -> np.ndarray:
    """r of one template at every window centre of the image (float32 M x N), honest at the
    borders. `anchor` is the mask's window-centre element, `margin` the surround ring's width;
    `spectrum_of(mask, anchor, fft_shape)` gives the mask's anchored spectrum (cached by the caller)."""
    M, N = frame.shape
    J, K = mask.shape
    fft_shape = template_fft_shape(frame.shape, mask.shape, anchor)
    s_in = sfft.irfft2(frame.spectrum(fft_shape) * spectrum_of(mask, anchor, fft_shape), s=fft_shape)[:M, :N]
    rows, cols = np.arange(M)[:, None], np.arange(N)[None, :]
    n_in = valid_counts(frame.shape, integral(mask), anchor, rows, cols)
    size, wanchor = (J + 2 * margin, K + 2 * margin), (anchor[0] + margin, anchor[1] + margin)
    n_w = (np.minimum(rows - wanchor[0] + size[0], M) - np.maximum(rows - wanchor[0], 0)).clip(0) * \
          (np.minimum(cols - wanchor[1] + size[1], N) - np.maximum(cols - wanchor[1], 0)).clip(0)
    s_w = box_sums(frame.I1, frame.shape, size, wanchor, rows, cols)
    q_w = box_sums(frame.I2, frame.shape, size, wanchor, rows, cols)
    r = correlation_from_sums(s_in, n_in, s_w, q_w, n_w)
    return (r * evidence_weight(n_w / float(size[0] * size[1]))).astype(np.float32)


#: A window with at least this fraction of its pixels inside the image keeps its correlation.
FULL_EVIDENCE = 0.7


def evidence_weight(seen: np.ndarray) -> np.ndarray:
    """Shrinks a correlation measured on a window only partly inside the image, by the square
    root of the fraction seen relative to FULL_EVIDENCE (a correlation's noise grows as
    1 / sqrt(pixels)), so a few pixels at the border cannot look like a whole target, while a
    target cut by the border at its middle keeps most of its score."""
    return np.sqrt(np.clip(np.asarray(seen) / FULL_EVIDENCE, 0.0, 1.0))


def window_pixels(X: np.ndarray, mask: np.ndarray, anchor: tuple[int, int], margin: int, row: int, col: int):
    """The pixels of one candidate's window inside the image: (inside values, surround values,
    surround pixels in the image / surround pixels of the whole window)."""
    M, N = X.shape
    J, K = mask.shape
    r0, c0 = row - anchor[0] - margin, col - anchor[1] - margin
    H, W = J + 2 * margin, K + 2 * margin
    a0, b0 = max(r0, 0), max(c0, 0)
    a1, b1 = min(r0 + H, M), min(c0 + W, N)
    win = X[a0:a1, b0:b1]
    widened = np.zeros((H, W), bool)
    widened[margin:margin + J, margin:margin + K] = mask > 0
    inside = widened[a0 - r0:a1 - r0, b0 - c0:b1 - c0]
    surround_total = H * W - int(mask.sum())
    surround = win[~inside]
    return win[inside], surround, (surround.size / surround_total if surround_total else 1.0)


def second_metric(inside: np.ndarray, surround: np.ndarray, dark: bool, seen: float = 1.0) -> float:
    """z2 of the module docstring from a candidate's inside and surround pixel values (dark: the
    target is darker than its surround). `seen` is the fraction of the surround inside the image:
    the unseen part counts as undecided (0.5), neither clean nor cluttered."""
    return seen * _split_quality(inside, surround, dark) + 0.5 * (1.0 - seen)


def _split_quality(inside: np.ndarray, surround: np.ndarray, dark: bool) -> float:
    if inside.size == 0:
        return 0.0
    if surround.size == 0:
        return 1.0
    mu_in = float(inside.mean(dtype=np.float64))
    background = float(np.median(surround))
    mid = 0.5 * (mu_in + background)
    if dark:
        clean = np.count_nonzero(surround > mid) / surround.size
        filled = np.count_nonzero(inside <= mid) / inside.size
    else:
        clean = np.count_nonzero(surround < mid) / surround.size
        filled = np.count_nonzero(inside >= mid) / inside.size
    if (mu_in <= background) != dark:      # no contrast of the expected sign: nothing separates
        return 0.0
    return float(min(clean, filled))


# --- the background's contrast distribution (false-alarm budget) ------------------------------

#: Samples of the background's contrast taken per search image and class (a regular lattice).
BACKGROUND_SAMPLES = 512
#: The background's tail in significance units k (contrast minus the image's median contrast,
#: over its robust spread): a background candidate passes k with probability
#: TAIL_RATE * exp(-(k - TAIL_START) / TAIL_SCALE) per trial. The shape is a property of ground
#: texture at target scale, fitted once on the tuning seeds (docs/detector.md); the centre and
#: spread are each image's own.
TAIL_START = 3.0
TAIL_SCALE = 1.2
TAIL_RATE = 8e-4
#: Expected background candidates per frame at which a candidate's significance is 0.5.
REFERENCE_RATE = 0.05


@dataclass(frozen=True)
class Background:
    """A search image's distribution of one class's contrast Delta = mu_in - mu_out over its
    window centres (from `sample_background`): the significance of a contrast is
    k = (Delta - centre) / scale (bright targets; the negative for dark ones). `trials` is the
    number of independent chances a frame's background has to produce a candidate of the class:
    its area in template footprints times the class's azimuth groups."""

    centre: float
    scale: float
    trials: float

    def significance(self, delta, polarity: int) -> np.ndarray:
        k = (np.asarray(delta, np.float64) - self.centre) / self.scale
        return k if polarity == 0 else -k

    def expected_false_alarms(self, delta, polarity: int) -> np.ndarray:
        """Expected background candidates per frame at least as significant as `delta`."""
        k = self.significance(delta, polarity)
        p = TAIL_RATE * np.exp(-(k - TAIL_START) / TAIL_SCALE)
        return self.trials * np.minimum(p, 1.0)


def weight_of_evidence(expected: np.ndarray) -> np.ndarray:
    """A candidate's significance in (0, 1]: 1 / (1 + E / REFERENCE_RATE), E the expected
    number of background candidates per frame at least as strong (0.5 at E = REFERENCE_RATE)."""
    return 1.0 / (1.0 + np.asarray(expected, np.float64) / REFERENCE_RATE)


def sample_background(X: np.ndarray, mask: np.ndarray, anchor: tuple[int, int], margin: int,
                      trials: float) -> Background | None:
    """The Background of one template in image X, from its contrast at a regular lattice of
    window centres whose whole window lies in the image (median and 1.4826 x median absolute
    deviation: robust to the few targets among the samples). None when the image holds too few
    such windows to say anything (the caller then declares by the absolute thresholds alone)."""
    M, N = X.shape
    J, K = mask.shape
    H, W = J + 2 * margin, K + 2 * margin
    rows_free, cols_free = M - H + 1, N - W + 1
    if rows_free < 8 or cols_free < 8:
        return None
    step = max(1, int(np.sqrt(rows_free * cols_free / BACKGROUND_SAMPLES)))
    r0 = np.arange(0, rows_free, step)
    c0 = np.arange(0, cols_free, step)
    windows = np.lib.stride_tricks.sliding_window_view(X, (H, W))[r0[:, None], c0[None, :]]
    windows = windows.reshape(-1, H * W)
    inner = np.zeros((H * W, 2), np.float32)          # the silhouette and the whole window
    inner[:, 0].reshape(H, W)[margin:margin + J, margin:margin + K] = mask
    inner[:, 1] = 1.0
    n_in = float(inner[:, 0].sum())
    sums = (windows @ inner).astype(np.float64)
    s_in, s_w = sums[:, 0], sums[:, 1]
    delta = s_in / n_in - (s_w - s_in) / (H * W - n_in)
    centre = float(np.median(delta))
    scale = 1.4826 * float(np.median(np.abs(delta - centre)))
    return Background(centre, max(scale, 1e-4), float(trials))
