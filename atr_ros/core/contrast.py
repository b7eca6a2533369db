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
window's pixels inside the image, with the counts they have there (the search counts them from
each silhouette's integral image or its runs along rows); the fraction of the surround inside
the image is returned so a caller can refuse to declare a candidate whose surround is mostly
unknown.

numpy / scipy, and numba for the loops over windows (one compiled loop where numpy would
make a temporary array per operation): no ROS here.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numba
import numpy as np
import scipy.fft as sfft
from scipy import ndimage

#: Variance below which a window is flat (no contrast: r = 0). Pixel values are in [0, 1]; an
#: 8-bit image's quantisation step alone has a variance of (1/255)^2 / 12 ~ 1.3e-6.
FLAT_VARIANCE = 1e-7
#: The shaded fits' eigen-directions under this share of their normal equations' largest are
#: left out: collinear regressors (a flat top, where T n_z = T).
COLLINEAR_CUT = 1e-10


def integral(X: np.ndarray) -> np.ndarray:
    """(M + 1) x (N + 1) float64 integral image: I[i, j] = sum of X[:i, :j] (down the columns,
    then along the rows), of a template's mask or proxy; the frame's are compiled passes with
    the same additions (`contrast_search._integrals`)."""
    out = np.zeros((X.shape[0] + 1, X.shape[1] + 1), np.float64)
    body = out[1:, 1:]
    np.cumsum(X, axis=0, dtype=np.float64, out=body)
    np.cumsum(body, axis=1, out=body)
    return out


#: A window with at least this fraction of its pixels inside the image keeps its correlation.
FULL_EVIDENCE = 0.7


@numba.njit(cache=True, nogil=True, error_model="numpy")
def evidence_weight(seen: float) -> float:
    """Shrinks a correlation measured on a window only partly inside the image (`seen`: the
    fraction of its pixels inside), by the square root of that fraction relative to
    FULL_EVIDENCE (a correlation's noise grows as 1 / sqrt(pixels)), so a few pixels at the
    border cannot look like a whole target, while a target cut by the border at its middle
    keeps most of its score."""
    return np.sqrt(min(max(seen / FULL_EVIDENCE, 0.0), 1.0))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def window_fit(s_in, n_in, s_w, q_w, n_w, full, s_top, n_top, two_region):
    """(z weighted by the evidence seen, Delta) of one window from its sums (module docstring):
    s_in, n_in the sum and count inside the silhouette, s_w, q_w, n_w the window's sums of X,
    X^2 and its count, all over pixels inside the image, `full` the window's size. With d = s_in - n_in
    mean_W, the one-region fit is r = d / sqrt(n_in n_out var_W) (= sqrt(p (1 - p))
    (mu_in - mu_out) / sigma_W) and Delta = mu_in - mu_out = d n_W / (n_in n_out).

    With a top region (s_top, n_top: the sum and count of the silhouette's upward-facing part),
    the inside is fitted as two regions of their own brightness (a lit top above a side in shade,
    a sphere's cap within its limb): z = sign sqrt(SS_between / SS_total), SS_between gaining
    n_top n_rest / n_in (mu_top - mu_rest)^2 over the one-region fit, the sign that of the top's
    contrast with the surround. Where n_top is 0 (none, or a window cut by the image border) the
    one-region fit stands. z = Delta = 0 where the window is flat or a part is empty.

    Scalars in float64; `two_region` says whether a top region is given (else s_top and n_top
    are not read). Every compiled search loop calls this one."""
    var, n_out, d, inside_out = _moments(s_in, n_in, s_w, q_w, n_w)
    r = 0.0
    delta = 0.0
    if inside_out > 0 and var > FLAT_VARIANCE:
        delta = _contrast(d, n_w, inside_out)
        n_rest = n_in - n_top
        if two_region and n_top > 0 and n_rest > 0:
            mu_top = s_top / n_top
            mu_rest = (s_in - s_top) / n_rest
            mu_out = (s_w - s_in) / n_out
            step = mu_top - mu_rest
            between = d * delta + n_top * n_rest / n_in * (step * step)
            r = _sign(mu_top - mu_out) * np.sqrt(min(max(between / (n_w * var), 0.0), 1.0))
        elif two_region:
            r = _sign(d) * np.sqrt(min(max(d * delta / (n_w * var), 0.0), 1.0))
        else:
            r = d / np.sqrt(inside_out * var)
        r = min(max(r, -1.0), 1.0)
    if n_w < full:      # the weight is exactly 1 elsewhere
        r *= evidence_weight(n_w / full)
    return r, delta


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _moments(s_in, n_in, s_w, q_w, n_w):
    """`window_fit`'s window variance, n_out, d = s_in - n_in mean_W and n_in n_out."""
    mean = s_w / n_w
    var = q_w / n_w
    var -= mean * mean                  # the window's variance (float64: a difference)
    n_out = n_w - n_in
    return var, n_out, s_in - n_in * mean, n_in * n_out


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _contrast(d, n_w, inside_out):
    """`window_fit`'s Delta = d n_W / (n_in n_out)."""
    delta = d * n_w
    delta /= inside_out
    return delta


#: How far below a screen's fit `screened_window_fit` lets |r| fall before it leaves r at 0: its
#: squared test rounds differently from window_fit's division and square root.
REACH_SLACK = 1e-9


