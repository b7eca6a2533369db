"""Where the contrast statistic's first stage (S1, eq. 3.2's role) lies in one frame.

S1 of a class is every window centre whose best template has z1 >= t1 and a contrast at least
`SIGNIFICANCE_FLOOR` spreads above the image's background (`contrast.Background`; below that a
candidate's score is under a tenth of its dual statistic and it can never be declared). A window
centre is searched with the templates of the search tile that holds it; tiles that share a range
band share one screen in the fast mode. The background a centre is judged against is its tile's
and its neighbourhood's (`BackgroundMap`).

- exhaustive (the reference): z1 of every template of the tile at every window centre of the
  tile, by frequency-domain correlation (one inverse FFT per template per tile), honest at the
  frame's borders (`contrast.dense_correlation`).
- fast: per class and band, one correlation with a proxy template, the intersection of the
  class's silhouettes over its azimuths (the pixels every azimuth covers: a disk for a box or a
  truck, the silhouette itself for a sphere), over the band's crop, at every other window
  centre in each direction (the grid the background is measured on; four quarter-size phase
  correlations summed in one inverse FFT, `proxy_grid_sums`, the crop's phase spectra shared by
  every class of the band). A target of any azimuth fills the proxy as it fills its own
  silhouette, so its proxy contrast is about its own. On that grid the centres whose proxy
  contrast reaches `SCREEN_SIGNIFICANCE` (below the floor, for slack) and whose proxy
  correlation reaches t1 - `SCREEN_FIT_SLACK` are kept where they peak; the full-resolution
  centres around those peaks pass the same screen one by one (the sums inside the proxy from
  the frame's row-wise cumulative sums, `proxy_at`) and are evaluated exactly,
  every template of their tile at once (the sums inside the silhouettes from the frame's
  row-wise cumulative sums, two reads per run of a silhouette's row; the rest for the whole
  band). The seeds on the every-other-centre grid are evaluated first and the others only
  next to a grid seed that nearly fits (`GRID_FIT_SLACK`).
  Unlike the thesis statistic's screen (`atr_ros.core.search`), this is not a bound: no bound
  on a normalised correlation over unknown azimuths survives sensor noise (the positive part of
  the noise over the union of azimuths outweighs any contrast). The screen's slack is measured
  instead: on the tuning seeds the fast mode declares what the exhaustive one declares
  (test/test_detect_modes_sim.py).

Both modes evaluate z1 and the contrast from the same window sums (integral images of the whole
frame), so a centre both evaluate has the same values to float rounding.

numpy / scipy, numba for the loops over window centres: no ROS here.
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass, field
from functools import cached_property

import numba
import numpy as np
import scipy.fft as sfft

from atr_ros.core import contrast, outline, search
from atr_ros.core.search import PreparedClass
from atr_ros.core.types import CANDIDATE_DTYPE

#: A centre's contrast must reach this many background spreads to be in S1.
SIGNIFICANCE_FLOOR = 3.0
#: The fast screen keeps centres whose proxy contrast reaches this many spreads (a box's proxy,
#: the disk all its azimuths cover, sees some of the box in its surround: its contrast a little
#: under the template's). No candidate under about 7 spreads can be declared within the default
#: false-alarm budget; on the suite's tuning seeds 1.5, 2.0, 2.5 and 3.0 sweep the same Pd and
#: ROC areas to two and three decimals, and 2.5 against 2.0 takes a tenth off a nadir frame's
#: first stage (fewer centres evaluated exactly); half a spread of slack stays.
SCREEN_SIGNIFICANCE = 2.5
#: ... and whose proxy correlation reaches t1 less this (the proxy, smaller than a box's or a
#: truck's silhouette, fits a little worse than the best template does, and it has no top region
#: where the template's two-region fit gains from one). On the suite's tuning seeds 0.10-0.25
#: sweep the same Pd; below 0.2 a sphere half under a tree is lost (test/test_fusion_sim.py).
SCREEN_FIT_SLACK = 0.2
#: Local maxima of the proxy's screened correlation over (2 r + 1)^2 neighbourhoods of the
#: every-other-centre grid seed the exact evaluation, with the grid points within PEAK_REACH of
#: them.
PEAK_RADIUS = 2
PEAK_REACH = 1
#: Full-resolution centres within this many pixels of a kept grid point are screened one by one.
GRID_REACH = 1
#: The exact evaluation takes the seeds on the every-other-centre grid first, then the others
#: next to (within GRID_REACH of) a grid seed whose best z1 reaches t1 less this: z1
#: moves little over a pixel (the suite's nadir and oblique tuning frames and swarm3's: of the
#: off-grid centres with z1 >= t1, 99.99 % lie within 0.1 of their best grid neighbour, 99 %
#: within 0.03).
#: It evaluates about half of the seeds.
GRID_FIT_SLACK = 0.1
#: A class with at most this many templates evaluates all of them at every seed; one with more,
#: each azimuth run's templates at that run's seeds.
ALL_TEMPLATES_UP_TO = 12


@dataclass
class TileClass:
    """One class's templates prepared for one tile: the tile's rectangle in frame pixels and the
    PreparedClass of its templates."""

    rect: tuple[int, int, int, int]      # row0, row1, col0, col1 (window centres searched)
    prep: PreparedClass


@dataclass
class S1:
    """Window centres of S1 for one class and polarity (frame pixels), with each one's tile (index
    into the band's TileClass list), best template, z1 and contrast Delta (signed)."""

    rows: np.ndarray
    cols: np.ndarray
    tile: np.ndarray
    template: np.ndarray
    z1: np.ndarray
    delta: np.ndarray

    @classmethod
    def empty(cls) -> "S1":
        z = np.zeros(0, np.int64)
        return cls(z, z, z, z, np.zeros(0, np.float32), np.zeros(0))

    @classmethod
    def concat(cls, parts: list["S1"]) -> "S1":
        parts = [p for p in parts if len(p.rows)]
        if not parts:
            return cls.empty()
        return cls(*(np.concatenate([getattr(p, f) for p in parts])
                     for f in ("rows", "cols", "tile", "template", "z1", "delta")))


