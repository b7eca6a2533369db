"""Outline evidence: how well a silhouette's outline lies along the edges of the image, whatever
their polarity.

The region statistic (`atr_ros.core.contrast`) asks whether the window's inside stands out of
its surround. Where the surround is not one background (a target on a runway stripe, across the
stripe's edge, beside a tree) the inside and the surround overlap in brightness and the region
fit stays low, although the target's outline is still in the image: its edge turns from bright
to dark and back as the background changes under it. The outline match reads those edges by
their direction only (Steger's polarity-free shape matching, in doubled angles):

    E = sum_i b_i cos(2 (theta_i - phi(x + p_i))) w(x + p_i) / sum_i b_i,

p_i the outline's pixels (b_i: the silhouette's own gradient magnitude there, theta_i its
direction), phi and w the image's gradient direction and weight |g|^2 / (|g|^2 + eps^2), eps a
multiple of the frame's median gradient (so E is invariant to the image's gain and offset, and
weak texture counts little). E is 1 where every outline pixel lies on an edge of the same
direction, bright-to-dark or dark-to-bright alike, ~0 on flat or random texture, and low on a
straight edge or stripe, which follows only a part of a closed outline's directions.

Doubled angles make E linear in the image's field (w cos 2phi, w sin 2phi): the match at every
window centre is two correlations with the template's field. The search runs at half
resolution (2 x 2 block means of the image and of the silhouettes): a target's outline keeps its
shape there, and the correlations cost a quarter. Each tile's field is transformed once, every
class's templates of the tile are one batched inverse FFT. numpy / scipy, numba for the loops
over the maps: no ROS here.
"""
from __future__ import annotations

import numba
import numpy as np
import scipy.fft as sfft
from scipy import ndimage

from atr_ros.core import contrast

#: Gaussian scale (half-resolution pixels) of the gradients, the image's and the silhouettes'
#: alike (the 2 x 2 block mean has smoothed both already).
OUTLINE_SIGMA = 0.5
#: An image edge counts half when its gradient is this multiple of the frame's median gradient
#: (the weight |g|^2 / (|g|^2 + eps^2)): texture as strong as the ground's typical gradient
#: counts a fifth, a target's outline several times stronger counts nearly fully.
EDGE_SCALE = 2.0
#: The weight's scale never below one grey level (of 255) per pixel: a flat synthetic ground has
#: a median gradient of 0, where rounding noise would otherwise count as an edge.
MIN_EDGE = 1.0 / 255.0
#: Silhouette gradients under this share of their largest are not part of the outline (the
#: Gaussian's tails, kept out of the kernel).
OUTLINE_CUT = 0.05


def half(F: np.ndarray) -> np.ndarray:
    """The 2 x 2 block means of F over its last two axes, float32 (rows and columns padded with
    zeros to even counts): element (u, v) stands for the full-resolution pixels (2u..2u+1,
    2v..2v+1)."""
    F = np.asarray(F, np.float32)
    H, W = F.shape[-2:]
    if H % 2 or W % 2:
        P = np.zeros(F.shape[:-2] + (H + H % 2, W + W % 2), np.float32)
        P[..., :H, :W] = F
        F = P
    return (F[..., 0::2, 0::2] + F[..., 1::2, 0::2] + F[..., 0::2, 1::2] + F[..., 1::2, 1::2]) * np.float32(0.25)