@numba.njit(cache=True, nogil=True, error_model="numpy")
def screened_window_fit(s_in, n_in, s_w, q_w, n_w, full, fit):
    """`window_fit`'s one-region (r, Delta), with r left at 0 where |r| cannot reach `fit` > 0,
    found without r's division and square root: |r| <= |d| / sqrt(n_in n_out var) (the evidence
    weight is at most 1), so it needs d^2 >= fit^2 n_in n_out var (to REACH_SLACK)."""
    var, n_out, d, inside_out = _moments(s_in, n_in, s_w, q_w, n_w)
    if not (inside_out > 0 and var > FLAT_VARIANCE):
        return 0.0, 0.0
    if d * d < (fit * fit) * (1.0 - REACH_SLACK) * (inside_out * var):
        return 0.0, _contrast(d, n_w, inside_out)
    return window_fit(s_in, n_in, s_w, q_w, n_w, full, 0.0, 0.0, False)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _sign(x):
    return 1.0 if x > 0 else (-1.0 if x < 0 else x)     # np.sign: 0 and NaN kept


def template_fft_shape(shape: tuple[int, int], mask_shape: tuple[int, int],
                       anchor: tuple[int, int]) -> tuple[int, int]:
    """A real-FFT size at which correlating a zero-padded image with a mask anchored at
    `anchor` never wraps."""
    (M, N), (J, K) = shape, mask_shape
    return (sfft.next_fast_len(M + max(anchor[0], J - 1 - anchor[0]), real=True),
            sfft.next_fast_len(N + max(anchor[1], K - 1 - anchor[1]), real=True))


def window_pixels(X: np.ndarray, mask: np.ndarray, anchor: tuple[int, int], margin: int, row: int, col: int,
                  top: np.ndarray | None = None):
    """The pixels of one candidate's window inside the image: (inside values, surround values,
    surround pixels in the image / surround pixels of the whole window). With a top region
    (Template.top), the inside values are the top's: the lit face the second metric judges, a
    side in shade being no hole in the target."""
    M, N = X.shape
    J, K = mask.shape
    r0, c0 = row - anchor[0] - margin, col - anchor[1] - margin
    H, W = J + 2 * margin, K + 2 * margin
    a0, b0 = max(r0, 0), max(c0, 0)
    a1, b1 = min(r0 + H, M), min(c0 + W, N)
    win = X[a0:a1, b0:b1]
    widened = np.zeros((H, W), bool)
    widened[margin:margin + J, margin:margin + K] = mask > 0
    sel = np.s_[a0 - r0:a1 - r0, b0 - c0:b1 - c0]
    inside = widened[sel]
    surround_total = H * W - int(mask.sum())
    surround = win[~inside]
    if top is not None:
        lit = np.zeros((H, W), bool)
        lit[margin:margin + J, margin:margin + K] = top > 0
        inside = lit[sel]
    return win[inside], surround, (surround.size / surround_total if surround_total else 1.0)


#: Sectors of the surround around the window centre that `enclosure` compares the inside with.
ENCLOSURE_SECTORS = 8
#: Sectors with fewer surround pixels inside the image than this are not judged.
ENCLOSURE_MIN_PIXELS = 3
#: Enclosure at and above which the score is not lowered (`enclosure_factor`).
ENCLOSURE_FLOOR = 0.3


def sector_map(mask: np.ndarray, anchor: tuple[int, int], margin: int) -> np.ndarray:
    """A template's window (its silhouette's box widened by `margin`) as `enclosure` divides
    it: -1 inside the silhouette, else the pixel's angular sector (0 .. ENCLOSURE_SECTORS - 1)
    about the window centre."""
    J, K = mask.shape
    u, v = np.mgrid[0:J + 2 * margin, 0:K + 2 * margin]
    angle = np.arctan2((u - (anchor[0] + margin)).astype(np.float64), (v - (anchor[1] + margin)).astype(np.float64))
    out = (((angle + np.pi) / (2 * np.pi) * ENCLOSURE_SECTORS).astype(np.int64) % ENCLOSURE_SECTORS).astype(np.int8)
    out[margin:margin + J, margin:margin + K][mask > 0] = -1
    return out


def enclosure(X: np.ndarray, sectors: np.ndarray, anchor: tuple[int, int], margin: int, row: int, col: int,
              dark: bool) -> float:
    """How well the surround encloses a candidate on every side: the contrast between the
    inside's mean and the least contrasting of ENCLOSURE_SECTORS angular sectors of the surround
    (`sectors`: the template's `sector_map`), as a share of the contrast to the whole surround,
    clipped to [-1, 0.99]. A target on open ground has contrast on every side (near 1); the end
    of a bar or a stripe has none where the bar goes on (near 0), which the whole surround's mean
    and z2's bright-pixel fraction hardly see. 0 when the inside does not contrast with the
    surround at all. Pixels outside the image are missing; sectors with fewer than
    ENCLOSURE_MIN_PIXELS surround pixels inside the image are not judged."""
    return sector_fits(X, sectors, anchor, margin, row, col, dark)[0]