class FrameImage:
    """The whole frame as the contrast search sees it: X, its integral images (window sums in
    O(1), honest at the borders: pixels beyond the frame count as missing) and X zero-padded by
    `pad` for gathering windows of any template. The integral images are padded too, so the
    window sums over a whole rectangle of centres are four slices."""

    def __init__(self, X: np.ndarray, pad: int):
        self.X = X
        self.shape = X.shape
        self.pad = int(pad)
        self.padded = np.pad(X, self.pad)
        self._padded_integrals = None
        self._row_sums = None
        self._spectra: dict = {}
        self.tile_index: dict = {}          # a band's tiles -> each centre's tile (_tile_index)

    def crop(self, r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
        M, N = self.shape
        return self.X[max(r0, 0):min(r1, M), max(c0, 0):min(c1, N)]

    def row_sums(self) -> np.ndarray:
        """The zero-padded frame's cumulative sums along its rows, float64, with a zero first
        column: the sum of padded[i, a:b] is C[i, b] - C[i, a]."""
        if self._row_sums is None:
            self._row_sums = _row_sums(self.padded)
        return self._row_sums

    def padded_integrals(self):
        """The integral images (`contrast.integral`) of the zero-padded frame and of its square."""
        if self._padded_integrals is None:
            self._padded_integrals = _integrals(self.padded)
        return self._padded_integrals

    def phase_spectra(self, crop: np.ndarray, origin: tuple[int, int], shape: tuple[int, int]) -> list:
        """rfft2 at an FFT size of the four phases crop[p::2, q::2] (p, q in 0, 1; in that order)
        of a crop of the frame (at `origin`), kept for the frame: the classes of a band share
        them."""
        key = (origin, crop.shape, shape)
        hit = self._spectra.get(key)
        if hit is None:
            hit = [sfft.rfft2(crop[p::2, q::2], s=shape) for p in (0, 1) for q in (0, 1)]
            self._spectra[key] = hit
        return hit


#: Rows whose running sums `_integrals` and `_row_sums` advance side by side: independent
#: additions the processor overlaps, where one row at a time waits on each previous sum.
_ROW_BLOCK = 8


@numba.njit(cache=True, nogil=True)
def _integrals(X):
    """contrast.integral of X and of X^2 (float64) in one compiled pass each way, with the same
    additions in the same order (the same values to the last bit): down the columns, then along
    the rows."""
    M, N = X.shape
    s = np.empty((M + 1, N + 1))
    q = np.empty((M + 1, N + 1))
    s[0, :] = 0.0
    q[0, :] = 0.0
    for i in range(M):
        s[i + 1, 0] = 0.0
        q[i + 1, 0] = 0.0
        for j in range(N):
            v = np.float64(X[i, j])
            s[i + 1, j + 1] = s[i, j + 1] + v
            q[i + 1, j + 1] = q[i, j + 1] + v * v
    for i0 in range(1, M + 1, _ROW_BLOCK):
        i1 = min(i0 + _ROW_BLOCK, M + 1)
        for j in range(1, N + 1):
            for i in range(i0, i1):
                s[i, j] += s[i, j - 1]
                q[i, j] += q[i, j - 1]
    return s, q


@numba.njit(cache=True, nogil=True)
def _row_sums(X):
    """Cumulative sums of X along its rows in float64 (numpy's cumsum, value for value), with a
    zero first column."""
    M, N = X.shape
    C = np.empty((M, N + 1))
    C[:, 0] = 0.0
    for i0 in range(0, M, _ROW_BLOCK):
        i1 = min(i0 + _ROW_BLOCK, M)
        for j in range(N):
            for i in range(i0, i1):
                C[i, j + 1] = C[i, j] + np.float64(X[i, j])
    return C


def grid_fits(img: FrameImage, mask_shape, anchor, margin: int, inside: float, mask_integral: np.ndarray, rect,
              step: int, s_in: np.ndarray, s_top: np.ndarray | None = None, top_inside: float = 0.0,
              sums_step: int | None = None, screen_fit: float = 0.0):
    """r (evidence-weighted) and Delta of one silhouette (its box `mask_shape`, centre element
    `anchor`, surround ring `margin`, `inside` pixels, its integral image) at every `step`-th
    window centre of rect, from the sums inside it (`s_in`, and `s_top` of its top region of
    `top_inside` pixels: rect's full-resolution grids, or with `sums_step` 1 the step's grid
    itself) and the frame's integral images. Windows past the frame's border count their pixels
    inside it; a silhouette cut by the border is one region. With `screen_fit` > 0 (one region
    only) a centre whose |r| cannot reach it gets r = 0 (`contrast.screened_window_fit`; Delta
    everywhere): a screen that keeps |r| >= screen_fit keeps the same centres with the same
    values."""
    r0, r1, c0, c1 = rect
    nr, nc = -(-(r1 - r0) // step), -(-(c1 - c0) // step)
    I1, I2 = img.padded_integrals()
    two = s_top is not None
    if two and screen_fit > 0:
        raise ValueError("grid_fits screens one-region fits only")
    r, delta = np.empty((nr, nc)), np.empty((nr, nc))
    _grid_fits(I1, I2, img.pad, img.shape[0], img.shape[1], r0, c0, step, step if sums_step is None else sums_step,
               int(mask_shape[0]), int(mask_shape[1]), int(anchor[0]), int(anchor[1]), int(margin), float(inside),
               mask_integral, s_in, s_top if two else s_in, float(top_inside), two, float(screen_fit), r, delta)
    return r, delta


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _span(n, lo, size):
    """Elements of [lo, lo + size) inside [0, n)."""
    return min(max(lo + size, 0), n) - min(max(lo, 0), n)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _mask_inside(Im, M, N, J, K, ar, ac, row, col):
    """The pixels of a J x K mask (centre element (ar, ac), integral image Im) inside an M x N
    frame for the window centred at (row, col): exact, O(1)."""
    lo_r, hi_r = min(max(ar - row, 0), J), min(max(M + ar - row, 0), J)
    lo_c, hi_c = min(max(ac - col, 0), K), min(max(N + ac - col, 0), K)
    return contrast.box_sum(Im, lo_r, max(hi_r, lo_r), lo_c, max(hi_c, lo_c))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _grid_fits(I1, I2, pad, M, N, r0, c0, step, s_step, J, K, ar, ac, m, inside, Im, s_in, s_top, top_inside, two,
               screen_fit, r, delta):
    h, w = J + 2 * m, K + 2 * m
    full = float(h * w)
    for i in range(r.shape[0]):
        row = r0 + i * step
        top = row - (ar + m)
        rows_in = float(_span(M, top, h))
        row_cut = row - ar < 0 or row - ar + J > M
        for j in range(r.shape[1]):
            col = c0 + j * step
            left = col - (ac + m)
            s_w = contrast.box_sum(I1, top + pad, top + h + pad, left + pad, left + w + pad)
            q_w = contrast.box_sum(I2, top + pad, top + h + pad, left + pad, left + w + pad)
            n_w = rows_in * float(_span(N, left, w))
            n_in = inside
            if row_cut or col - ac < 0 or col - ac + K > N:
                n_in = _mask_inside(Im, M, N, J, K, ar, ac, row, col)
            n_top = top_inside if n_in == inside else 0.0
            if screen_fit > 0:
                r[i, j], delta[i, j] = contrast.screened_window_fit(s_in[i * s_step, j * s_step], n_in, s_w, q_w,
                                                                    n_w, full, screen_fit)
                continue
            r[i, j], delta[i, j] = contrast.window_fit(s_in[i * s_step, j * s_step], n_in, s_w, q_w, n_w, full,
                                                       s_top[i * s_step, j * s_step], n_top, two)


# --- exact evaluation --------------------------------------------------------------------------

def _mask_integral(prep: PreparedClass, a: int) -> np.ndarray:
    cache = prep.layout.__dict__.setdefault("_mask_integrals", {})
    hit = cache.get(a)
    if hit is None:
        hit = contrast.integral(prep.masks[a])
        cache[a] = hit
    return hit


def _template_runs(prep: PreparedClass, templates: tuple[int, ...]) -> tuple:
    """The runs along rows (`search.Layout.runs`) of some of a class's templates, and of their top
    regions (None when the class has none), cached on the class's layout by the templates'
    indices."""
    cache = kept_cache(prep.layout, "runs", TEMPLATE_RUNS_KEPT)
    hit = cache.get(templates)
    if hit is None:
        masks, tops = prep.layout.full.runs
        hit = cache[templates] = (_select_runs(masks, templates),
                                  None if tops is None else _select_runs(tops, templates))
    return hit


def kept_cache(layout, name: str, kept: int) -> dict:
    """The class layout's cache `name` (a dict in `layout.derived`), emptied when it holds `kept`
    entries: a held view reuses a few of them frame after frame, while in flight the azimuth
    labels turn a little every frame and the template subsets they pick would pile up without
    end."""
    cache = layout.derived.setdefault(name, {})
    if len(cache) >= kept:
        cache.clear()
    return cache


#: Entries kept per class layout: template subsets' runs, the band tables of subsets of a band's
#: tiles, and the runs' templates in the other tiles. A held view needs up to about 20 subsets'
#: runs and 30 band tables on a layout (swarm3's vehicles: no entry made anew in its held frames
#: with these bounds, some with 24 band tables); every held view's layout keeps its own.
TEMPLATE_RUNS_KEPT = 24
BAND_TABLES_KEPT = 32
RUN_TEMPLATES_KEPT = 16


def _select_runs(runs, templates):
    row, first, stop, bounds = runs
    t = np.asarray(templates, np.int64)
    counts = bounds[t + 1] - bounds[t]
    starts = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    # each template's runs in turn: its first run's index plus the place within its own runs
    at = np.repeat(bounds[t] - starts[:-1], counts) + np.arange(starts[-1])
    return row[at], first[at], stop[at], starts


def _tiles_runs(preps: list[PreparedClass], idx: list[tuple[int, ...]]) -> tuple:
    """The runs along rows (`_template_runs`) of each tile's templates idx[t], all tiles in one
    table: (row, first, stop, bounds), bounds (T, A + 1) giving tile t's template a runs
    bounds[t, a]:bounds[t, a + 1]; the same for the top regions (None where no tile has them; a
    tile without them has none to sum)."""
    out = []
    for which in (0, 1):
        parts = [_template_runs(p, i)[which] for p, i in zip(preps, idx)]
        if all(x is None for x in parts):
            out.append(None)
            continue
        none = np.zeros(0, np.int32)
        parts = [(none, none, none, np.zeros(len(i) + 1, np.int64)) if x is None else x for x, i in zip(parts, idx)]
        offsets = np.cumsum([0] + [len(x[0]) for x in parts[:-1]])
        out.append(tuple(np.concatenate([x[k] for x in parts]) for k in range(3)) +
                   (np.stack([x[3] + o for x, o in zip(parts, offsets)]).astype(np.int64),))
    return tuple(out)


@numba.njit(cache=True, nogil=True)
def _tile_run_sums(C, rows, cols, tile, dr, dc, run_row, run_first, run_stop, bounds, out):
    """The sums of X (C: the zero-padded frame's row-wise cumulative sums, padded by dr, dc) inside
    the silhouettes of each centre p's own tile (their runs along rows: `_tiles_runs`, tile
    tile[p]'s template a the runs bounds[tile[p], a]:bounds[tile[p], a + 1]) into out[p, a]."""
    flat = C.ravel()
    first, stop = _flat_runs(C.shape[1], run_row, run_first, run_stop)
    for p in range(len(rows)):
        base = (rows[p] + dr) * C.shape[1] + cols[p] + dc
        b = bounds[tile[p]]
        for a in range(len(b) - 1):
            out[p, a] = _run_sum(flat, base, first, stop, b[a], b[a + 1])


@numba.njit(cache=True, nogil=True)
def _flat_runs(stride, run_row, run_first, run_stop):
    """Runs along rows as offsets into a row-major array of `stride` columns: one index a read
    instead of a row and a column."""
    return run_row * stride + run_first, run_row * stride + run_stop


@numba.njit(cache=True, nogil=True, inline="always")
def _run_sum(flat, base, first, stop, k0, k1):
    """The sum of X over runs k0:k1 (`_flat_runs` offsets from element `base` of the row-wise
    cumulative sums, raveled)."""
    s = 0.0
    for k in range(k0, k1):
        s += flat[base + stop[k]] - flat[base + first[k]]
    return s


def _statistic_at(img: FrameImage, rows, cols, tile, s_in, s_top, margins, shapes, centres, inside, top_inside,
                  cut_counts):
    """r (evidence-weighted) and Delta at window centres from the sums inside the silhouettes
    ((n, A) s_in, s_top) and the templates' geometry of each centre's tile (`tile`: its row of
    the (T, A) margins, inside and top counts and the (T, A, 2) shapes and centres); the window
    sums from the integral images. `cut_counts(clipped)` gives the silhouettes' pixels inside
    the frame at the centres of index `clipped`, whose windows reach past the frame."""
    n, A = s_in.shape
    M, N = img.shape
    rows, cols = np.asarray(rows, np.int64), np.asarray(cols, np.int64)
    tile = np.asarray(tile, np.int64)
    margins, shapes, centres = (np.ascontiguousarray(x, np.int64) for x in (margins, shapes, centres))
    inside = np.ascontiguousarray(inside, np.float64)
    clipped = np.flatnonzero(_reach_past(rows, cols, tile, margins, shapes, centres, M, N))
    cut = np.full(n, -1, np.int64)
    cut[clipped] = np.arange(len(clipped))
    cut_inside = np.ascontiguousarray(cut_counts(clipped), np.float64) if len(clipped) else np.zeros((0, A))
    two = s_top is not None
    I1, I2 = img.padded_integrals()
    r, delta = np.empty((n, A)), np.empty((n, A))
    _fits_at(I1, I2, img.pad, M, N, rows, cols, tile, margins, shapes, centres, inside,
             np.ascontiguousarray(top_inside, np.float64) if two else inside, s_in, s_top if two else s_in, two,
             cut, cut_inside, r, delta)
    return r, delta


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _reach_past(rows, cols, tile, margins, shapes, centres, M, N):
    """Per centre: whether a window of its tile's templates reaches past the frame."""
    out = np.zeros(len(rows), np.bool_)
    for p in range(len(rows)):
        t = tile[p]
        for a in range(margins.shape[1]):
            m = margins[t, a]
            top, left = rows[p] - (centres[t, a, 0] + m), cols[p] - (centres[t, a, 1] + m)
            if top < 0 or left < 0 or top + shapes[t, a, 0] + 2 * m > M or left + shapes[t, a, 1] + 2 * m > N:
                out[p] = True
                break
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _fits_at(I1, I2, pad, M, N, rows, cols, tile, margins, shapes, centres, inside, top_inside, s_in, s_top, two,
             cut, cut_inside, r, delta):
    for p in range(len(rows)):
        t = tile[p]
        for a in range(r.shape[1]):
            m = margins[t, a]
            h, w = shapes[t, a, 0] + 2 * m, shapes[t, a, 1] + 2 * m
            top, left = rows[p] - (centres[t, a, 0] + m), cols[p] - (centres[t, a, 1] + m)
            s_w, q_w, n_w = _window_sums(I1, I2, pad, M, N, top, left, h, w)
            n_in = inside[t, a]
            n_top = top_inside[t, a]
            if cut[p] >= 0:
                n_in = cut_inside[cut[p], a]
                if n_in < inside[t, a]:
                    n_top = 0.0      # a silhouette cut by the border: one region
            r[p, a], delta[p, a] = contrast.window_fit(s_in[p, a], n_in, s_w, q_w, n_w, float(h * w),
                                                       s_top[p, a], n_top, two)


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _window_sums(I1, I2, pad, M, N, top, left, h, w):
    """The sums of X and X^2 over the h x w window at (top, left) (frame pixels; the integral
    images of the frame padded by `pad`) and its pixels inside the M x N frame."""
    s_w = contrast.box_sum(I1, top + pad, top + h + pad, left + pad, left + w + pad)
    q_w = contrast.box_sum(I2, top + pad, top + h + pad, left + pad, left + w + pad)
    return s_w, q_w, float(_span(M, top, h) * _span(N, left, w))


@numba.njit(cache=True, nogil=True)
def _tile_run_counts(rows, cols, tile, M, N, run_row, run_first, run_stop, bounds):
    """The silhouettes' pixels inside the M x N frame at each centre p, its own tile's runs
    (`_tile_run_sums`)."""
    out = np.zeros((len(rows), bounds.shape[1] - 1), np.int64)
    for p in range(len(rows)):
        b = bounds[tile[p]]
        for a in range(len(b) - 1):
            n = 0
            for k in range(b[a], b[a + 1]):
                if 0 <= rows[p] + run_row[k] < M:
                    n += max(min(cols[p] + run_stop[k], N) - max(cols[p] + run_first[k], 0), 0)
            out[p, a] = n
    return out


def evaluate_at(img: FrameImage, prep: PreparedClass, rows: np.ndarray, cols: np.ndarray,
                templates: tuple[int, ...] | None = None):
    """r (evidence-weighted) and Delta of the class's templates (all, or those indexed by
    `templates`) at window centres (rows, cols): two (n, len) arrays. The sums inside the
    silhouettes come from the zero-padded frame's row-wise cumulative sums and the silhouettes'
    runs along rows, the window sums from the integral images (`evaluate_tiles` of one tile)."""
    return evaluate_tiles(img, [prep], np.zeros(len(rows), np.int64), rows, cols,
                          None if templates is None else [tuple(int(a) for a in templates)])


def evaluate_tiles(img: FrameImage, preps: list[PreparedClass], tile: np.ndarray, rows: np.ndarray,
                   cols: np.ndarray, templates: list[tuple[int, ...]] | None = None):
    """`evaluate_at` at each centre with its own tile's templates (`tile`: index into `preps`,
    the tiles' classes; `templates`: each tile's template indices, all of one length, or every
    template of tiles with as many), the tiles evaluated together: the same values as one
    `evaluate_at` per tile."""
    idx = tuple(tuple(range(p.count)) if templates is None else tuple(templates[t]) for t, p in enumerate(preps))
    return _evaluate_band(img, band_tables(preps, idx), tile, rows, cols)


def _evaluate_band(img: FrameImage, band: "BandTables", tile, rows, cols):
    """`evaluate_tiles` over the tables of its tiles' templates."""
    with_top = band.top_inside.any(axis=1)
    if with_top.any() and not with_top.all():      # tiles with and without top regions: each its own fit
        A = band.margins.shape[1]
        r, delta = np.zeros((len(rows), A)), np.zeros((len(rows), A))
        for top in (False, True):
            sel = np.flatnonzero(with_top[tile] == top)
            if len(sel):
                r[sel], delta[sel] = _evaluate_tiles(img, band, tile[sel], rows[sel], cols[sel], top)
        return r, delta
    return _evaluate_tiles(img, band, tile, rows, cols, bool(with_top.any()))


def evaluate_each(img: FrameImage, prep: PreparedClass, which: np.ndarray, rows: np.ndarray, cols: np.ndarray):
    """r and Delta ((n,) each) of template which[i] of the class at window centre (rows[i],
    cols[i]): `evaluate_tiles` with every template a tile of its own (`solo_tables`)."""
    r, delta = _evaluate_band(img, solo_tables(prep), np.asarray(which, np.int64), rows, cols)
    return r[:, 0], delta[:, 0]


def solo_tables(prep: PreparedClass) -> "BandTables":
    """The BandTables of the class's templates, each as a tile of its own (`evaluate_each`): the
    class's own table of every template (`band_tables`, kept as the band's are) with its rows
    taken as tiles."""
    full = band_tables([prep], (tuple(range(prep.count)),))
    hit = prep.layout.derived.get("solo_tables")
    if hit is not None and hit[0] is full:
        return hit[1]
    A = prep.count

    def solo(runs):
        if runs is None:
            return None
        row, first, stop, bounds = runs
        return row, first, stop, np.stack([bounds[0, :-1], bounds[0, 1:]], axis=1)
    band = BandTables(full.margins.reshape(A, 1), full.shapes.reshape(A, 1, 2), full.centres.reshape(A, 1, 2),
                      full.inside.reshape(A, 1), full.top_inside.reshape(A, 1), runs=tuple(solo(r) for r in full.runs))
    prep.layout.derived["solo_tables"] = (full, band)
    return band


@dataclass(frozen=True)
class BandTables:
    """Some templates of each tile of a band (idx[t] of tile t) as the band's evaluation reads
    them: (T, A) margins, inside and top counts, (T, A, 2) shapes and centres, and their
    silhouettes' and top regions' runs along rows in one table each (`_tiles_runs`)."""

    margins: np.ndarray
    shapes: np.ndarray
    centres: np.ndarray
    inside: np.ndarray
    top_inside: np.ndarray
    runs: tuple


def band_tables(preps: list[PreparedClass], idx: tuple) -> BandTables:
    """The BandTables of templates idx[t] of each tile's class preps[t]. They depend only on the
    tiles' layouts and margins, which a held view keeps frame after frame, so they are kept with
    the first tile's layout (checked by identity: a layout or margins made anew make them anew).
    The entry names the layouts and margins by weak reference: a layout holding itself or the
    other tiles' layouts would make cycles that only the garbage collector frees, long after
    the bank let their views go (it counts objects, not the arrays' bytes)."""
    cache = kept_cache(preps[0].layout, "band_tables", BAND_TABLES_KEPT)
    key = (tuple((id(p.layout), id(p.margins)) for p in preps), idx)
    hit = cache.get(key)
    if hit is not None and all(a() is p.layout and b() is p.margins for (a, b), p in zip(hit[0], preps)):
        return hit[1]
    rows = [list(i) for i in idx]
    band = BandTables(*(np.stack([get(p)[i] for p, i in zip(preps, rows)]) for get in (
        lambda p: p.margins, lambda p: p.shapes, lambda p: p.centres, lambda p: p.inside,
        lambda p: p.layout.full.top_inside)), runs=_tiles_runs(preps, idx))
    cache[key] = (tuple((weakref.ref(p.layout), weakref.ref(p.margins)) for p in preps), band)
    return band


def _evaluate_tiles(img, band: BandTables, tile, rows, cols, has_top: bool):
    n, A = len(rows), band.margins.shape[1]
    s_in = np.empty((n, A), np.float64)
    s_top = np.empty((n, A), np.float64) if has_top else None
    C = img.row_sums()
    rows, cols, tile = (np.asarray(x, np.int64) for x in (rows, cols, tile))
    _tile_run_sums(C, rows, cols, tile, img.pad, img.pad, *band.runs[0], s_in)
    if has_top:
        _tile_run_sums(C, rows, cols, tile, img.pad, img.pad, *band.runs[1], s_top)

    def cut_counts(clipped):
        return _tile_run_counts(rows[clipped], cols[clipped], tile[clipped], img.shape[0], img.shape[1], *band.runs[0])

    return _statistic_at(img, rows, cols, tile, s_in, s_top, band.margins, band.shapes, band.centres, band.inside,
                         band.top_inside, cut_counts)


def dense_tile(img: FrameImage, prep: PreparedClass, rect):
    """r (evidence-weighted) and Delta of every template at every window centre of the tile
    rectangle, by FFT of the tile's crop (wide enough for every window): two (A, h, w) arrays."""
    r0, r1, c0, c1 = rect
    reach = int(max(prep.layout.full.extent)) + int(prep.margins.max()) + 1
    cr0, cc0 = max(r0 - reach, 0), max(c0 - reach, 0)
    crop = np.ascontiguousarray(img.crop(r0 - reach, r1 + reach, c0 - reach, c1 + reach))
    spectra: dict = {}
    A = prep.count
    r_all = np.zeros((A, r1 - r0, c1 - c0))
    d_all = np.zeros_like(r_all)
    for a in range(A):
        mask = prep.masks[a]
        anchor = (int(prep.centres[a, 0]), int(prep.centres[a, 1]))
        shape = contrast.template_fft_shape(crop.shape, mask.shape, anchor)
        if shape not in spectra:
            spectra[shape] = sfft.rfft2(crop, s=shape)
        corr = sfft.irfft2(spectra[shape] * _spectrum(prep, a, shape), s=shape)
        s_in = corr[r0 - cr0:r1 - cr0, c0 - cc0:c1 - cc0]
        s_top = None
        top_pixels = float(prep.layout.full.top_inside[a])
        if top_pixels > 0:
            corr = sfft.irfft2(spectra[shape] * search.anchored_spectrum(_top_mask(prep, a), anchor, shape), s=shape)
            s_top = corr[r0 - cr0:r1 - cr0, c0 - cc0:c1 - cc0]
        r_all[a], d_all[a] = grid_fits(img, mask.shape, anchor, int(prep.margins[a]), float(prep.inside[a]),
                                       _mask_integral(prep, a), rect, 1, s_in, s_top, top_pixels)
    return r_all, d_all


def _top_mask(prep: PreparedClass, a: int) -> np.ndarray:
    """Template a's top region on its own J x K grid (only where the layout's top_inside[a] > 0)."""
    return prep.layout.full.tops[a]


def _sector_map(prep: PreparedClass, a: int) -> np.ndarray:
    """`contrast.sector_map` of a template with its surround ring, cached on the class's layout."""
    m = int(prep.margins[a])
    key = ("sectors", a, m)
    cache = prep.layout.derived
    hit = cache.get(key)
    if hit is None:
        hit = cache[key] = contrast.sector_map(prep.masks[a], tuple(int(v) for v in prep.centres[a]), m)
    return hit


def _spectrum(prep: PreparedClass, a: int, shape):
    cache = prep.layout.__dict__.setdefault("_spectra", {})
    key = (a, shape)
    hit = cache.get(key)
    if hit is None:
        hit = search.anchored_spectrum(prep.masks[a], (int(prep.centres[a, 0]), int(prep.centres[a, 1])), shape)
        if len(cache) > 64:
            cache.clear()
        cache[key] = hit
    return hit


# --- the proxy screen ------------------------------------------------------------------------

@dataclass
class Proxy:
    """The pixels every template of a class covers (window centres aligned), as one template."""

    mask: np.ndarray
    anchor: tuple[int, int]
    margin: int
    spectra: dict = field(default_factory=dict, repr=False)

    @cached_property
    def inside(self) -> float:
        return float(self.mask.sum())

    @cached_property
    def integral(self) -> np.ndarray:
        """The mask's integral image."""
        return contrast.integral(self.mask)

    @cached_property
    def runs(self) -> tuple:
        """The mask's runs along its rows relative to the anchor (`search.row_runs`)."""
        return search.row_runs(self.mask[None], self.anchor)

    def phase_spectra(self, shape: tuple[int, int], anchor: tuple[int, int]) -> list:
        """For `proxy_grid_sums`: the anchored spectra (search.anchored_spectrum) at an FFT size
        of the mask's four phases that meet the crop's phases (p, q) when the mask's centre element
        lies at `anchor` of the crop's even grid (kept: few sizes and anchors recur)."""
        key = (shape, anchor)
        hit = self.spectra.get(key)
        if hit is None:
            hit = []
            for p in (0, 1):
                u0 = (p + anchor[0]) % 2        # the mask rows that land on the crop's rows of phase p
                for q in (0, 1):
                    v0 = (q + anchor[1]) % 2
                    part = self.mask[u0::2, v0::2]
                    at = ((anchor[0] + p - u0) // 2, (anchor[1] + q - v0) // 2)
                    hit.append(search.anchored_spectrum(part, at, shape) if part.size else None)
            self.spectra[key] = hit
        return hit


#: Consecutive azimuths share a proxy while their intersection keeps this share of the largest.
PROXY_OVERLAP = 0.6


def _proxy(full, members, margin: int) -> Proxy:
    ju, ku = full.canvas
    common = (full.matrix[:, members] > 0).all(axis=1).reshape(ju, ku)
    rows, cols = np.nonzero(common)
    r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
    ur, uc = full.anchor
    return Proxy(common[r0:r1, c0:c1].astype(np.float32), (int(ur - r0), int(uc - c0)), margin)


def azimuth_runs(prep: PreparedClass) -> list[list[int]]:
    """The class's azimuths (in order, the period wrapping round) cut into runs whose
    silhouettes' intersection keeps at least PROXY_OVERLAP of the largest of them; azimuths half
    a turn apart go together when every such pair keeps HALF_TURN_OVERLAP (`_half_turn`). Kept on
    the class's layout (they depend on its silhouettes alone)."""
    cache = prep.layout.derived
    key = ("azimuth_runs", PROXY_OVERLAP, HALF_TURN_OVERLAP)
    hit = cache.get(key)
    if hit is None:
        hit = cache[key] = _azimuth_runs(prep.layout.full, prep.count, _half_turn(prep.azimuths))
    return [list(run) for run in hit]


#: A class seen without yaw symmetry (a vehicle: its azimuths span a whole turn) whose outline
#: half a turn round is nearly the same (front and back swapped: swarm3's truck keeps 85-95 % of
#: a silhouette in the pair's intersection, the tank and tractor 57-69 %) has each azimuth
#: paired with that one in its runs: half as many proxies, each as tight as PROXY_OVERLAP says.
HALF_TURN_OVERLAP = 0.85


def _half_turn(azimuths: np.ndarray) -> bool:
    """Whether the azimuths are evenly spaced round a whole turn, an even number of them (so
    azimuth i and i + A/2 lie half a turn apart)."""
    A = len(azimuths)
    if A < 4 or A % 2:
        return False
    step = np.remainder(np.diff(np.concatenate([azimuths, azimuths[:1] + 2 * np.pi])), 2 * np.pi)
    return bool(np.allclose(step, 2 * np.pi / A, atol=1e-6))


def _azimuth_runs(full, A: int, half_turn: bool = False) -> tuple[tuple[int, ...], ...]:
    inside = full.matrix > 0
    groups = [[a] for a in range(A)]
    if half_turn:
        h = A // 2
        pairs = [[a, a + h] for a in range(h)]
        if all(inside[:, g].all(axis=1).sum() >= HALF_TURN_OVERLAP * full.inside[g].max() for g in pairs):
            groups = pairs
    runs, start = [], 0
    while start < len(groups):
        members, stop = list(groups[start]), start + 1
        common = inside[:, members].all(axis=1)
        while stop < len(groups):
            trial = common & inside[:, groups[stop]].all(axis=1)
            if trial.sum() < PROXY_OVERLAP * full.inside[members + groups[stop]].max():
                break
            common, members, stop = trial, members + groups[stop], stop + 1
        runs.append(members)
        start = stop
    if len(runs) > 1:       # the last run may join the first across the wrap of the period
        joined = runs[-1] + runs[0]
        if inside[:, joined].all(axis=1).sum() >= PROXY_OVERLAP * full.inside[joined].max():
            runs = [joined] + runs[1:-1]
    return tuple(tuple(run) for run in runs)


def proxies_of(prep: PreparedClass) -> list[Proxy]:
    """One proxy per azimuth run (`azimuth_runs`): the run's intersection, with the class's
    largest surround ring (module docstring)."""
    margin = int(prep.margins.max())
    return [_proxy(prep.layout.full, run, margin) for run in azimuth_runs(prep)]


def run_templates(prep: PreparedClass, azimuths: np.ndarray, runs: list, period: float, tolerance: float) -> list:
    """Per run (indices into `azimuths`, the central tile's), the templates of `prep` (another
    tile's) whose azimuth lies within `tolerance` of one of the run's azimuths, modulo the
    class's symmetry period (0: every template); kept on the class's layout for the views held
    frame after frame (`kept_cache`)."""
    if period <= 0 or prep.count == 1:
        return [tuple(range(prep.count))] * len(runs)
    key = (np.asarray(prep.azimuths, np.float64).tobytes(), np.asarray(azimuths, np.float64).tobytes(),
           tuple(tuple(run) for run in runs), float(period), float(tolerance))
    cache = kept_cache(prep.layout, "run_templates", RUN_TEMPLATES_KEPT)
    hit = cache.get(key)
    if hit is None:
        diff = np.abs(np.remainder(prep.azimuths[:, None] - azimuths[None, :] + period / 2, period) - period / 2)
        near = diff <= tolerance
        hit = cache[key] = [tuple(int(a) for a in np.flatnonzero(near[:, run].any(axis=1))) for run in runs]
    return list(hit)


def proxy_grid_sums(img: FrameImage, proxy: Proxy, rect) -> np.ndarray:
    """The sum of X inside the proxy at every other window centre of rect in each direction
    (frame pixels; grid point (i, j) is centre (r0 + 2 i, c0 + 2 j)), by FFT of rect's crop
    widened by the frame's pad. Those centres see the crop's rows and columns of each phase (even,
    odd) through the mask's rows and columns of one phase, so the four phase pairs' correlations,
    summed, are the sums there: one inverse FFT a quarter of the frame's size. Every class and
    run of a band correlates the same crop at the same size, so they share its phases' spectra."""
    r0, r1, c0, c1 = rect
    P = img.pad
    cr0, cc0 = max(r0 - P, 0), max(c0 - P, 0)
    crop = np.ascontiguousarray(img.crop(r0 - P, r1 + P, c0 - P, c1 + P))
    # never wraps: a phase's reads past the crop, before or after it, reach at most half the pad
    shape = (sfft.next_fast_len(-(-crop.shape[0] // 2) + -(-P // 2) + 2, real=True),
             sfft.next_fast_len(-(-crop.shape[1] // 2) + -(-P // 2) + 2, real=True))
    anchor = (proxy.anchor[0] - (r0 - cr0), proxy.anchor[1] - (c0 - cc0))
    X, Mk = img.phase_spectra(crop, (cr0, cc0), shape), proxy.phase_spectra(shape, anchor)
    if all(m is not None for m in Mk):
        spec = _four_products(*X, *Mk)
    else:       # a mask one row or column thick has no pixels of the odd phase there
        spec = sum(x * m for x, m in zip(X, Mk) if m is not None)
    return sfft.irfft2(spec, s=shape)[:-(-(r1 - r0) // 2), :-(-(c1 - c0) // 2)]


@numba.njit(cache=True, nogil=True)
def _four_products(x0, x1, x2, x3, m0, m1, m2, m3):
    """x0 m0 + x1 m1 + x2 m2 + x3 m3, element by element, in one pass."""
    out = np.empty_like(x0)
    for i in range(x0.shape[0]):
        for j in range(x0.shape[1]):
            out[i, j] = x0[i, j] * m0[i, j] + x1[i, j] * m1[i, j] + x2[i, j] * m2[i, j] + x3[i, j] * m3[i, j]
    return out


def proxy_grid_statistic(img: FrameImage, proxy: Proxy, rect, screen_fit: float = 0.0):
    """r (evidence-weighted) and Delta of the proxy at every other window centre of rect in
    each direction, from its `proxy_grid_sums`; with `screen_fit` > 0, r only where |r| may
    reach it (elsewhere 0: `grid_fits`)."""
    return grid_fits(img, proxy.mask.shape, proxy.anchor, proxy.margin, proxy.inside, proxy.integral, rect, 2,
                     proxy_grid_sums(img, proxy, rect), sums_step=1, screen_fit=screen_fit)


def proxy_at(img: FrameImage, proxy: Proxy, rect, rows: np.ndarray, cols: np.ndarray, screen_fit: float = 0.0):
    """r (evidence-weighted) and Delta of the proxy at window centres (rows, cols) of rect
    (rect-relative), the sums inside it from the frame's row-wise cumulative sums and its runs,
    the window sums from the integral images (`evaluate_at`'s values); with `screen_fit` > 0, r
    only where |r| may reach it (elsewhere 0: `contrast.screened_window_fit`)."""
    fr, fc = (np.asarray(rows, np.int64) + rect[0]), (np.asarray(cols, np.int64) + rect[2])
    I1, I2 = img.padded_integrals()
    r, delta = np.empty(len(fr)), np.empty(len(fr))
    _proxy_fits_at(img.row_sums(), I1, I2, img.pad, img.shape[0], img.shape[1], fr, fc, *proxy.runs[:3],
                   *proxy.mask.shape, *proxy.anchor, int(proxy.margin), float(proxy.inside), proxy.integral,
                   float(screen_fit), r, delta)
    return r, delta


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _proxy_fits_at(C, I1, I2, pad, M, N, rows, cols, run_row, run_first, run_stop, J, K, ar, ac, m, inside, Im,
                   screen_fit, r, delta):
    """`_tile_run_sums` and `_fits_at` of one template at each centre in one pass (the same
    operations in the same order)."""
    h, w = J + 2 * m, K + 2 * m
    full = float(h * w)
    flat = C.ravel()
    first, stop = _flat_runs(C.shape[1], run_row, run_first, run_stop)
    for p in range(len(rows)):
        row, col = rows[p], cols[p]
        s_in = _run_sum(flat, (row + pad) * C.shape[1] + col + pad, first, stop, 0, len(run_row))
        top, left = row - (ar + m), col - (ac + m)
        s_w, q_w, n_w = _window_sums(I1, I2, pad, M, N, top, left, h, w)
        n_in = inside
        if top < 0 or left < 0 or top + h > M or left + w > N:
            n_in = _mask_inside(Im, M, N, J, K, ar, ac, row, col)
        if screen_fit > 0:
            r[p], delta[p] = contrast.screened_window_fit(s_in, n_in, s_w, q_w, n_w, full, screen_fit)
        else:
            r[p], delta[p] = contrast.window_fit(s_in, n_in, s_w, q_w, n_w, full, 0.0, 0.0, False)


# --- one class over one band -----------------------------------------------------------------

def _best(r, delta, polarity: int):
    """Per centre, the best template's index, z1 and Delta for a polarity (r: (..., A))."""
    z = r if polarity == 0 else -r
    a = np.argmax(z, axis=-1)
    take = np.expand_dims(a, -1)
    return a, np.take_along_axis(z, take, -1)[..., 0], np.take_along_axis(delta, take, -1)[..., 0]


def near_peaks(rows: np.ndarray, cols: np.ndarray, score: np.ndarray, shape) -> tuple[np.ndarray, np.ndarray]:
    """The points of a grid of `shape` within PEAK_REACH of a local maximum of `score` over its
    (2 PEAK_RADIUS + 1)^2 neighbourhood, `score` given at the screened points (rows, cols) only
    (every other point is out). A target's best template peaks within a pixel or two of its
    proxy's peak; the rest of the proxy's blob around it cannot hold the cluster maximum the
    thesis' clustering keeps. Sparse: about 1 % of a frame's grid passes the screen."""
    if not len(rows):
        return rows, cols
    return _near_peaks(np.asarray(rows, np.int64), np.asarray(cols, np.int64), np.asarray(score, np.float64),
                       int(shape[0]), int(shape[1]), PEAK_RADIUS, PEAK_REACH)


@numba.njit(cache=True, nogil=True)
def _near_peaks(rows, cols, score, H, W, R, reach):
    dense = np.full((H + 2 * R, W + 2 * R), -np.inf)
    for k in range(len(rows)):
        dense[rows[k] + R, cols[k] + R] = score[k]
    side = 2 * reach + 1
    pr = np.empty(len(rows) * side * side, np.int64)
    pc = np.empty_like(pr)
    n = 0
    for k in range(len(rows)):
        peak = True
        for dr in range(-R, R + 1):
            for dc in range(-R, R + 1):
                if (dr or dc) and not score[k] >= dense[rows[k] + R + dr, cols[k] + R + dc]:
                    peak = False
        if peak:
            for dr in range(-reach, reach + 1):
                for dc in range(-reach, reach + 1):
                    i, j = rows[k] + dr, cols[k] + dc
                    if 0 <= i < H and 0 <= j < W:      # screened in or not: the best may lie beside
                        pr[n], pc[n] = i, j
                        n += 1
    return pr[:n], pc[:n]


#: The background's spread is measured on the quantile SPREAD_QUANTILE of |Delta - median|,
#: divided by that quantile of |N(0, 1)|: it ignores the largest three quarters of deviations,
#: as a runway's lines or a building's edges make a large share of a tile's windows contrasty
#: without being the ground a target stands out of.
SPREAD_QUANTILE = 0.25
SPREAD_NORMAL = 0.31864


def class_proxy(prep: PreparedClass, run, margin: int) -> Proxy:
    """The proxy of an azimuth run (`_proxy`), kept on the class's layout with its spectra: the
    same view's templates serve frame after frame."""
    key = ("proxy", tuple(run), margin)
    cache = prep.layout.derived
    hit = cache.get(key)
    if hit is None:
        hit = cache[key] = _proxy(prep.layout.full, run, margin)
    return hit


def _grid_sub(tile_rect, rect):
    """A tile's part of rect's every-other-centre grid (grid point (i, j) is centre (2 i, 2 j)
    of rect)."""
    r0, r1, c0, c1 = (v - o for v, o in zip(tile_rect, (rect[0], rect[0], rect[2], rect[2])))
    return np.s_[-(-r0 // 2):-(-r1 // 2), -(-c0 // 2):-(-c1 // 2)]


def _grid_seeds(gi: np.ndarray, gj: np.ndarray, shape) -> tuple[np.ndarray, np.ndarray]:
    """Centres of rect (rect-relative rows, cols, each once, raster order) within GRID_REACH
    pixels of the kept points (gi, gj) of its every-other-centre grid."""
    if not len(gi):
        z = np.zeros(0, np.int64)
        return z, z
    H, W = int(shape[0]), int(shape[1])
    at = np.sort(_near_grid_marks(np.asarray(gi, np.int64), np.asarray(gj, np.int64), H, W, GRID_REACH)[1])
    return np.divmod(at, W)


def _near_grid(gi: np.ndarray, gj: np.ndarray, shape) -> np.ndarray:
    """A boolean map of rect (`shape`) marking the centres within GRID_REACH pixels of the
    points (gi, gj) of its every-other-centre grid."""
    return _near_grid_marks(np.asarray(gi, np.int64), np.asarray(gj, np.int64), int(shape[0]), int(shape[1]),
                            GRID_REACH)[0]


@numba.njit(cache=True, nogil=True)
def _near_grid_marks(gi, gj, H, W, reach):
    """`_near_grid`'s map, and its marked centres as raster indices, each once, unordered."""
    seen = np.zeros((H, W), np.bool_)
    out = np.empty(len(gi) * (2 * reach + 1) ** 2, np.int64)
    n = 0
    for k in range(len(gi)):
        for dr in range(-reach, reach + 1):
            i = min(max(2 * gi[k] + dr, 0), H - 1)
            for dc in range(-reach, reach + 1):
                j = min(max(2 * gj[k] + dc, 0), W - 1)
                if not seen[i, j]:
                    seen[i, j] = True
                    out[n] = i * W + j
                    n += 1
    return seen, out[:n]


def _tile_index(img: FrameImage, tiles: list[TileClass], rect) -> np.ndarray:
    """Which tile each window centre of rect belongs to (rect-relative), kept for the frame:
    the same for every class of the band."""
    key = (tuple(rect), tuple(t.rect for t in tiles))
    index = img.tile_index.get(key)
    if index is None:
        index = np.zeros((rect[1] - rect[0], rect[3] - rect[2]), np.int64)
        for ti, t in enumerate(tiles):
            index[t.rect[0] - rect[0]:t.rect[1] - rect[0], t.rect[2] - rect[2]:t.rect[3] - rect[2]] = ti
        img.tile_index[key] = index
    return index


def _median_and_spread(x: np.ndarray) -> tuple[float, float]:
    """np.median(x) and np.quantile(|x - median|, SPREAD_QUANTILE) / SPREAD_NORMAL, the same
    values (numpy's linear interpolation)."""
    buf = np.array(x, np.float64).ravel()
    return _buffer_median_and_spread(buf, buf.size, SPREAD_QUANTILE, SPREAD_NORMAL)


@numba.njit(cache=True, nogil=True)
def _buffer_median_and_spread(buf, n, q, normal):
    """`_median_and_spread` of buf[:n], which it overwrites: numpy's interpolations of exact
    order statistics (`_order_pair`), to the last bit."""
    m0 = (n - 1) // 2
    a, b = _order_pair(buf, n, m0)
    centre = a if n % 2 else (a + b) / 2
    for i in range(n):
        buf[i] = abs(buf[i] - centre)
    h = q * (n - 1)
    lo = int(h)
    a, b = _order_pair(buf, n, lo)
    t = h - lo
    spread = a + (b - a) * t if t < 0.5 else b - (b - a) * (1 - t)
    return centre, spread / normal


@numba.njit(cache=True, nogil=True)
def _order_pair(a, n, k):
    """The k-th and (k + 1)-th smallest of a[:n] (the k-th twice where k + 1 = n), a unchanged:
    the values counted into about n / 2 buckets of equal width between their extremes (bucket
    order is value order), then only the bucket holding the k-th is selected in (a tile's
    median and spread 3-4x faster here than a selection over all n)."""
    lo = a[0]
    hi = a[0]
    for i in range(1, n):
        lo = min(lo, a[i])
        hi = max(hi, a[i])
    if not hi > lo:
        return lo, lo
    nb = max(n // 2, 1)
    scale = (nb - 1) / (hi - lo)
    counts = np.zeros(nb + 1, np.int64)
    lowest = np.full(nb + 1, np.inf)
    for i in range(n):
        j = _bucket(a[i], lo, scale, nb)
        counts[j] += 1
        lowest[j] = min(lowest[j], a[i])
    before = 0
    j = 0
    while before + counts[j] <= k:
        before += counts[j]
        j += 1
    m = counts[j]
    sub = np.empty(m)
    c = 0
    for i in range(n):
        if _bucket(a[i], lo, scale, nb) == j:
            sub[c] = a[i]
            c += 1
    r = k - before
    first = _select(sub, m, r)
    if r + 1 < m:
        second = sub[r + 1]
        for i in range(r + 2, m):
            second = min(second, sub[i])
        return first, second
    j += 1
    while j <= nb and counts[j] == 0:
        j += 1
    return first, (lowest[j] if j <= nb else first)


@numba.njit(cache=True, nogil=True, inline="always")
def _bucket(x, lo, scale, nb):
    """`_order_pair`'s bucket of x, within [0, nb] whatever x is (a NaN's is undefined, but in
    range)."""
    return min(max(int((x - lo) * scale), 0), nb)


#: A tile's background is measured on every BACKGROUND_STRIDE-th point of the every-other-centre
#: grid in each direction (every fourth window centre), where a tile has at least
#: BACKGROUND_MIN_CENTRES of them, else on the whole grid: a median and a quartile of a thousand
#: or more contrasts are as good as of four times as many (the suite's tuning seeds, docs/suite.md
#: "The background's sample"), and their selection is a fifth of a frame's search.
BACKGROUND_STRIDE = 2
BACKGROUND_MIN_CENTRES = 64


def tile_backgrounds(delta: np.ndarray, rect, tiles: list[TileClass], trials: float
                     ) -> list[contrast.Background | None]:
    """Each tile's Background of a class: the median and a robust spread (SPREAD_QUANTILE) of
    the class's proxy contrasts over the tile's window centres (`delta`: on every other row and
    column of rect; BACKGROUND_STRIDE of them). None for a tile with fewer than
    BACKGROUND_MIN_CENTRES centres."""
    grids = [_grid_sub(tile.rect, rect) for tile in tiles]
    bounds = np.array([(g[0].start, g[0].stop, g[1].start, g[1].stop) for g in grids], np.int64).reshape(-1, 4)
    centre, scale, ok = _tile_medians_and_spreads(np.asarray(delta, np.float64), bounds, BACKGROUND_STRIDE,
                                                  BACKGROUND_MIN_CENTRES, SPREAD_QUANTILE, SPREAD_NORMAL)
    return [contrast.Background(float(c), max(float(v), 1e-4), trials) if k else None
            for c, v, k in zip(centre, scale, ok)]


@numba.njit(cache=True, nogil=True)
def _tile_medians_and_spreads(delta, bounds, stride, min_centres, q, normal):
    """`tile_backgrounds`' median and spread per tile (grid rows bounds[t, 0]:bounds[t, 1],
    columns bounds[t, 2]:bounds[t, 3] of delta): on every stride-th grid point, or all where
    those are fewer than min_centres; ok False where all are too."""
    n_tiles = bounds.shape[0]
    centre = np.zeros(n_tiles)
    scale = np.ones(n_tiles)
    ok = np.zeros(n_tiles, np.bool_)
    gh, gw = delta.shape
    buf = np.empty(delta.size)
    for t in range(n_tiles):
        i0, i1 = max(bounds[t, 0], 0), min(bounds[t, 1], gh)
        j0, j1 = max(bounds[t, 2], 0), min(bounds[t, 3], gw)
        if i1 <= i0 or j1 <= j0:
            continue
        step = stride
        if (-(-(i1 - i0) // stride)) * (-(-(j1 - j0) // stride)) < min_centres:
            step = 1
        n = 0
        for i in range(i0, i1, step):
            for j in range(j0, j1, step):
                buf[n] = delta[i, j]
                n += 1
        if n < min_centres:
            continue
        centre[t], scale[t] = _buffer_median_and_spread(buf, n, q, normal)
        ok[t] = True
    return centre, scale, ok


#: A centre's background spread is its tile's and its neighbourhood's (a CFAR's training cells
#: around guard cells): the frame's every-other-centre grid of the class's proxy contrast is cut
#: into blocks of about one template side, each block's spread measured as a tile's is
#: (SPREAD_QUANTILE of |Delta - its tile's median|, on every BACKGROUND_STRIDE-th grid point
#: where a block holds LOCAL_MIN_CENTRES of them, else on all); a centre's local spread is the median of
#: the blocks' spreads within LOCAL_RING blocks of its own, the LOCAL_GUARD nearest rings left
#: out (a target lights up the blocks around it, not the ring); its spread is the local one
#: ** LOCAL_WEIGHT x the tile's ** (1 - LOCAL_WEIGHT). A tile that holds a runway's stripes
#: and clean ground no longer judges a target on the clean part by the stripes, nor a stripe
#: by the clean part. Chosen on the suite's tuning seeds (docs/suite.md "The local background"):
#: rings of 2-4 blocks, guards of 0-1 and weights 0.3-1 sweep within 0.002 of each other; blocks
#: of 1.5 sides, or a guard of 2, lose half the gain; a tile cut into blocks of 2 sides judged
#: by their own spreads, no guard, loses (a target lights up its own block); blocks measured on
#: every grid point sweep the same (0.8398 against 0.8408) at three times the cost.
LOCAL_RING = 3
LOCAL_GUARD = 1
LOCAL_WEIGHT = 0.7
LOCAL_MIN_CENTRES = 16


class BackgroundMap:
    """The background of one class over one band (rect: the band's tiles' bounding box): each
    tile's (`tile_backgrounds`) and the local spread around every window centre
    (`LOCAL_RING`), from the class's proxy contrast `delta` on rect's every-other-centre grid,
    its templates `side` pixels across. A centre in a tile without a background is not
    judged: every contrast is significant there and expects no false alarm."""

    def __init__(self, img: FrameImage, delta: np.ndarray, rect, tiles: list[TileClass], trials: float,
                 side: float):
        self.rect, self.trials = rect, float(trials)
        self.tiles = tile_backgrounds(delta, rect, tiles, trials)
        self.tile_index = _tile_index(img, tiles, rect)
        self.judged = np.array([bg is not None for bg in self.tiles])
        self.tile_centre = np.array([bg.centre if bg is not None else 0.0 for bg in self.tiles])
        self.tile_scale = np.array([bg.scale if bg is not None else 1.0 for bg in self.tiles])
        # on every BACKGROUND_STRIDE-th grid point where a block holds LOCAL_MIN_CENTRES of them
        # (its side a whole number of strides), else on all
        block = max(2, int(round(side / 2)))                     # grid points across a block
        stride = BACKGROUND_STRIDE if round(block / BACKGROUND_STRIDE) ** 2 >= LOCAL_MIN_CENTRES else 1
        self.block = stride * max(1, int(round(block / stride)))
        self.local, self.tile_share = _block_scales(delta, self.tile_index, self.tile_centre, self.tile_scale, stride,
                                                    self.block, LOCAL_RING, LOCAL_GUARD, SPREAD_QUANTILE,
                                                    SPREAD_NORMAL, LOCAL_WEIGHT)

    def at_rel(self, rows, cols):
        """(judged, centre, scale) of the window centres (rect-relative rows, cols)."""
        return _background_at(self.tile_index, self.local, self.tile_share, self.tile_scale, self.judged,
                              self.tile_centre, 2 * self.block, np.asarray(rows, np.int64), np.asarray(cols, np.int64))

    def significant_rel(self, rows, cols, delta, polarity: int, spreads: float) -> np.ndarray:
        """Contrasts at (rect-relative) centres reaching `spreads` spreads for a polarity."""
        judged, centre, scale = self.at_rel(rows, cols)
        return ~judged | (contrast.Background(centre, scale, self.trials).significance(delta, polarity) >= spreads)

    def passes(self, r, delta, rows, cols, fit: float, polarities) -> np.ndarray:
        """The fast screen at window centres (rows, cols) of rect: a proxy fit r reaching `fit`
        and a proxy contrast reaching SCREEN_SIGNIFICANCE spreads, for one of the polarities."""
        out = np.zeros(r.shape, bool)
        for p in polarities:
            out |= ((r if p == 0 else -r) >= fit) & self.significant_rel(rows, cols, delta, p, SCREEN_SIGNIFICANCE)
        return out

    def significant(self, rows, cols, delta, polarity: int, spreads: float) -> np.ndarray:
        """`significant_rel` at window centres in frame pixels."""
        return self.significant_rel(np.asarray(rows) - self.rect[0], np.asarray(cols) - self.rect[2], delta,
                                    polarity, spreads)

    def expected_false_alarms(self, rows, cols, delta, polarity: int) -> np.ndarray:
        """`contrast.Background.expected_false_alarms` at window centres in frame pixels (0 in a
        tile without a background)."""
        judged, centre, scale = self.at_rel(np.asarray(rows) - self.rect[0], np.asarray(cols) - self.rect[2])
        e = contrast.Background(centre, scale, self.trials).expected_false_alarms(delta, polarity)
        return np.where(judged, e, 0.0)


@numba.njit(cache=True, nogil=True)
def _block_scales(delta, tile_index, tile_centre, tile_scale, stride, block, ring, guard, q, normal, weight):
    """BackgroundMap's two factors of a spread: per block, the `_local_spreads` of |delta - its
    tile's centre| on every stride-th grid point (/ normal) ** weight (NaN where a block has none);
    per tile, its spread ** (1 - weight)."""
    gh, gw = delta.shape
    sh, sw = -(-gh // stride), -(-gw // stride)
    dev = np.empty((sh, sw))
    for i in range(sh):
        for j in range(sw):
            dev[i, j] = abs(delta[stride * i, stride * j] - tile_centre[tile_index[2 * stride * i, 2 * stride * j]])
    local = _local_spreads(dev, block // stride, q, ring, guard)
    share = np.empty(len(tile_scale))
    for t in range(len(tile_scale)):
        share[t] = tile_scale[t] ** (1.0 - weight)
    return (local / normal) ** weight, share


@numba.njit(cache=True, nogil=True)
def _background_at(tile_index, local, tile_share, tile_scale, judged, tile_centre, span, rows, cols):
    """BackgroundMap.at_rel: per centre its tile's judged flag and centre, and its spread: its
    block's local factor x its tile's share (its tile's spread where the block has none), at
    least 1e-4. Blocks are `span` pixels across; the last row and column of blocks also hold any
    centre past the grid's last block."""
    n = len(rows)
    nbr, nbc = local.shape
    ok = np.empty(n, np.bool_)
    centre = np.empty(n)
    scale = np.empty(n)
    for p in range(n):
        t = tile_index[rows[p], cols[p]]
        ok[p] = judged[t]
        centre[p] = tile_centre[t]
        v = local[min(rows[p] // span, nbr - 1), min(cols[p] // span, nbc - 1)]
        scale[p] = max(v * tile_share[t] if np.isfinite(v) else tile_scale[t], 1e-4)
    return ok, centre, scale


@numba.njit(cache=True, nogil=True)
def _select(a, n, k):
    """a[:n] rearranged in place so that a[k] is its k-th smallest value, none before it larger
    and none after it smaller (Hoare's selection); returns a[k]."""
    lo, hi = 0, n - 1
    while lo < hi:
        pivot = a[(lo + hi) // 2]
        i, j = lo, hi
        while i <= j:
            while a[i] < pivot:
                i += 1
            while a[j] > pivot:
                j -= 1
            if i <= j:
                a[i], a[j] = a[j], a[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            break
    return a[k]


@numba.njit(cache=True, nogil=True)
def _local_spreads(dev, b, q, ring, guard):
    """Per b x b block of dev: the q-quantile (numpy's linear interpolation) of its values; then
    per block the median of those of the blocks within `ring` blocks (Chebyshev distance) beyond
    `guard`; NaN where there are none."""
    gh, gw = dev.shape
    nbr, nbc = -(-gh // b), -(-gw // b)
    spread = np.empty((nbr, nbc))
    buf = np.empty(b * b)
    for bi in range(nbr):
        for bj in range(nbc):
            n = 0
            for i in range(bi * b, min(bi * b + b, gh)):
                for j in range(bj * b, min(bj * b + b, gw)):
                    buf[n] = dev[i, j]
                    n += 1
            h = q * (n - 1)
            lo = int(h)
            v, w = _order_pair(buf, n, lo)
            spread[bi, bj] = v + (w - v) * (h - lo)
    return _ring_medians(spread, ring, guard)


@numba.njit(cache=True, nogil=True)
def _ring_medians(spread, ring, guard):
    """Per block, the median (numpy's) of the values of the blocks within `ring` blocks
    (Chebyshev distance) beyond `guard` (NaN where there are none): the values ranked once,
    each block's ring marked in a bitmap of ranks, its two middle ranks counted off the bitmap."""
    nbr, nbc = spread.shape
    flat = spread.ravel()
    order = np.argsort(flat)
    ranked = flat[order]
    rank = np.empty(flat.size, np.int64)
    for i in range(flat.size):
        rank[order[i]] = i
    words = np.zeros((flat.size + 63) // 64, np.uint64)
    out = np.full((nbr, nbc), np.nan)
    for bi in range(nbr):
        for bj in range(nbc):
            words[:] = 0
            n = 0
            for i in range(max(bi - ring, 0), min(bi + ring + 1, nbr)):
                for j in range(max(bj - ring, 0), min(bj + ring + 1, nbc)):
                    if max(abs(i - bi), abs(j - bj)) > guard:
                        r = rank[i * nbc + j]
                        words[r >> 6] |= np.uint64(1) << np.uint64(r & 63)
                        n += 1
            if n:
                h = 0.5 * (n - 1)
                lo = int(h)
                v = ranked[_nth_set_bit(words, lo)]
                if lo + 1 >= n:
                    out[bi, bj] = v
                else:
                    w = ranked[_nth_set_bit(words, lo + 1)]
                    out[bi, bj] = v + (w - v) * (h - lo)
    return out


@numba.njit(cache=True, nogil=True)
def _popcount(x):
    x = x - ((x >> np.uint64(1)) & np.uint64(0x5555555555555555))
    x = (x & np.uint64(0x3333333333333333)) + ((x >> np.uint64(2)) & np.uint64(0x3333333333333333))
    x = (x + (x >> np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    return int((x * np.uint64(0x0101010101010101)) >> np.uint64(56))


@numba.njit(cache=True, nogil=True)
def _nth_set_bit(words, k):
    """The position of the k-th (from 0) set bit of the bitmap `words`."""
    for w in range(len(words)):
        c = _popcount(words[w])
        if k < c:
            x = words[w]
            for _ in range(k):
                x &= x - np.uint64(1)           # clear the lowest set bit
            b = 0
            while not (x >> np.uint64(b)) & np.uint64(1):
                b += 1
            return w * 64 + b
        k -= c
    return -1


def search_class(img: FrameImage, tiles: list[TileClass], central: int, t1: float, polarities,
                 mode: str, trials: float, period: float = 0.0, tolerance: float = 0.0):
    """S1 of one class in the tiles of one band, per polarity (module docstring), and the band's
    BackgroundMap (from the class's first proxy in both modes). `period` is the
    class's yaw symmetry and `tolerance` how far apart (radians) a tile's template azimuths may
    lie from the central tile's and still belong to the same run (the fast mode evaluates each
    survivor with the templates of the runs whose proxy passed it)."""
    parts: dict[int, list[S1]] = {p: [] for p in polarities}
    rect = (min(t.rect[0] for t in tiles), max(t.rect[1] for t in tiles),
            min(t.rect[2] for t in tiles), max(t.rect[3] for t in tiles))
    cprep = tiles[central].prep
    runs = azimuth_runs(cprep)
    margin = int(cprep.margins.max())
    proxies = [class_proxy(cprep, run, margin) for run in runs]
    fit = t1 - SCREEN_FIT_SLACK
    # the background: the first run's proxy contrast at every other centre, in both modes (the
    # fast mode needs its fits only where they pass the screen's)
    first_stat = proxy_grid_statistic(img, proxies[0], rect, fit if mode == "fast" else 0.0)
    background = BackgroundMap(img, first_stat[1], rect, tiles, trials, float(np.mean(cprep.shapes[0])))
    seeds = []
    if mode == "fast":          # per run, the centres near the peaks of its proxy's screened fit
        for ri, run in enumerate(runs):
            pr, pd = first_stat if ri == 0 else proxy_grid_statistic(img, proxies[ri], rect, fit)
            at = np.flatnonzero(np.abs(pr) >= fit)         # either polarity's fit (judged below)
            gi, gj = np.divmod(at, pr.shape[1])
            r_at, d_at = pr.ravel()[at], pd.ravel()[at]
            kept = []
            for p in polarities:
                ok = background.passes(r_at, d_at, 2 * gi, 2 * gj, fit, (p,))
                kept.append(near_peaks(gi[ok], gj[ok], r_at[ok] if p == 0 else -r_at[ok], pr.shape))
            rr, cc = _grid_seeds(np.concatenate([k[0] for k in kept]), np.concatenate([k[1] for k in kept]),
                                 (rect[1] - rect[0], rect[3] - rect[2]))
            if len(rr):
                r, d = proxy_at(img, proxies[ri], rect, rr, cc, fit)
                passed = background.passes(r, d, rr, cc, fit, polarities)
                rr, cc = rr[passed], cc[passed]
            seeds.append((rr, cc))
        counts = {t.prep.count for t in tiles}
        if len(counts) == 1 and counts.pop() <= ALL_TEMPLATES_UP_TO:
            # a class of few azimuths: every template of each tile at the union of the runs' seeds
            found = _evaluate_union(img, tiles, background, seeds, rect, t1, polarities)
        else:       # each run's templates (in each tile, those of its azimuths) at that run's seeds
            per_tile = [[tuple(run) for run in runs] if ti == central else
                        run_templates(tc.prep, cprep.azimuths, runs, period, tolerance) for ti, tc in enumerate(tiles)]
            own = [[templates[k] for templates in per_tile] for k in range(len(runs))]
            found = _evaluate_runs(img, tiles, background, seeds, own, rect, t1, polarities)
        return found, background
    for ti, tile in enumerate(tiles):
        r0, r1, c0, c1 = tile.rect
        r, delta = dense_tile(img, tile.prep, tile.rect)
        A = tile.prep.count
        r, delta = np.moveaxis(r, 0, -1).reshape(-1, A), np.moveaxis(delta, 0, -1).reshape(-1, A)
        rr, cc = np.divmod(np.arange((r1 - r0) * (c1 - c0)), c1 - c0)
        for p in polarities:
            a, z1, d = _best(r, delta, p)
            ok = (z1 >= t1) & background.significant(rr + r0, cc + c0, d, p, SIGNIFICANCE_FLOOR)
            idx = np.flatnonzero(ok)
            parts[p].append(S1(rr[idx] + r0, cc[idx] + c0, np.full(len(idx), ti), a[idx], z1[idx].astype(np.float32),
                               d[idx]))
    return {p: S1.concat(v) for p, v in parts.items()}, background


def _grid_first(evaluate, rows: np.ndarray, cols: np.ndarray, t1: float, polarities):
    """The seeds (rect-relative rows, cols) worth evaluating exactly, and their values: those on
    the every-other-centre grid, then those within GRID_REACH of a grid seed whose best z1 (over
    the templates and polarities) reaches t1 - GRID_FIT_SLACK. `evaluate(k)` gives (r, delta) at the
    seeds of index k; returns the indices evaluated (increasing) with their (r, delta)."""
    on_grid = (rows % 2 == 0) & (cols % 2 == 0)
    first, rest = np.flatnonzero(on_grid), np.flatnonzero(~on_grid)
    r, delta = evaluate(first)
    if not len(rest) or not len(first):
        return first, r, delta
    best = np.max([(r if p == 0 else -r).max(axis=1) for p in polarities], axis=0)
    hot = first[best >= t1 - GRID_FIT_SLACK]
    if not len(hot):
        return first, r, delta
    near = _near_grid(rows[hot] // 2, cols[hot] // 2, (int(rows.max()) + 2, int(cols.max()) + 2))
    second = rest[near[rows[rest], cols[rest]]]
    if not len(second):
        return first, r, delta
    r2, delta2 = evaluate(second)
    at = np.concatenate([first, second])
    order = np.argsort(at, kind="stable")
    return at[order], np.concatenate([r, r2])[order], np.concatenate([delta, delta2])[order]


def _evaluate_union(img: FrameImage, tiles: list[TileClass], background: BackgroundMap, seeds, rect, t1: float,
                    polarities) -> dict[int, S1]:
    """S1 per polarity from every template of each tile at the union of the runs' seeds (each
    rect-relative (rows, cols)): z1 >= t1 and a contrast of SIGNIFICANCE_FLOOR spreads of the
    tile's background (none judged without one). Centres in tile order, raster order within a
    tile."""
    W = rect[3] - rect[2]
    rr, cc = np.divmod(np.unique(np.concatenate([r * W + c for r, c in seeds])), W)
    t = background.tile_index[rr, cc]
    order = np.lexsort((cc, rr, t))
    rr, cc, t = rr[order], cc[order], t[order]
    preps = [tc.prep for tc in tiles]
    at, r, delta = _grid_first(lambda k: evaluate_tiles(img, preps, t[k], rr[k] + rect[0], cc[k] + rect[2]),
                               rr, cc, t1, polarities)
    rr, cc, t = rr[at] + rect[0], cc[at] + rect[2], t[at]
    out = {}
    for p in polarities:
        a, z, d = _best(r, delta, p)
        ok = (z >= t1) & background.significant_rel(rr - rect[0], cc - rect[2], d, p, SIGNIFICANCE_FLOOR)
        out[p] = S1(rr[ok], cc[ok], t[ok], a[ok], z[ok].astype(np.float32), d[ok])
    return out


def _evaluate_runs(img: FrameImage, tiles: list[TileClass], background: BackgroundMap, seeds: list[np.ndarray],
                   own: list[list[tuple]], rect, t1: float, polarities) -> dict[int, S1]:
    """S1 per polarity from each azimuth run's templates (`own[run][tile]`: template indices)
    at that run's seeds (rect-relative (rows, cols), raster order), a centre seeded by several
    runs keeping its best (the first run on ties). Centres in tile order, raster order within a
    tile."""
    preps = [tc.prep for tc in tiles]
    W = rect[3] - rect[2]
    found: dict[int, list] = {p: [] for p in polarities}
    for run_no, ((rr, cc), subsets) in enumerate(zip(seeds, own)):
        A = max(len(s) for s in subsets)
        t = background.tile_index[rr, cc]
        usable = np.array([len(s) > 0 for s in subsets])
        rr, cc, t = rr[usable[t]], cc[usable[t]], t[usable[t]]
        if not len(rr):
            continue
        # every tile evaluates A templates: a shorter subset repeats its last (argmax keeps the first)
        padded = [tuple(s) + (s[-1],) * (A - len(s)) if s else (0,) * A for s in subsets]
        at, r, delta = _grid_first(lambda k: evaluate_tiles(img, preps, t[k], rr[k] + rect[0], cc[k] + rect[2],
                                                            padded), rr, cc, t1, polarities)
        rr, cc, t = rr[at], cc[at], t[at]
        names = np.array(padded, np.int64)[t]
        for p in polarities:
            a, z, d = _best(r, delta, p)
            found[p].append((rr, cc, t, names[np.arange(len(a)), a], z, d, np.full(len(rr), run_no)))
    out = {}
    for p in polarities:
        if not found[p]:
            out[p] = S1.empty()
            continue
        rr, cc, t, a, z, d, run_no = (np.concatenate(x) for x in zip(*found[p]))
        pixel = rr * W + cc
        order = np.lexsort((run_no, -z, pixel))
        first = np.ones(len(order), bool)
        first[1:] = pixel[order][1:] != pixel[order][:-1]
        best = order[first]
        ok = (z[best] >= t1) & background.significant_rel(rr[best], cc[best], d[best], p, SIGNIFICANCE_FLOOR)
        best = best[ok]
        best = best[np.lexsort((cc[best], rr[best], t[best]))]
        out[p] = S1(rr[best] + rect[0], cc[best] + rect[2], t[best], a[best], z[best].astype(np.float32), d[best])
    return out


#: A class is fitted at another class's declared place with its templates' window centres within
#: this many pixels (rows and columns) of where each template puts the place's footprint centre
#: (`rival_s1`).
RIVAL_REACH = 3
#: ... and competes for it only when its z1 there is within this of the declaring candidate's:
#: a class that fits a place far worse than the one that found it is seldom what is there, and
#: its record and shaded fit cost the frame (`atr bench`'s frame 45 → 34 ms; on the tuning
#: frames the same Pd within 0.05 false alarms, ROC areas within 0.02; docs/suite.md).
RIVAL_FIT_GAP = 0.15


def rival_s1(img: FrameImage, tiles: list[TileClass], rows: np.ndarray, cols: np.ndarray, polarity: int,
             reach: int = RIVAL_REACH) -> tuple[S1, np.ndarray]:
    """The class's best fit at each of some places (footprint centres rows, cols, frame pixels)
    for `polarity`, whatever its z1: the templates of the tile that holds the place's window
    centre, each at the tile's window centres within `reach` of where it puts the footprint
    centre. A place other classes found may be this class's target all the same (a sphere's
    dark underside and shadow keep its own silhouette under t1 while a narrower cylinder's or a
    larger box's passes), and the class competition can only choose among the classes it is
    shown. Returns the fits and the index of the place of each (a place whose window centres
    all lie outside its tile has none)."""
    M, N = img.X.shape
    rows, cols = np.asarray(rows, np.float64), np.asarray(cols, np.float64)
    side = np.arange(-reach, reach + 1)
    dr, dc = (g.ravel() for g in np.meshgrid(side, side, indexing="ij"))
    by_tile: dict[int, list[int]] = {}
    for k, (r, c) in enumerate(zip(rows, cols)):
        off = tiles[_tile_holding(tiles, r, c)].prep.offsets.mean(axis=0)
        by_tile.setdefault(_tile_holding(tiles, r - off[0], c - off[1]), []).append(k)
    found = []
    for t, places in by_tile.items():
        prep, (r0, r1, c0, c1) = tiles[t].prep, tiles[t].rect
        A = prep.count
        # each template's own centres near each place: (places, A, (2 reach + 1)^2)
        rr = np.rint(rows[places, None] - prep.offsets[None, :, 0]).astype(np.int64)[:, :, None] + dr
        cc = np.rint(cols[places, None] - prep.offsets[None, :, 1]).astype(np.int64)[:, :, None] + dc
        ok = (rr >= max(r0, 0)) & (rr < min(r1, M)) & (cc >= max(c0, 0)) & (cc < min(c1, N))
        which = np.broadcast_to(np.arange(A)[None, :, None], rr.shape)
        place = np.broadcast_to(np.arange(len(places))[:, None, None], rr.shape)
        rr, cc, which, place = rr[ok], cc[ok], which[ok], place[ok]
        if not len(rr):
            continue
        r, d = evaluate_each(img, prep, which, rr, cc)
        z = r if polarity == 0 else -r
        order = np.lexsort((-z, place))
        first = order[np.r_[True, place[order][1:] != place[order][:-1]]]
        for i in first:
            found.append((places[int(place[i])], rr[i], cc[i], t, which[i], z[i], d[i]))
    if not found:
        return S1.empty(), np.zeros(0, np.int64)
    found.sort(key=lambda f: f[0])
    at, rr, cc, t, a, z, d = (np.array(v) for v in zip(*found))
    return S1(rr.astype(np.int64), cc.astype(np.int64), t.astype(np.int64), a.astype(np.int64), z.astype(np.float32),
              d.astype(np.float64)), at.astype(np.int64)


@dataclass
class ClassFound:
    """One class's search of a frame as `rival_records` reads it: its tiles (every band's, in
    the order the records' S1 indexes them), each tile's band background, and per polarity its
    records and their gates."""

    class_id: int
    t2: float
    tiles: list[TileClass]
    backgrounds: list["BackgroundMap"]
    records: dict[int, np.ndarray]
    gates: dict[int, np.ndarray]


def rival_records(img: FrameImage, found: list[ClassFound], c: int, config, share: float):
    """Class found[c]'s candidates at the other classes' declared places where it has no
    candidate of that polarity within the class competition's reach (`rival_s1`, one per place:
    places of two other classes within reach of each other are one) and whose z1 there is within
    RIVAL_FIT_GAP of the declaring candidate's, as `records` makes them
    (declared as a record of its own is, without t1: the place passed a class's t1). Returns
    (records, gates, the PreparedClass of each)."""
    me = found[c]
    recs_out, gates_out, preps_out = [np.zeros(0, CANDIDATE_DTYPE)], [np.zeros(0)], []
    for p, own in me.records.items():
        others = [(f.records[p], f.gates[p]) for k, f in enumerate(found) if k != c and p in f.records]
        places = np.concatenate([r[r["declared"] > 0] for r, _ in others] + [np.zeros(0, CANDIDATE_DTYPE)])
        gates = np.concatenate([g[r["declared"] > 0] for r, g in others] + [np.zeros(0)])
        if not len(places):
            continue
        rows, cols = places["row"].astype(np.float64), places["col"].astype(np.float64)
        idx = np.array(_free_places(rows, cols, gates, own, me.gates[p], config.class_overlap), np.int64)
        if not len(idx):
            continue
        s1, at = rival_s1(img, me.tiles, rows[idx], cols[idx], p)
        close = s1.z1 >= places["z1"][idx[at]].astype(np.float64) - RIVAL_FIT_GAP
        s1 = S1(*(getattr(s1, f)[close] for f in ("rows", "cols", "tile", "template", "z1", "delta")))
        if not len(s1.rows):
            continue
        expected = np.zeros(len(s1.rows))
        for t in np.unique(s1.tile):        # each tile's band background
            k = np.flatnonzero(s1.tile == t)
            expected[k] = me.backgrounds[int(t)].expected_false_alarms(s1.rows[k], s1.cols[k], s1.delta[k], p)
        every = np.arange(len(s1.rows))
        recs, gate = records(img, me.tiles, s1, every, me.class_id, me.t2, p, config, expected, share)
        recs_out.append(recs)
        gates_out.append(gate)
        preps_out.extend(record_preps(me.tiles, s1, every))
    return np.concatenate(recs_out), np.concatenate(gates_out), preps_out


def _free_places(rows, cols, gates, own: np.ndarray, own_gates: np.ndarray, overlap: float) -> list[int]:
    """The places (footprint centres and gates) with no candidate of `own` within `overlap` x the
    smaller gate, the first of any two places within that reach of each other."""
    free = np.ones(len(rows), bool)
    if len(own):
        d2 = (rows[:, None] - own["row"][None, :]) ** 2 + (cols[:, None] - own["col"][None, :]) ** 2
        reach = overlap * np.minimum(gates[:, None], own_gates[None, :])
        free = ~(d2 < reach * reach).any(axis=1)
    idx: list[int] = []
    for i in np.flatnonzero(free):
        if all((rows[i] - rows[j]) ** 2 + (cols[i] - cols[j]) ** 2 >= (overlap * min(gates[i], gates[j])) ** 2
               for j in idx):
            idx.append(int(i))
    return idx


def _tile_holding(tiles: list[TileClass], row: float, col: float) -> int:
    """The tile whose rectangle of window centres holds (row, col), else the nearest."""
    dist = [max(t.rect[0] - row, row - (t.rect[1] - 1), 0.0) + max(t.rect[2] - col, col - (t.rect[3] - 1), 0.0)
            for t in tiles]
    return int(np.argmin(dist))


def record_preps(tiles: list[TileClass], s1: S1, keep: np.ndarray) -> list:
    """The PreparedClass each of `records`' candidates was found with, in its order."""
    idx = np.flatnonzero(keep) if keep.dtype == bool else np.asarray(keep)
    return [tiles[int(s1.tile[i])].prep for i in idx]


def records(img: FrameImage, tiles: list[TileClass], s1: S1, keep: np.ndarray, class_id: int, t2: float,
            polarity: int, config, expected: np.ndarray, share: float):
    """Candidate records (CANDIDATE_DTYPE) of the kept S1 centres and their J + K gates: z2 (S2),
    score = significance x (a z1 + (1 - a) z2) x the enclosure's factor (`contrast.enclosure`,
    `contrast.enclosure_factor`), declared = z1 >= t1 (S1 holds only those; `rival_records`'
    places passed another class's),
    z2 >= t2 (less config.dark_t2_allowance for the dark polarity), enough of the surround inside
    the frame and, with a false-alarm budget, no more expected background candidates this strong
    than the class's and polarity's share.
    `expected` is `Background.expected_false_alarms` of every kept centre, `share` the class's and
    polarity's share of the budget."""
    idx = np.flatnonzero(keep) if keep.dtype == bool else np.asarray(keep)
    out = np.zeros(len(idx), CANDIDATE_DTYPE)
    gate = np.zeros(len(idx))
    gate_t2 = t2 - config.dark_t2_allowance if polarity == 1 else t2
    for j, i in enumerate(idx):
        prep = tiles[int(s1.tile[i])].prep
        a = int(s1.template[i])
        top = _top_mask(prep, a) if prep.layout.full.top_inside[a] > 0 else None
        anchor, margin = tuple(int(v) for v in prep.centres[a]), int(prep.margins[a])
        row, col = int(s1.rows[i]), int(s1.cols[i])
        z2, frac = contrast.window_second_metric(img.X, prep.masks[a], anchor, margin, row, col, polarity == 1, top)
        z1 = float(s1.z1[i])
        e = float(expected[j])
        rec = out[j]
        gate[j] = _place(rec, prep, a, row, col, class_id)
        rec["z1"], rec["z2"] = z1, z2
        enclosed, open_fit = contrast.sector_fits(img.X, _sector_map(prep, a), anchor, margin, row, col, polarity == 1)
        rec["score"] = float(contrast.weight_of_evidence(e)) * (config.a * z1 + (1 - config.a) * z2) \
            * contrast.enclosure_factor(enclosed)
        rec["Z1"], rec["Z2"] = z1, z2
        rec["z1_open"] = open_fit
        rec["polarity"] = polarity
        declared = z2 >= gate_t2 and frac >= config.min_surround_inside
        if config.false_alarm_budget > 0:
            declared = declared and e <= share
        rec["declared"] = declared
    return out, gate


def _place(rec, prep: PreparedClass, a: int, row: int, col: int, class_id: int) -> float:
    """A candidate record's place (window centre, footprint centre), class and template a of
    prep; returns its gate J + K."""
    rec["wrow"], rec["wcol"] = row, col
    rec["row"] = row + prep.offsets[a, 0]
    rec["col"] = col + prep.offsets[a, 1]
    rec["class_id"], rec["template"], rec["azimuth"] = class_id, a, prep.azimuths[a]
    return float(prep.shapes[a].sum())


#: Outline matches (`atr_ros.core.outline`) under this are not outline candidates: on the suite's
#: tuning frames the background's strongest outline peaks lie at 0.6-0.7 (stripe ends and
#: corners), a target's own outline at 0.8-1.0.
OUTLINE_FLOOR = 0.5
#: An outline candidate scores its outline match less this: an outline whose region does not
#: stand out of its surround (else the region search has found it) is weaker evidence than a
#: region that does; with 0.1 on the suite's tuning seeds the outline candidates rank under the
#: region candidates of the same frames that are targets, above their false alarms.
OUTLINE_DISCOUNT = 0.1
#: Outline candidates whose least outline sector (`outline.outline_enclosure`) matches under this
#: are not candidates: on the suite's tuning frames a runway key's or a stripe's square end
#: matches a box's outline on three sides (E 0.6-0.8) and leaves a sector near 0, while a
#: target's outline is there on every side, whatever lies under it.
OUTLINE_ENCLOSURE_FLOOR = 0.2


#: A class of more templates than this maps its outline match with every other one (azimuths
#: twice the bank's step apart) and finds each peak's best template and place exactly
#: (`outline.outline_near`): a silhouette turned by one step keeps most of its outline's match.
OUTLINE_SCREEN_MIN_TEMPLATES = 4
#: How far under OUTLINE_FLOOR a peak of that map may lie and still be looked at exactly.
OUTLINE_SCREEN_SLACK = 0.1


def outline_kernels(prep: PreparedClass, screen: bool = False):
    """The class's outline kernels (`outline.OutlineKernels`), kept on its layout; with `screen`,
    those of every other template when the class has more than OUTLINE_SCREEN_MIN_TEMPLATES (else
    all)."""
    cache = prep.layout.derived
    key = "outline_screen_kernels" if screen and prep.count > OUTLINE_SCREEN_MIN_TEMPLATES else "outline_kernels"
    hit = cache.get(key)
    if hit is None:
        step = 2 if key == "outline_screen_kernels" else 1
        hit = cache[key] = outline.OutlineKernels(prep.masks[::step], prep.centres[::step])
    return hit


def outline_found(field: outline.OutlineField, tiles: list[TileClass], floor: float = OUTLINE_FLOOR,
                  enclosure_floor: float | None = None) -> S1:
    """The window centres of one class where its best template's outline match peaks at or above
    `floor` (`outline.outline_map` over each tile's rectangle, with the tile's templates, at the
    even rows and columns; only tiles with outline.MIN_STRONG_EDGES strong edges in reach), and
    whose outline matches on every side (`outline.outline_enclosure` at least
    OUTLINE_ENCLOSURE_FLOOR): an S1 whose z1 holds the match (delta 0)."""
    if enclosure_floor is None:
        enclosure_floor = OUTLINE_ENCLOSURE_FLOOR
    parts = []
    for t, tc in enumerate(tiles):
        if field.strong_edges(tc.rect) < outline.MIN_STRONG_EDGES:
            continue
        kernels, screen = outline_kernels(tc.prep), outline_kernels(tc.prep, screen=True)
        best, which = outline.outline_map(field, screen, tc.rect)
        radius = max(int(tc.prep.shapes.min()) // 4, 1)     # one peak within half a silhouette (half resolution)
        u0, u1, v0, v1 = field.grid(tc.rect)
        if screen is kernels:
            rows, cols = outline.local_peaks(best, floor, radius)
            rows, cols, which, match = rows + u0, cols + v0, which[rows, cols], best[rows, cols]
        else:
            rows, cols, which, match = _outline_refined(field, kernels, best, floor, radius, (u0, u1, v0, v1))
        closed = np.array([outline.outline_enclosure(field, kernels, int(a), int(r), int(c)) >= enclosure_floor
                           for r, c, a in zip(rows, cols, which)], bool)
        rows, cols = rows[closed], cols[closed]
        if not len(rows):
            continue
        parts.append(S1(2 * rows, 2 * cols, np.full(len(rows), t, np.int64), which[closed],
                        match[closed].astype(np.float32), np.zeros(len(rows))))
    return S1.concat(parts)


def _outline_refined(field: outline.OutlineField, kernels, screen_best: np.ndarray, floor: float, radius: int, grid):
    """The peaks of a screen's outline map (every other template's) within OUTLINE_SCREEN_SLACK of
    `floor`, each moved to the best of every template within a pixel of it (half resolution,
    `outline.outline_near`) and kept where that reaches `floor`, one per place: (rows, cols in
    the field's grid, template, match)."""
    u0, u1, v0, v1 = grid
    rows, cols = outline.local_peaks(screen_best, floor - OUTLINE_SCREEN_SLACK, radius)
    found: dict[tuple[int, int], tuple[int, float]] = {}
    for r, c in zip(rows + u0, cols + v0):
        near = outline.outline_near(field, kernels, int(r), int(c))
        a, i, j = np.unravel_index(int(np.argmax(near)), near.shape)
        u, v, e = int(r) + int(i) - 1, int(c) + int(j) - 1, float(near[a, i, j])
        if e >= floor and u0 <= u < u1 and v0 <= v < v1 and e > found.get((u, v), (0, -np.inf))[1]:
            found[(u, v)] = (int(a), e)
    keys = sorted(found)
    return (np.array([k[0] for k in keys], np.int64), np.array([k[1] for k in keys], np.int64),
            np.array([found[k][0] for k in keys], np.int64), np.array([found[k][1] for k in keys]))


def outline_reach(preps: list[PreparedClass]) -> int:
    """Full-resolution pixels any outline kernel of these classes reaches from its window centre."""
    return max(outline_kernels(p).reach for p in preps)


def outline_records(img: FrameImage, tiles: list[TileClass], s1: S1, keep: np.ndarray, class_id: int, t1: float,
                    config, polarities) -> tuple[np.ndarray, np.ndarray, list]:
    """Candidate records (CANDIDATE_DTYPE) of the kept outline centres of one class, their J + K
    gates and the PreparedClass each was found with: z1 the region fit there (one region, the
    statistic's first metric), the polarity its sign (dropped when not in `polarities`), z2 the
    second metric, `outline` the match, score = the match less OUTLINE_DISCOUNT, declared =
    match >= config.outline_t and >= the class's t1 (the least fit the class accepts) and enough
    of the surround inside the frame. Not z2: what keeps the region search from such a place is a
    surround that is not one background (a stripe, a tree), which z2 judges as target-like."""
    idx = np.flatnonzero(keep) if keep.dtype == bool else np.asarray(keep)
    out = np.zeros(len(idx), CANDIDATE_DTYPE)
    gate = np.zeros(len(idx))
    use = np.zeros(len(idx), bool)
    for j, i in enumerate(idx):
        prep = tiles[int(s1.tile[i])].prep
        a = int(s1.template[i])
        anchor, margin = tuple(int(v) for v in prep.centres[a]), int(prep.margins[a])
        row, col = int(s1.rows[i]), int(s1.cols[i])
        inside, surround, frac = contrast.window_pixels(img.X, prep.masks[a], anchor, margin, row, col)
        s_in = float(inside.sum(dtype=np.float64))
        s_w = s_in + float(surround.sum(dtype=np.float64))
        q_w = float(np.square(inside, dtype=np.float64).sum() + np.square(surround, dtype=np.float64).sum())
        r, _ = contrast.window_fit(s_in, float(inside.size), s_w, q_w, float(inside.size + surround.size),
                                   float(prep.windows[a].prod()), 0.0, 0.0, False)
        polarity = 0 if r >= 0 else 1
        if polarity not in polarities:
            continue
        top = _top_mask(prep, a) if prep.layout.full.top_inside[a] > 0 else None
        if top is not None:
            inside, surround, frac = contrast.window_pixels(img.X, prep.masks[a], anchor, margin, row, col, top)
        z1 = abs(r)
        z2 = contrast.second_metric(inside, surround, dark=polarity == 1, seen=frac)
        match = float(s1.z1[i])
        rec = out[j]
        gate[j] = _place(rec, prep, a, row, col, class_id)
        rec["z1"], rec["z2"], rec["Z1"], rec["Z2"], rec["z1_open"] = z1, z2, z1, z2, z1
        rec["outline"] = match
        rec["score"] = max(match - OUTLINE_DISCOUNT, 0.0)
        rec["polarity"] = polarity
        rec["declared"] = match >= max(config.outline_t, t1) and frac >= config.min_surround_inside
        use[j] = True
    return out[use], gate[use], [tiles[int(s1.tile[i])].prep for i, u in zip(idx, use) if u]