def _gradients(X: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """(d/drow, d/dcol) over the last two axes of X smoothed there by a Gaussian of `sigma`
    pixels (central differences of the smoothed image; 0 on the outermost rows and columns),
    float32."""
    X = np.asarray(X, np.float32)
    G = ndimage.gaussian_filter(X, (0.0,) * (X.ndim - 2) + (sigma, sigma), mode="nearest", truncate=3.0)
    gy = np.zeros_like(G)
    gx = np.zeros_like(G)
    np.subtract(G[..., 2:, :], G[..., :-2, :], out=gy[..., 1:-1, :])
    np.subtract(G[..., :, 2:], G[..., :, :-2], out=gx[..., :, 1:-1])
    gy *= np.float32(0.5)
    gx *= np.float32(0.5)
    return gy, gx


def orientation_field(X: np.ndarray, sigma: float = OUTLINE_SIGMA, edge_scale: float = EDGE_SCALE):
    """(C, S) = w (cos 2phi, sin 2phi) of X's gradients, float32 like X's shape: phi the gradient
    direction, w = |g|^2 / (|g|^2 + eps^2) with eps = edge_scale x the median gradient magnitude
    (at least MIN_EDGE). 0 where X is flat."""
    gy, gx = _gradients(X, sigma)
    m2 = gx * gx + gy * gy
    sample = m2.ravel()
    eps = max(edge_scale * float(np.sqrt(np.partition(sample, sample.size // 2)[sample.size // 2])), MIN_EDGE)
    inv = np.float32(1.0) / (m2 + np.float32(eps * eps))    # w cos 2phi = (gx^2 - gy^2) / (|g|^2 + eps^2)
    return (gx * gx - gy * gy) * inv, (2.0 * gx * gy) * inv


def outline_kernels(masks: np.ndarray, sigma: float = OUTLINE_SIGMA) -> np.ndarray:
    """(A, 2, J, K) float64: the outline fields of A silhouette masks (A x J x K, values in
    [0, 1], already padded with room for the gradient's reach), b (cos 2theta, sin 2theta) /
    sum b, b a mask's smoothed gradient magnitude (under OUTLINE_CUT of its largest: 0)."""
    gy, gx = _gradients(masks, sigma)
    gx, gy = gx.astype(np.float64), gy.astype(np.float64)
    b = np.sqrt(gx * gx + gy * gy)
    top = b.max(axis=(1, 2), keepdims=True)
    keep = (b >= OUTLINE_CUT * top) & (b > 0)
    total = np.where(keep, b, 0.0).sum(axis=(1, 2), keepdims=True)
    scale = np.zeros_like(b)
    np.divide(1.0, b * total, out=scale, where=keep)        # b cos 2theta = (gx^2 - gy^2) / b
    return np.stack([(gx * gx - gy * gy) * scale, 2.0 * gx * gy * scale], axis=1)


#: Half-resolution pixels the silhouettes' gradients reach past their boxes.
KERNEL_PAD = 2
#: A strong edge: weight w at least this (a gradient twice eps, four times the frame's median).
STRONG_EDGE = 0.8
#: A tile is searched when its crop holds at least this many strong-edge pixels (half
#: resolution; the outline of the smallest target searched, 8 pixels across, has about 12):
#: on ground of one texture, a sensor's noise alone makes none (its gradients reach four times
#: their median once in some 10^5 pixels), and a target there stands out of its surround as a
#: region, which the region search finds.
MIN_STRONG_EDGES = 8


class OutlineKernels:
    """The half-resolution outline kernels of one class's templates (full-resolution masks and
    their window centres), each on a (2h + 1) x (2h + 1) canvas whose centre is the window
    centre's block, with their spectra per FFT shape, made on first use. `reach`: full-resolution
    pixels any silhouette reaches from its window centre."""

    def __init__(self, masks, centres, sigma: float = OUTLINE_SIGMA):
        self.masks = [np.asarray(m, np.float32) for m in masks]
        self.centres = np.array(centres, np.int64).reshape(-1, 2)
        self.sigma = float(sigma)
        J = np.array([m.shape for m in self.masks], np.int64).reshape(-1, 2)
        c = self.centres
        self.reach = int(max(c.max(), (J - 1 - c).max())) if len(self.masks) else 0
        self._canvases: dict = {}
        self._spectra: dict = {}
        self._sectors: dict = {}

    def canvas(self, h: int) -> np.ndarray:
        """(A, 2, 2h + 1, 2h + 1) float32 kernels (h at least half_reach(reach)): block (i, j)
        stands for the full-resolution offsets 2 (i - h) .. 2 (i - h) + 1 (rows) and likewise
        (columns) from the window centre, as `half` blocks the field."""
        hit = self._canvases.get(h)
        if hit is None:
            n = 2 * h + 1
            full = np.zeros((len(self.masks), 2 * n, 2 * n), np.float32)     # window centres at (2h, 2h)
            for a, (mask, (cr, cc)) in enumerate(zip(self.masks, self.centres)):
                J, K = mask.shape
                full[a, 2 * h - cr:2 * h - cr + J, 2 * h - cc:2 * h - cc + K] = mask
            hit = self._canvases[h] = outline_kernels(half(full), self.sigma).astype(np.float32)
        return hit

    def spectra(self, h: int, shape: tuple[int, int]) -> np.ndarray:
        """conj(rfft2) of `canvas(h)` at `shape`: (A, 2, shape[0], shape[1] // 2 + 1) complex64."""
        key = (h, shape)
        hit = self._spectra.get(key)
        if hit is None:
            hit = self._spectra[key] = np.conj(sfft.rfft2(self.canvas(h), shape)).astype(np.complex64)
        return hit

    def sectors(self, h: int) -> tuple[np.ndarray, np.ndarray]:
        """Each kernel's outline cut into OUTLINE_SECTORS angular sectors about its own centroid
        (of the outline's weight b): (A, 2h + 1, 2h + 1) int64 sector labels, -1 off the outline,
        and (A, OUTLINE_SECTORS) each sector's share of the outline's weight."""
        hit = self._sectors.get(h)
        if hit is None:
            k = self.canvas(h).astype(np.float64)
            w = np.hypot(k[:, 0], k[:, 1])                       # b / sum b: each kernel's sums to 1
            n = 2 * h + 1
            I, J = np.mgrid[0:n, 0:n]
            total = np.maximum(w.sum(axis=(1, 2)), 1e-12)
            ci = (w * I).sum(axis=(1, 2)) / total
            cj = (w * J).sum(axis=(1, 2)) / total
            angle = np.arctan2(I[None] - ci[:, None, None], J[None] - cj[:, None, None])
            labels = ((angle + np.pi) * (OUTLINE_SECTORS / (2 * np.pi))).astype(np.int64) % OUTLINE_SECTORS
            labels = np.where(w > 0, labels, -1)
            share = np.stack([np.where(labels == s, w, 0.0).sum(axis=(1, 2)) for s in range(OUTLINE_SECTORS)], axis=1)
            hit = self._sectors[h] = (labels, share)
        return hit


def half_reach(reach: int) -> int:
    """Half-resolution canvas half-side h for silhouettes reaching `reach` full-resolution pixels
    from their window centre, with room for their gradients."""
    return (int(reach) + 1) // 2 + KERNEL_PAD


class OutlineField:
    """A frame's orientation field at half resolution (`orientation_field` of `half(X)`), and the
    spectra of its tiles' crops, made on first use and shared by every class searched there.
    `reach`: full-resolution pixels any silhouette of the frame reaches from its window centre."""

    def __init__(self, X: np.ndarray, reach: int, sigma: float = OUTLINE_SIGMA, edge_scale: float = EDGE_SCALE):
        C, S = orientation_field(half(X), sigma, edge_scale)
        self.shape = X.shape
        self.field = np.stack([C, S])
        self.h = half_reach(reach)
        self._strong = contrast.integral((C * C + S * S) >= np.float32(STRONG_EDGE * STRONG_EDGE))
        self._spectra: dict = {}

    def strong_edges(self, rect) -> int:
        """Strong-edge pixels (w >= STRONG_EDGE) of the field around rect's grid, as far as its
        kernels reach."""
        u0, u1, v0, v1 = self.grid(rect)
        H, W = self.field.shape[1:]
        a0, a1 = min(max(u0 - self.h, 0), H), min(max(u1 + self.h, 0), H)
        b0, b1 = min(max(v0 - self.h, 0), W), min(max(v1 + self.h, 0), W)
        I = self._strong
        return int(I[a1, b1] - I[a0, b1] - I[a1, b0] + I[a0, b0])

    @staticmethod
    def grid(rect) -> tuple[int, int, int, int]:
        """Half-resolution window centres (u0, u1, v0, v1) of the full-resolution rect (row0,
        row1, col0, col1): centre (u, v) is pixel (2u, 2v), the even rows and columns in rect."""
        r0, r1, c0, c1 = rect
        return (r0 + 1) // 2, (r1 + 1) // 2, (c0 + 1) // 2, (c1 + 1) // 2

    def spectra(self, rect):
        """(the rfft2 (2, shape[0], shape[1] // 2 + 1) of the field around rect's grid, reaching h
        further each side, zero beyond the frame; the FFT shape)."""
        hit = self._spectra.get(rect)
        if hit is None:
            u0, u1, v0, v1 = self.grid(rect)
            h = self.h
            a0, a1, b0, b1 = u0 - h, u1 + h, v0 - h, v1 + h
            crop = np.zeros((2, a1 - a0, b1 - b0), np.float32)
            H, W = self.field.shape[1:]
            s0, s1, t0, t1 = max(a0, 0), min(a1, H), max(b0, 0), min(b1, W)
            if s1 > s0 and t1 > t0:
                crop[:, s0 - a0:s1 - a0, t0 - b0:t1 - b0] = self.field[:, s0:s1, t0:t1]
            # no wrap-around: a centre's kernel reaches at most the crop's last element
            shape = (sfft.next_fast_len(crop.shape[1], real=True), sfft.next_fast_len(crop.shape[2], real=True))
            hit = self._spectra[rect] = (sfft.rfft2(crop, shape), shape)
        return hit


def outline_map(field: OutlineField, kernels: OutlineKernels, rect):
    """The best outline match E over a class's templates at the half-resolution window centres of
    rect (`OutlineField.grid`), and which template gives it: (h x w float32, h x w int64); pixels
    beyond the frame carry no edge."""
    u0, u1, v0, v1 = field.grid(rect)
    spectrum, shape = field.spectra(rect)
    ks = kernels.spectra(field.h, shape)
    # circular cross-correlation out[y, x] = sum_ij k[i, j] crop[y + i, x + j]: every kernel's
    # window centre is its canvas' (h, h), the crop's first centre is its (h, h)
    out = sfft.irfft2(_products(ks, spectrum), shape)
    return _best_of(out, u1 - u0, v1 - v0)


@numba.njit(cache=True, nogil=True)
def _products(ks, spectrum):
    """ks[:, 0] spectrum[0] + ks[:, 1] spectrum[1], one pass."""
    A, _, M, N = ks.shape
    out = np.empty((A, M, N), np.complex64)
    for a in range(A):
        for i in range(M):
            for j in range(N):
                out[a, i, j] = ks[a, 0, i, j] * spectrum[0, i, j] + ks[a, 1, i, j] * spectrum[1, i, j]
    return out


@numba.njit(cache=True, nogil=True)
def _best_of(out, h, w):
    """The largest of out[:, :h, :w] over its first axis and where (first wins ties)."""
    best = np.empty((h, w), np.float32)
    which = np.zeros((h, w), np.int64)
    for i in range(h):
        for j in range(w):
            best[i, j] = out[0, i, j]
    for a in range(1, out.shape[0]):
        for i in range(h):
            for j in range(w):
                v = out[a, i, j]
                if v > best[i, j]:
                    best[i, j] = v
                    which[i, j] = a
    return best, which


def outline_at(field: OutlineField, kernels: OutlineKernels, a: int, u: int, v: int) -> float:
    """E of template a at the half-resolution window centre (u, v), summed directly (the
    reference of `outline_map`)."""
    k = kernels.canvas(field.h)[a].astype(np.float64)
    h = field.h
    H, W = field.field.shape[1:]
    total = 0.0
    for i in range(2 * h + 1):
        r = u - h + i
        if not 0 <= r < H:
            continue
        for j in range(2 * h + 1):
            c = v - h + j
            if 0 <= c < W:
                total += k[0, i, j] * field.field[0, r, c] + k[1, i, j] * field.field[1, r, c]
    return total


def outline_near(field: OutlineField, kernels: OutlineKernels, u: int, v: int, reach: int = 1) -> np.ndarray:
    """E of every template at the half-resolution window centres within `reach` of (u, v), summed
    directly: (A, 2 reach + 1, 2 reach + 1) float64, element [a, i, j] at (u - reach + i,
    v - reach + j) (`outline_at` of each)."""
    n = 2 * field.h + 1
    crop = _field_around(field, u, v, field.h + reach)
    windows = np.lib.stride_tricks.sliding_window_view(crop, (n, n), axis=(1, 2))     # (2, d, d, n, n)
    return np.einsum("acij,cxyij->axy", kernels.canvas(field.h).astype(np.float64), windows, optimize=True)


def _field_around(field: OutlineField, u: int, v: int, half: int) -> np.ndarray:
    """The field's (2, 2 half + 1, 2 half + 1) float64 square centred at (u, v), zero beyond the
    frame."""
    n = 2 * half + 1
    H, W = field.field.shape[1:]
    crop = np.zeros((2, n, n))
    a0, b0 = u - half, v - half
    s0, s1, t0, t1 = max(a0, 0), min(a0 + n, H), max(b0, 0), min(b0 + n, W)
    if s1 > s0 and t1 > t0:
        crop[:, s0 - a0:s1 - a0, t0 - b0:t1 - b0] = field.field[:, s0:s1, t0:t1]
    return crop


#: Angular sectors of a silhouette's outline that `outline_enclosure` judges one by one.
OUTLINE_SECTORS = 6
#: A sector holding less of the outline's weight than this is not judged (a thin silhouette's
#: tips).
SECTOR_MIN_SHARE = 0.02


def outline_enclosure(field: OutlineField, kernels: OutlineKernels, a: int, u: int, v: int) -> float:
    """The least outline match of template a's outline sectors (`OutlineKernels.sectors`) at the
    half-resolution window centre (u, v): each sector's share of its outline lying along image
    edges of its direction, as E is for the whole. A closed outline in the image has every
    sector on edges; the square end of a runway key or a stripe, which matches three sides of a
    box (E about 0.75), leaves the fourth side's sectors near 0."""
    k = kernels.canvas(field.h)[a].astype(np.float64)
    labels, share = kernels.sectors(field.h)
    labels, share = labels[a], share[a]
    crop = _field_around(field, u, v, field.h)
    contrib = k[0] * crop[0] + k[1] * crop[1]
    judged = np.flatnonzero(share >= SECTOR_MIN_SHARE)
    if not len(judged):
        return float(contrib.sum())
    per = np.bincount(labels[labels >= 0], weights=contrib[labels >= 0], minlength=len(share))
    return float(np.min(per[judged] / share[judged]))


@numba.njit(cache=True, nogil=True)
def local_peaks(best, floor, radius):
    """(rows, cols) of the elements of `best` at or above `floor` that no element within
    `radius` (a square) exceeds, and that are the first (raster order) of equal ones there."""
    H, W = best.shape
    rows = []
    cols = []
    for i in range(H):
        for j in range(W):
            v = best[i, j]
            if not v >= floor:
                continue
            peak = True
            for y in range(max(i - radius, 0), min(i + radius + 1, H)):
                for x in range(max(j - radius, 0), min(j + radius + 1, W)):
                    o = best[y, x]
                    if o > v or (o == v and (y < i or (y == i and x < j))):
                        peak = False
                        break
                if not peak:
                    break
            if peak:
                rows.append(i)
                cols.append(j)
    return np.array(rows, np.int64), np.array(cols, np.int64)