def sector_fits(X: np.ndarray, sectors: np.ndarray, anchor: tuple[int, int], margin: int, row: int, col: int,
                dark: bool) -> tuple[float, float]:
    """(`enclosure`, the open-side fit) of a candidate from one pass over its window. The
    open-side fit is z1's one-region fit (r for a bright target, -r for a dark one) over the
    window less its least contrasting side: the least contrasting sector and the less
    contrasting of its two neighbours (a quarter of the surround with 8 sectors). A dark
    target's cast shadow, as dark as it and joined to it, lies on one side, where it makes the
    larger silhouette of another class fit better than the target's own; with that side left out
    the own silhouette fits best."""
    e, fit = _sector_fits(X, sectors, int(anchor[0]), int(anchor[1]), int(margin), int(row), int(col),
                          -1.0 if dark else 1.0, ENCLOSURE_SECTORS, ENCLOSURE_MIN_PIXELS)
    return float(e), float(fit)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _sector_fits(X, sectors, ar, ac, margin, row, col, sign, n_sectors, min_pixels):
    M, N = X.shape
    H, W = sectors.shape
    r0, c0 = row - ar - margin, col - ac - margin
    sums = np.zeros(n_sectors)
    squares = np.zeros(n_sectors)
    counts = np.zeros(n_sectors)
    s_in = q_in = n_in = 0.0
    for i in range(max(r0, 0), min(r0 + H, M)):
        for j in range(max(c0, 0), min(c0 + W, N)):
            k = sectors[i - r0, j - c0]
            x = float(X[i, j])
            if k < 0:
                s_in += x
                q_in += x * x
                n_in += 1.0
            else:
                sums[k] += x
                squares[k] += x * x
                counts[k] += 1.0
    n_out = counts.sum()
    if n_in == 0 or n_out == 0:
        return 0.0, 0.0
    mu_in = s_in / n_in
    contrast = np.full(n_sectors, np.inf)        # each judged sector's contrast with the inside
    for k in range(n_sectors):
        if counts[k] >= min_pixels:
            contrast[k] = sign * (mu_in - sums[k] / counts[k])
    worst = int(np.argmin(contrast))
    whole = sign * (mu_in - sums.sum() / n_out)
    e = 0.0
    if whole > 0 and contrast[worst] < np.inf:
        e = min(max(contrast[worst] / whole, -1.0), 0.99)
    s_w, q_w, n_w = s_in + sums.sum(), q_in + squares.sum(), n_in + n_out
    if contrast[worst] < np.inf:        # the open side: the weakest sector and the weaker of its neighbours
        before, after = (worst - 1) % n_sectors, (worst + 1) % n_sectors
        side = before if contrast[before] <= contrast[after] else after
        s_w -= sums[worst]
        q_w -= squares[worst]
        n_w -= counts[worst]
        if side != worst and contrast[side] < np.inf:
            s_w -= sums[side]
            q_w -= squares[side]
            n_w -= counts[side]
    mean = s_w / n_w
    var = q_w / n_w - mean * mean
    rest = n_w - n_in
    fit = 0.0
    if rest > 0 and var > FLAT_VARIANCE:
        fit = sign * min(max((s_in - n_in * mean) / np.sqrt(n_in * rest * var), -1.0), 1.0)
    return e, fit


#: The side's ring in `side_contrast`: surround pixels within this many steps (4-connected) of
#: the silhouette's part below its top region.
SIDE_RING_PX = 2
#: `side_contrast` judges a side and its ring of at least this many pixels each.
SIDE_MIN_PIXELS = 5


def side_contrast(X: np.ndarray, mask: np.ndarray, top: np.ndarray, anchor: tuple[int, int], margin: int,
                  row: int, col: int) -> float:
    """How far a walled silhouette's side stands out of the ground beside it: the silhouette's
    part below its top region (a box's or an upright cylinder's visible wall) against the
    surround pixels within SIDE_RING_PX of it, |mean difference| over the window's standard
    deviation, for the window centred at (row, col). A wall is seldom the ground's own
    brightness; laid over a sphere's lit disk, a cylinder's silhouette has its side on the ground
    there. NaN where the window leaves the image or the side or its ring has fewer than
    SIDE_MIN_PIXELS pixels."""
    M, N = X.shape
    J, K = mask.shape
    r0, c0 = row - anchor[0] - margin, col - anchor[1] - margin
    H, W = J + 2 * margin, K + 2 * margin
    if r0 < 0 or c0 < 0 or r0 + H > M or c0 + W > N:
        return float("nan")
    s_side, n_side, s_ring, n_ring, spread = _side_sums(X[r0:r0 + H, c0:c0 + W], np.asarray(mask),
                                                        np.asarray(top, np.bool_), margin, SIDE_RING_PX)
    if n_side < SIDE_MIN_PIXELS or n_ring < SIDE_MIN_PIXELS:
        return float("nan")
    return float(abs(s_side / n_side - s_ring / n_ring) / (spread + 1e-6))


@numba.njit(cache=True, nogil=True, inline="always")
def _in_mask(mask, margin, i, j):
    """Whether window pixel (i, j) lies in the silhouette `mask` placed `margin` in from the
    window's corner."""
    a, b = i - margin, j - margin
    return 0 <= a < mask.shape[0] and 0 <= b < mask.shape[1] and mask[a, b] > 0


@numba.njit(cache=True, nogil=True, inline="always")
def _on_side(mask, top, margin, i, j):
    """Whether window pixel (i, j) lies in the silhouette and not in its top region."""
    return _in_mask(mask, margin, i, j) and not top[i - margin, j - margin]


@numba.njit(cache=True, nogil=True)
def _side_sums(win, mask, top, margin, reach):
    """`side_contrast`'s sums in one pass over the window (the silhouette `mask` and its top
    region `top` placed `margin` in): of the side (inside, not top) and of its ring (outside,
    within `reach` 4-connected steps of a side pixel: a dilation of the side `reach` times), their
    counts, and the window's standard deviation."""
    H, W = win.shape
    s_side = 0.0
    s_ring = 0.0
    n_side = 0
    n_ring = 0
    total = 0.0
    for i in range(H):
        for j in range(W):
            total += win[i, j]
    mean = total / (H * W)
    var = 0.0
    for i in range(H):
        for j in range(W):
            v = np.float64(win[i, j])
            var += (v - mean) * (v - mean)
            if _in_mask(mask, margin, i, j):
                if not top[i - margin, j - margin]:
                    s_side += v
                    n_side += 1
                continue
            near = False
            for di in range(-reach, reach + 1):
                ii = i + di
                if ii < 0 or ii >= H:
                    continue
                rest = reach - abs(di)
                for jj in range(max(j - rest, 0), min(j + rest + 1, W)):
                    if _on_side(mask, top, margin, ii, jj):
                        near = True
                        break
                if near:
                    break
            if near:
                s_ring += v
                n_ring += 1
    return s_side, n_side, s_ring, n_ring, np.sqrt(var / (H * W))


def enclosure_factor(e: float) -> float:
    """The score's factor for an enclosure e: 1 from ENCLOSURE_FLOOR up, falling linearly to 0
    at e = -1 ((1 + e) / (1 + ENCLOSURE_FLOOR) below the floor)."""
    return min(1.0, (1.0 + e) / (1.0 + ENCLOSURE_FLOOR))


def second_metric(inside: np.ndarray, surround: np.ndarray, dark: bool, seen: float = 1.0) -> float:
    """z2 of the module docstring from a candidate's inside and surround pixel values (dark: the
    target is darker than its surround). `seen` is the fraction of the surround inside the image:
    the unseen part counts as undecided (0.5), neither clean nor cluttered."""
    inside, surround = np.ravel(inside), np.ravel(surround)
    if inside.dtype != np.float32 or surround.dtype != np.float32:
        inside, surround = inside.astype(np.float64), surround.astype(np.float64)
    q = _split_quality(np.ascontiguousarray(inside), np.ascontiguousarray(surround), bool(dark))
    return seen * q + 0.5 * (1.0 - seen)


def window_second_metric(X: np.ndarray, mask: np.ndarray, anchor: tuple[int, int], margin: int, row: int,
                         col: int, dark: bool, top: np.ndarray | None = None) -> tuple[float, float]:
    """(`second_metric` of one candidate's window, the surround's share inside the image): the
    window's pixels as `window_pixels` splits them, gathered and judged in one compiled pass."""
    J, K = mask.shape
    total = (J + 2 * margin) * (K + 2 * margin) - int(mask.sum())
    q, seen_pixels = _window_split(X, mask, mask if top is None else top, int(anchor[0]), int(anchor[1]),
                                   int(margin), int(row), int(col), bool(dark))
    seen = seen_pixels / total if total else 1.0
    return seen * q + 0.5 * (1.0 - seen), seen


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _window_split(X, mask, lit, ar, ac, margin, row, col, dark):
    """`_split_quality` of the window's inside (`lit` > 0: the mask, or its top region) and
    surround (mask == 0) pixels inside the image, in row-major order, and the surround's pixel
    count there."""
    M, N = X.shape
    J, K = mask.shape
    r0, c0 = row - ar - margin, col - ac - margin
    H, W = J + 2 * margin, K + 2 * margin
    inside = np.empty(H * W, np.float32)
    surround = np.empty(H * W, np.float32)
    n_in = n_out = 0
    for i in range(max(r0, 0), min(r0 + H, M)):
        u = i - r0 - margin
        for j in range(max(c0, 0), min(c0 + W, N)):
            v = j - c0 - margin
            box = 0 <= u < J and 0 <= v < K
            x = X[i, j]
            if box and lit[u, v] > 0:
                inside[n_in] = x
                n_in += 1
            if not (box and mask[u, v] > 0):
                surround[n_out] = x
                n_out += 1
    return _split_quality(inside[:n_in], surround[:n_out], dark), float(n_out)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _split_quality(inside, surround, dark):
    """min(clean, filled) of pixel values (float32, or float64) split at the midpoint of the
    inside's mean and the surround's median (numpy's: the mean of the two middle values in the
    pixels' type for an even count), the pixels compared with it in their type, as numpy
    compares an array with a Python float; 0 without the contrast's expected sign."""
    if inside.size == 0:
        return 0.0
    if surround.size == 0:
        return 1.0
    s = 0.0
    for k in range(inside.size):
        s += np.float64(inside[k])
    mu_in = s / inside.size
    n = surround.size
    ordered = np.partition(surround, n // 2)
    half = np.full(1, 0.5).astype(surround.dtype)[0]
    if n % 2:
        background = np.float64(ordered[n // 2])
    else:
        background = np.float64((ordered[:n // 2].max() + ordered[n // 2]) * half)
    mid = np.full(1, 0.5 * (mu_in + background)).astype(surround.dtype)[0]
    clean = filled = 0
    if dark:
        for k in range(surround.size):
            clean += surround[k] > mid
        for k in range(inside.size):
            filled += inside[k] <= mid
    else:
        for k in range(surround.size):
            clean += surround[k] < mid
        for k in range(inside.size):
            filled += inside[k] >= mid
    if (mu_in <= background) != dark:      # no contrast of the expected sign: nothing separates
        return 0.0
    return min(clean / surround.size, filled / inside.size)


#: How far (pixels, along rows and columns) `shaded_fit` lets a class's shaded surface settle
#: around the window centre its silhouette fit chose. The binary silhouette and the shaded
#: surface weigh a window's pixels differently (a cylinder's dark side and its cast shadow pull
#: the silhouette's best centre a pixel or two away from the surface's), and of two classes
#: compared at one place each should be judged where it explains the window best. On the tuning
#: seeds' contested places: the class of the larger evidence is the true one at 621 of 666
#: judged at the silhouette's centre, 629 within 2 pixels (no condition worse).
SHADED_REACH = 2


def shaded_fit(X: np.ndarray, mask: np.ndarray, normals: np.ndarray, anchor: tuple[int, int], margin: int,
               row: int, col: int, reach: int = 0, trim: float = 0.0) -> float:
    """How much of a candidate's window the class's shaded surface explains: R^2 of the window's
    pixels (those inside the image; the silhouette's box plus `margin`, the second metric's
    window) fitted by a surround that is a plane in the window's coordinates and, inside the
    silhouette, brightness linear in the surface normal n (`Template.surface`):

        X = c + S (g_r r + g_c c) + T (b + s . n) + e (G * T - T),   S = 1 - T.

    Inside, that is Lambertian shading under one unknown light s, unclamped, with an unknown
    albedo b: a sphere's bright cap and dark limb, a box's or cylinder's lit top and shaded sides,
    all fitted by one model per class. The surround's plane takes up what is not the target's and
    is not constant either: a cast shadow darkening one side of the window, a light gradient,
    vignetting (on the tuning seeds' contested places the true class wins 634 of 666 with it,
    629 without). The last term is the optics' softening of the outline (G a Gaussian of
    OUTLINE_BLUR_PX), the same for every class, so that no class's normals are credited with
    the blur. The least-squares fit goes through the normal equations of the centred
    regressors, solved by eigen-decomposition so that collinear ones (a flat top, where
    T n_z = T) drop out. 0 for a flat window.

    With `reach` > 0, the best R^2 of the window centred anywhere within `reach` pixels (rows and
    columns) of (row, col) (SHADED_REACH). Windows wholly inside the image share their normal
    equations; at the border each centre is fitted on its own pixels inside the image.

    With `trim` > 0 (SHADED_TRIM), the window at that best centre is fitted once more without the
    `trim` share of its surround's pixels that the first fit explains worst, and that R^2 is
    returned: what lies beside a target and is not ground (its own cast shadow, a neighbour's
    edge, a stripe's) is no class's to explain, and a larger silhouette that covers some of it
    would otherwise be credited."""
    return shaded_fit_of(X, shaded_model(mask, normals, margin), anchor, margin, row, col, reach, trim)


def shaded_fit_of(X: np.ndarray, model: "ShadedModel", anchor: tuple[int, int], margin: int, row: int, col: int,
                  reach: int = 0, trim: float = 0.0) -> float:
    """`shaded_fit` with the template's regressors made beforehand (`shaded_model`): a
    template's candidates in frame after frame share them."""
    found = _shaded_fits_inside(X, model, anchor, margin, row, col, reach)
    if found is None:
        found = _shaded_fits_at_border(X, model, anchor, margin, row, col, reach)
    r2, (dr, dc) = found
    if trim <= 0 or r2 <= 0:
        return r2
    return _trimmed_fit(X, model, anchor, margin, row + dr, col + dc, trim)


#: The share of a window's surround pixels the shaded fit's second pass leaves out
#: (`shaded_fit`'s `trim`): on the tuning seeds' contested sphere/cylinder places the class of
#: the larger evidence is wrong at 20 of 638 with it, 27 without, none worse (docs/suite.md
#: "The shaded fit without the surround's outliers").
SHADED_TRIM = 0.25


#: The optics' blur (Gaussian sigma, pixels) whose softening of the silhouette's outline
#: `shaded_fit` fits as a term of its own: without it a sphere's normals (n_z falling to its
#: limb) explain the blurred edge of any disk, and a flat cylinder top or a cast shadow's
#: blurred outline favours the sphere. Chosen on the suite's tuning seeds (0.6 / 1.0 / 1.5 px,
#: docs/suite.md "The optics' blur in the shaded fit").
OUTLINE_BLUR_PX = 1.0


def _regressors(mask: np.ndarray, normals: np.ndarray, margin: int) -> np.ndarray:
    """(7, H, W) regressors of `shaded_fit` over the window (the mask's box plus `margin`): T,
    T n_x, T n_y, T n_z, the surround's row and column coordinates (centred, in window sides) and
    the outline's softening by the optics (T blurred by OUTLINE_BLUR_PX, less T)."""
    J, K = mask.shape
    H, W = J + 2 * margin, K + 2 * margin
    t = mask > 0
    regs = np.zeros((7, H, W))
    regs[0, margin:margin + J, margin:margin + K] = t
    regs[1:4, margin:margin + J, margin:margin + K] = np.moveaxis(normals, -1, 0) * t
    surround = 1.0 - regs[0]
    regs[4] = surround * ((np.arange(H) - (H - 1) / 2) / H)[:, None]
    regs[5] = surround * ((np.arange(W) - (W - 1) / 2) / W)[None, :]
    regs[6] = ndimage.gaussian_filter(regs[0], OUTLINE_BLUR_PX, mode="constant") - regs[0]
    return regs


class ShadedModel:
    """One template's regressors for `shaded_fit` ((k, H, W), `_regressors`) as its fits use them:
    flattened (k, H*W) and pixel by pixel (H*W, k), their sums, means, pairwise products' sums and
    centred normal equations over the whole window (the same at every window inside the image),
    and integral images of them and of their pairwise products for the windows the border cuts
    (made on first use)."""

    def __init__(self, regs: np.ndarray):
        k = regs.shape[0]
        self.shape = regs.shape
        self.A = regs.reshape(k, -1)
        n = self.A.shape[1]
        self.sums = self.A.sum(axis=1)
        self.products = self.A @ self.A.T
        self.col_mean = self.sums / n
        self.G = self.products - n * (self.col_mean[:, None] * self.col_mean)
        self.empty = not regs[0].any()
        self._integrals = None
        self._eigen = None

    @property
    def eigen(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The whole window's centred normal equations G decomposed (eigenvalues, eigenvectors
        as columns) and the eigen-directions kept (above COLLINEAR_CUT of the largest:
        `_explained`), made on first use."""
        if self._eigen is None:
            w, V = np.linalg.eigh(self.G)
            self._eigen = (w, np.ascontiguousarray(V), w > COLLINEAR_CUT * max(w[-1], 1e-300))
        return self._eigen

    @property
    def by_pixel(self) -> np.ndarray:
        """(H*W, k): the regressors pixel by pixel, a view of A (no copy kept)."""
        return self.A.T

    @property
    def integrals(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Integral images over the window of the regressors ((k, H + 1, W + 1)) and of their
        pairwise products that do not vanish everywhere (an inside-only regressor's with a
        surround-only one does: 8 of the 28 pairs), then one map of zeros ((m + 1, H + 1, W + 1)),
        and the (k, k) index of each pair's map there: any rectangle's sums in four lookups (a
        window the border cuts sees a rectangle of itself)."""
        if self._integrals is None:
            k, H, W = self.shape
            index = pair_index(k)
            a, c = np.triu_indices(k)
            vanish = ~np.any((self.A[a] != 0) & (self.A[c] != 0), axis=1)
            slot = np.cumsum(~vanish) - 1
            slot[vanish] = int((~vanish).sum())          # the map of zeros, after the others
            self._integrals = (_stacked_integral(self.A.reshape(k, H, W)),
                               _product_integrals(self.A, H, W, a[~vanish], c[~vanish]), slot[index])
        return self._integrals

    def rect_products(self, lo_r, hi_r, lo_c, hi_c) -> np.ndarray:
        """The regressors' pairwise products' sums over the rectangle rows [lo_r, hi_r), columns
        [lo_c, hi_c) of the window ((k, k), or (k, k, n) for n rectangles), from `integrals`."""
        _, pairs, index = self.integrals
        return _rect_sums(pairs, lo_r, hi_r, lo_c, hi_c)[index]


@functools.lru_cache(maxsize=None)
def pair_index(k: int) -> np.ndarray:
    """(k, k): the index of the pair (a, c) among the k (k + 1) / 2 pairs a <= c taken row by
    row (symmetric: (c, a) is (a, c)'s). Made once per k (every border fit asks), read-only."""
    out = np.zeros((k, k), np.int64)
    t = 0
    for a in range(k):
        for c in range(a, k):
            out[a, c] = out[c, a] = t
            t += 1
    out.flags.writeable = False
    return out


def _stacked_integral(F: np.ndarray) -> np.ndarray:
    """`integral` of each of F's (m, H, W) maps: (m, H + 1, W + 1) float64."""
    out = np.zeros((F.shape[0], F.shape[1] + 1, F.shape[2] + 1))
    np.cumsum(F, axis=1, out=out[:, 1:, 1:])
    np.cumsum(out[:, 1:, 1:], axis=2, out=out[:, 1:, 1:])
    return out


@numba.njit(cache=True, nogil=True)
def _product_integrals(A, H, W, first, second):
    """`_stacked_integral` of the products A[first[t]] A[second[t]] of the regressors A ((k,
    H*W)), then one map of zeros: each product formed as it is summed, down the columns, then
    along the rows, the same additions in the same order."""
    out = np.zeros((len(first) + 1, H + 1, W + 1))
    for t in range(len(first)):
        a, c = first[t], second[t]
        I = out[t]
        for i in range(H):
            for j in range(W):
                p = i * W + j
                I[i + 1, j + 1] = I[i, j + 1] + A[a, p] * A[c, p]
        for i in range(1, H + 1):
            for j in range(1, W + 1):
                I[i, j] += I[i, j - 1]
    return out


def shaded_model(mask: np.ndarray, normals: np.ndarray, margin: int) -> ShadedModel:
    """The ShadedModel of a silhouette, its surface normals and the window's margin."""
    return ShadedModel(_regressors(mask, normals, margin))


def _shaded_fits_inside(X, model: ShadedModel, anchor, margin, row, col, reach):
    """`shaded_fit`'s best R^2 over the centres within `reach` of (row, col) and that centre's
    offset (`_best_centre`), where every such window lies inside the image (else None): the
    regressors and their normal equations are the same at every centre (one eigen-decomposition,
    `ShadedModel.eigen`), so only the window's sums and the regressors' correlations with it
    change, all read from the frame in one compiled pass (`_inside_r_squared`)."""
    M, N = X.shape
    k, H, W = model.shape
    r0, c0 = row - anchor[0] - margin - reach, col - anchor[1] - margin - reach
    if r0 < 0 or c0 < 0 or r0 + H + 2 * reach > M or c0 + W + 2 * reach > N:
        return None
    if model.empty:
        return 0.0, (0, 0)
    w, V, keep = model.eigen
    r2 = _inside_r_squared(X, int(r0), int(c0), H, W, int(reach), model.A, model.col_mean, w, V, keep, FLAT_VARIANCE)
    return _best_centre(r2, np.arange(len(r2)), reach)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def box_sum(I, a0, a1, b0, b1):
    """The sum over rows [a0, a1), columns [b0, b1) of the map whose integral image is I."""
    return I[a1, b1] - I[a0, b1] - I[a1, b0] + I[a0, b0]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _inside_r_squared(X, r0, c0, H, W, reach, A, col_mean, w, V, keep, flat_variance):
    """R^2 (`_explained` / total, clipped to [0, 1]; 0 for a flat window: total <=
    flat_variance n) of the windows of top-left (r0 + dr, c0 + dc), dr and dc in
    [0, 2 reach], row-major, all inside X, against the regressors A ((k, H*W)) whose centred
    normal equations have eigenvalues w and eigenvectors V (columns), `keep` those above the
    collinear cut."""
    k = A.shape[0]
    side = 2 * reach + 1
    n = float(H * W)
    patch = np.empty((H + 2 * reach, W + 2 * reach))
    for i in range(H + 2 * reach):
        for j in range(W + 2 * reach):
            patch[i, j] = X[r0 + i, c0 + j]
    s, q, b = _window_moments(patch, A, H, W, side)
    out = np.empty(side * side)
    bo = np.empty(k)
    for o in range(side * side):
        dr, dc = o // side, o % side
        mean = s[dr, dc] / n
        total = q[dr, dc] - s[dr, dc] * mean
        if total <= flat_variance * n:
            out[o] = 0.0
            continue
        for t in range(k):
            bo[t] = b[t, dr, dc] - n * mean * col_mean[t]
        out[o] = min(max(_explained(w, V, keep, bo) / total, 0.0), 1.0)
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _window_moments(patch, A, H, W, side):
    """Per window of top-left (dr, dc) of `patch` (dr, dc in [0, side)): the sum of its pixels,
    of their squares (from the patch's integral images), and each regressor's correlation with
    them (A: (k, H*W)). The correlations accumulate side by side, pixel by pixel of the
    template: independent additions, and a regressor's zeros (each is zero on the surround or
    inside, or away from the outline) skipped."""
    k = A.shape[0]
    PH, PW = patch.shape
    I1 = np.zeros((PH + 1, PW + 1))
    I2 = np.zeros((PH + 1, PW + 1))
    for i in range(PH):
        for j in range(PW):
            v = patch[i, j]
            I1[i + 1, j + 1] = I1[i, j + 1] + I1[i + 1, j] - I1[i, j] + v
            I2[i + 1, j + 1] = I2[i, j + 1] + I2[i + 1, j] - I2[i, j] + v * v
    s = np.empty((side, side))
    q = np.empty((side, side))
    for dr in range(side):
        for dc in range(side):
            s[dr, dc] = box_sum(I1, dr, dr + H, dc, dc + W)
            q[dr, dc] = box_sum(I2, dr, dr + H, dc, dc + W)
    b = np.zeros((k, side, side))
    for i in range(H):
        for j in range(W):
            p = i * W + j
            for t in range(k):
                a = A[t, p]
                if a != 0.0:
                    for dr in range(side):
                        for dc in range(side):
                            b[t, dr, dc] += a * patch[i + dr, j + dc]
    return s, q, b


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _explained(w, V, keep, b):
    """b' G^+ b of centred normal equations G = V diag(w) V' and right-hand side b over the
    kept eigen-directions: those above COLLINEAR_CUT of the largest eigenvalue, so collinear
    regressors (a flat top, where T n_z = T) drop out. R^2 is this over the window's total sum
    of squares."""
    explained = 0.0
    for e in range(len(w)):
        if keep[e]:
            proj = 0.0
            for t in range(len(b)):
                proj += V[t, e] * b[t]
            explained += proj * proj / w[e]
    return explained


def _best_centre(r2: np.ndarray, index: np.ndarray, reach: int) -> tuple[float, tuple[int, int]]:
    """The best of the fits `r2` at the centres `index` (row-major in the (2 reach + 1)^2
    square) and its (row, col) offset from the square's middle."""
    k = int(np.argmax(r2))
    dr, dc = divmod(int(index[k]), 2 * reach + 1)
    return float(r2[k]), (dr - reach, dc - reach)


def _shaded_fits_at_border(X, model: ShadedModel, anchor, margin, row, col, reach) -> tuple[float, tuple[int, int]]:
    """`_shaded_fits_inside` where some of the windows reach past the image: each centre's fit
    on its own pixels inside the image (a rectangle of the window), its normal equations from
    the template's integral images (`ShadedModel.integrals`), in one compiled pass
    (`_border_r_squared`)."""
    M, N = X.shape
    _, H, W = model.shape
    r0, c0 = row - anchor[0] - margin - reach, col - anchor[1] - margin - reach
    PH, PW = H + 2 * reach, W + 2 * reach
    patch = np.zeros((PH, PW))
    a0, b0, a1, b1 = max(r0, 0), max(c0, 0), min(r0 + PH, M), min(c0 + PW, N)
    if a1 > a0 and b1 > b0:
        patch[a0 - r0:a1 - r0, b0 - c0:b1 - c0] = X[a0:a1, b0:b1]       # zero where unseen
    regs, pairs, index = model.integrals
    r2, ok = _border_r_squared(patch, model.A, H, W, 2 * reach + 1, a0 - r0, a1 - r0, b0 - c0, b1 - c0, regs, pairs,
                               index, COLLINEAR_CUT, FLAT_VARIANCE)
    if not ok.any():
        return 0.0, (0, 0)
    at = np.flatnonzero(ok)
    return _best_centre(r2[at], at, reach)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _border_r_squared(patch, A, H, W, side, p0, p1, q0, q1, regs, pairs, index, cut, flat_variance):
    """R^2 of each window of top-left (dr, dc) of the zero-filled patch whose rows [p0, p1) and
    columns [q0, q1) the image covers, on the pixels it sees, and whether it sees some of the
    window and of the silhouette: each window's normal equations from the regressors' sums and
    pairwise products over the rectangle it sees (`regs`, `pairs`, `index`: ShadedModel.integrals)."""
    k = A.shape[0]
    s, q, b = _window_moments(patch, A, H, W, side)
    out = np.zeros(side * side)
    ok = np.zeros(side * side, np.bool_)
    col = np.empty(k)
    G = np.empty((k, k))
    bo = np.empty(k)
    for o in range(side * side):
        dr, dc = o // side, o % side
        lo_r, hi_r = min(max(p0 - dr, 0), H), min(max(p1 - dr, 0), H)
        lo_c, hi_c = min(max(q0 - dc, 0), W), min(max(q1 - dc, 0), W)
        hi_r, hi_c = max(hi_r, lo_r), max(hi_c, lo_c)
        n = float((hi_r - lo_r) * (hi_c - lo_c))
        for t in range(k):
            col[t] = box_sum(regs[t], lo_r, hi_r, lo_c, hi_c)
        if not (n > 0 and col[0] > 0):
            continue
        ok[o] = True
        for t in range(k):
            for u in range(k):
                G[t, u] = box_sum(pairs[index[t, u]], lo_r, hi_r, lo_c, hi_c) - col[t] * col[u] / n
        mean = s[dr, dc] / n
        total = q[dr, dc] - s[dr, dc] * s[dr, dc] / n
        if total <= flat_variance * n:
            continue
        for t in range(k):
            bo[t] = b[t, dr, dc] - col[t] * mean
        w, V = np.linalg.eigh(G)
        keep = w > cut * max(w[k - 1], 1e-300)
        out[o] = min(max(_explained(w, V, keep, bo) / total, 0.0), 1.0)
    return out, ok


def _rect_sums(I: np.ndarray, lo_r, hi_r, lo_c, hi_c) -> np.ndarray:
    """Each of the stacked integral images I's ((m, H + 1, W + 1)) sums over the rectangle rows
    [lo_r, hi_r), columns [lo_c, hi_c) of its map (scalars, or arrays of rectangles: (m, ...))."""
    return I[:, hi_r, hi_c] - I[:, lo_r, hi_c] - I[:, hi_r, lo_c] + I[:, lo_r, lo_c]


def _trimmed_fit(X, model: ShadedModel, anchor, margin, row, col, trim: float) -> float:
    """`shaded_fit`'s second pass at one centre: the window's seen pixels fitted, then fitted
    again without the `trim` share of the surround's seen pixels of the largest residuals. The
    seen pixels' regressor sums and products are the template's own for a window inside the
    image, else its border integrals' over the rectangle the image covers."""
    M, N = X.shape
    _, H, W = model.shape
    r0, c0 = int(row - anchor[0] - margin), int(col - anchor[1] - margin)
    lo_r, hi_r, lo_c, hi_c = min(max(-r0, 0), H), min(max(M - r0, 0), H), min(max(-c0, 0), W), min(max(N - c0, 0), W)
    if hi_r <= lo_r or hi_c <= lo_c:
        return 0.0
    if (lo_r, hi_r, lo_c, hi_c) == (0, H, 0, W):
        sums, products = model.sums, model.products
    else:
        sums = _rect_sums(model.integrals[0], lo_r, hi_r, lo_c, hi_c)
        products = model.rect_products(lo_r, hi_r, lo_c, hi_c)
    return float(_trimmed_r_squared(X, model.by_pixel, sums, products, H, W, r0, c0, float(trim), FLAT_VARIANCE))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _trimmed_r_squared(X, P, sums, products, H, W, r0, c0, trim, flat_variance):
    """`_trimmed_fit` on the window of top-left (r0, c0), the regressors P ((H*W, k), a pixel's
    k values side by side) and their sums (k) and pairwise products' sums ((k, k)) over the
    window's pixels inside the image: R^2 as `_explained` gives it (the same rank cut of collinear
    regressors and flatness test), after the second pass. Each pass's normal equations come from
    the used pixels' sums (the second's: the first's less the pixels left out), so a pixel costs a
    few products, not a pass of k^2 per round."""
    M, N = X.shape
    k = P.shape[1]
    i0, i1, j0, j1 = max(r0, 0), min(r0 + H, M), max(c0, 0), min(c0 + W, N)
    n = max(i1 - i0, 0) * max(j1 - j0, 0)
    if n == 0:
        return 0.0
    idx = np.empty(n, np.int64)                        # the seen pixels (flat window index)
    x = np.empty(n)
    q = 0
    for i in range(i0, i1):
        for j in range(j0, j1):
            idx[q] = (i - r0) * W + (j - c0)
            x[q] = X[i, j]
            q += 1
    s_d = sums.copy()
    s_dd = products.copy()
    s_x = 0.0
    s_xx = 0.0
    s_dx = np.zeros(k)
    for q in range(n):
        v = x[q]
        s_x += v
        s_xx += v * v
        p = idx[q]
        for a in range(k):
            s_dx[a] += P[p, a] * v
    m = float(n)
    r2 = 0.0
    for rnd in range(2):
        # centred normal equations from the sums, solved by eigen-decomposition
        xm = s_x / m
        am = s_d / m
        G = s_dd - m * np.outer(am, am)
        bv = s_dx - m * am * xm
        total = s_xx - m * xm * xm
        w, V = np.linalg.eigh(G)
        proj = V.T @ bv
        explained = 0.0
        coef = np.zeros(k)
        for a in range(k):
            if w[a] > COLLINEAR_CUT * max(w[k - 1], 1e-300):
                explained += proj[a] * proj[a] / w[a]
                for c in range(k):
                    coef[c] += V[c, a] * proj[a] / w[a]
        if total <= flat_variance * m:
            return 0.0
        r2 = min(max(explained / total, 0.0), 1.0)
        if rnd == 1:
            break
        # the surround's pixels of the largest residuals left out (ties in pixel order)
        offset = xm
        for a in range(k):
            offset -= coef[a] * am[a]
        at = np.empty(n, np.int64)                     # the surround's seen pixels
        worst = np.empty(n)                            # and their |residual|
        ns = 0
        for q in range(n):
            p = idx[q]
            if P[p, 0] == 0:
                e = x[q] - offset
                for a in range(k):
                    e -= coef[a] * P[p, a]
                at[ns] = q
                worst[ns] = abs(e)
                ns += 1
        dropped = int(trim * ns)
        if dropped == 0:
            break
        # the `dropped` largest, first come first among equals: those above the dropped-th
        # largest value, then those equal to it in pixel order
        level = np.partition(worst[:ns], ns - dropped)[ns - dropped]
        left = dropped
        for t in range(ns):
            if worst[t] > level:
                worst[t] = -1.0
                left -= 1
        for t in range(ns):
            if left == 0:
                break
            if worst[t] == level:
                worst[t] = -1.0
                left -= 1
        for t in range(ns):
            if worst[t] == -1.0:
                q = at[t]
                p = idx[q]
                v = x[q]
                s_x -= v
                s_xx -= v * v
                for a in range(k):
                    s_d[a] -= P[p, a]
                    s_dx[a] -= P[p, a] * v
                    for c in range(k):
                        s_dd[a, c] -= P[p, a] * P[p, c]
        m -= dropped
        if m <= 0:
            return 0.0
    return r2


# --- the background's contrast distribution (false-alarm budget) ------------------------------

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
    """A search tile's distribution of one class's contrast Delta = mu_in - mu_out over its
    window centres (`atr_ros.core.contrast_search.tile_backgrounds`): the significance of a contrast is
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
