"""Rasterisation of image polygons into binary masks (for the silhouettes T(Omega)).

Polygons are passed flattened: their vertices concatenated into `pts` (P, 2) [u, v] (column, row;
pixel centres at integer coordinates), `lengths` (n,) vertex counts, and the view (output mask)
each polygon belongs to. Many views are rasterised in one pass, which is what makes 36 azimuths
x several classes cheap.

Rule: a pixel is covered when its centre lies inside at least one polygon (each a simple
polygon, convex or not, either orientation). Centres exactly on an edge follow the usual top-left
convention (an edge owns the rows y with y_low <= y < y_high, an interval the columns
x_left <= x < x_right), so shapes whose edges fall on pixel centres keep their exact area and two
polygons sharing an edge leave no crack. Every edge is walked over the pixel rows it spans; per
polygon and row the sorted crossings pair up into inside intervals (even-odd rule), and the
intervals are summed into a per-row difference array whose running sum is the coverage:
O(edge crossings * log + area), one compiled loop over the polygons. Supersampled silhouettes
(S x S samples a pixel, pixels at least half covered) are counted from the sample rows'
intervals, merged per row, into whole pixels: O(edge crossings + pixels), the sample canvas never
drawn.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np


class RasterTooLarge(ValueError):
    """A view whose polygons span more than the allowed (rows, cols); `shape` is their span."""

    def __init__(self, shape: tuple[int, int], limit: tuple[int, int]):
        super().__init__(f"silhouette spans {shape[0]} x {shape[1]} px, more than the allowed "
                         f"{limit[0]} x {limit[1]}")
        self.shape = shape


def flatten(polys: list) -> tuple[np.ndarray, np.ndarray]:
    """A list of (n_i, 2) polygons as (concatenated points, lengths)."""
    if not polys:
        return np.zeros((0, 2)), np.zeros(0, np.int64)
    return np.concatenate(polys).astype(float), np.array([len(p) for p in polys], dtype=np.int64)


def next_vertex(lengths: np.ndarray) -> np.ndarray:
    """Index of each flattened vertex's successor round its polygon."""
    starts = np.cumsum(lengths) - lengths
    nxt = np.arange(int(lengths.sum())) + 1
    nxt[starts + lengths - 1] = starts
    return nxt


def view_bounds(pts: np.ndarray, lengths: np.ndarray, view: np.ndarray, n_views: int):
    """Per view, the (min, max) of its polygons' u and v: four (n_views,) arrays (inf where a
    view has no polygon)."""
    per_vertex = np.repeat(view, lengths)
    out = []
    for col in (0, 1):
        lo, hi = np.full(n_views, np.inf), np.full(n_views, -np.inf)
        np.minimum.at(lo, per_vertex, pts[:, col])
        np.maximum.at(hi, per_vertex, pts[:, col])
        out += [lo, hi]
    return out  # u_min, u_max, v_min, v_max


def rasterise_polygons(views: list, max_shape: tuple[int, int] | None = None) -> list:
    """Union of simple polygons per view: `views` is a list (one per view) of lists of (n, 2)
    [u, v] polygons (n >= 3). See `rasterise_flat` for the result."""
    pts, lengths, view = [], [], []
    for i, polys in enumerate(views):
        p, n = flatten([np.asarray(q, dtype=float).reshape(-1, 2) for q in polys])
        pts.append(p)
        lengths.append(n)
        view.append(np.full(len(n), i, dtype=np.int64))
    if not views:
        return []
    return rasterise_flat(np.concatenate(pts), np.concatenate(lengths), np.concatenate(view),
                          len(views), max_shape)


@dataclass
class Coverage:
    """Rasterised views in one buffer: view i's canvas is `covered[base[i]:base[i] + rows[i] *
    cols[i]]` reshaped (rows[i], cols[i]), its element (j, k) the pixel (r0[i] + j, c0[i] + k);
    `live[i]` is False for a view with nothing to draw (or refused as too large)."""

    covered: np.ndarray
    r0: np.ndarray
    c0: np.ndarray
    rows: np.ndarray
    cols: np.ndarray
    base: np.ndarray
    live: np.ndarray
    too_large: dict

    def canvas(self, i: int) -> np.ndarray:
        return self.covered[self.base[i]:self.base[i] + self.rows[i] * self.cols[i]].reshape(
            int(self.rows[i]), int(self.cols[i]))


def coverage(pts: np.ndarray, lengths: np.ndarray, view: np.ndarray, n_views: int,
             max_shape: tuple[int, int] | None = None, align: int = 1, pooled: bool = False) -> Coverage:
    """The union of flattened simple polygons per view, on canvases whose origin and size are
    multiples of `align` (so that blocks of align x align cells pool into coarser pixels).
    Views spanning more than `max_shape` (rows, cols) are not drawn: `too_large[i]` = their span.
    Polygons with fewer than 3 or non-finite vertices are ignored.

    With `pooled`, the canvases are of the coarse pixels instead (origin, size and buffer in
    them): a pixel is covered where at least half its align x align cells are
    (`pool_half_covered` of the fine canvas, counted from each fine row's covered intervals
    without drawing the fine canvas)."""
    pts = np.asarray(pts, dtype=float).reshape(-1, 2)
    lengths = np.asarray(lengths, dtype=np.int64)
    view = np.asarray(view, dtype=np.int64)
    if len(lengths):
        starts = np.cumsum(lengths) - lengths
        keep = (lengths >= 3) & np.logical_and.reduceat(np.isfinite(pts).all(axis=1), starts)
        if not keep.all():
            pts, lengths, view = pts[np.repeat(keep, lengths)], lengths[keep], view[keep]
    u_min, u_max, v_min, v_max = view_bounds(pts, lengths, view, n_views)
    has = np.isfinite(v_min)
    r_lo = np.ceil(np.where(has, v_min, 0)).astype(np.int64)        # rows y, r_lo <= y < r_hi
    c_lo = np.ceil(np.where(has, u_min, 0)).astype(np.int64)
    r_hi = np.where(has, np.ceil(np.where(has, v_max, 0)).astype(np.int64), r_lo)
    c_hi = np.where(has, np.ceil(np.where(has, u_max, 0)).astype(np.int64), c_lo)
    live = (r_hi > r_lo) & (c_hi > c_lo)
    too_large = {}
    if max_shape is not None:
        big = live & (((r_hi - r_lo) > max_shape[0]) | ((c_hi - c_lo) > max_shape[1]))
        too_large = {int(i): (int(r_hi[i] - r_lo[i]), int(c_hi[i] - c_lo[i])) for i in np.flatnonzero(big)}
        live &= ~big
    A = int(align)
    r0, c0 = (r_lo // A) * A, (c_lo // A) * A
    rows = np.where(live, -((r0 - r_hi) // A) * A, 0)                 # ceil to a multiple of A
    cols = np.where(live, -((c0 - c_hi) // A) * A, 0)
    q = A if pooled else 1                                           # the canvases' cells: pixels or samples
    size = (rows // q) * (cols // q)
    n_cells = int(size.sum())
    result = Coverage(np.zeros(n_cells, bool), r0 // q, c0 // q, rows // q, cols // q,
                      np.cumsum(size) - size, live, too_large)
    if len(lengths) and not live[view].all():
        keep = live[view]
        pts, lengths, view = pts[np.repeat(keep, lengths)], lengths[keep], view[keep]
    if len(lengths) == 0 or n_cells == 0:
        return result
    starts = np.cumsum(lengths) - lengths
    if pooled:
        result.covered = _scan_pooled(pts[:, 0].copy(), pts[:, 1].copy(), starts, lengths, view, r0, c0, rows, cols,
                                      A, result.base, n_cells)
    else:
        result.covered = _scan(pts[:, 0].copy(), pts[:, 1].copy(), starts, lengths, view, r0, c0, cols,
                               result.base, n_cells)
    return result


@numba.njit(cache=True, nogil=True)
def _row_crossings(u, v, s, n):
    """One polygon's (vertices s .. s + n - 1) edge crossings with the rows y_low <= y < y_high
    each edge owns: (its first row, the crossings' start per row (n_rows + 1, a prefix sum), the
    crossings' x, sorted within each row)."""
    y_lo, y_hi = np.inf, -np.inf
    for k in range(s, s + n):
        y_lo, y_hi = min(y_lo, v[k]), max(y_hi, v[k])
    first_row = int(np.ceil(y_lo))
    n_rows = max(int(np.ceil(y_hi)) - first_row, 0)
    count = np.zeros(n_rows + 1, np.int64)
    xs = np.empty(0)
    if n_rows == 0:
        return first_row, count, xs
    for pass_no in range(2):        # count each row's crossings, then place them
        if pass_no == 1:
            for i in range(n_rows):
                count[i + 1] += count[i]
            xs = np.empty(count[n_rows])
            fill = count[:n_rows].copy()
        for k in range(s, s + n):
            nk = k + 1 if k + 1 < s + n else s
            a, b = (k, nk) if v[k] <= v[nk] else (nk, k)
            ya, yb, xa = v[a], v[b], u[a]
            e0 = int(np.ceil(ya))
            e1 = int(np.ceil(yb))
            slope = (u[b] - xa) / (yb - ya if yb > ya else 1.0)
            for row in range(e0, e1):
                i = row - first_row
                if pass_no == 0:
                    count[i + 1] += 1
                else:
                    xs[fill[i]] = xa + (row - ya) * slope
                    fill[i] += 1
    for i in range(n_rows):
        j0, j1 = count[i], count[i + 1]
        for j in range(j0 + 1, j1):         # insertion sort: a row has few crossings
            x, m = xs[j], j - 1
            while m >= j0 and xs[m] > x:
                xs[m + 1] = xs[m]
                m -= 1
            xs[m + 1] = x
    return first_row, count, xs


@numba.njit(cache=True, nogil=True)
def _scan(u, v, starts, lengths, view, r0, c0, cols, base, n_cells):
    """The coverage buffer: per polygon, every edge's crossings with the pixel rows
    y_low <= y < y_high it owns; per row the crossings sorted by x pair up into inside intervals
    (even-odd), +1 where one starts and -1 where it ends in a difference array whose running sum
    over the whole buffer is every canvas's coverage (an interval ending at its row's last
    column puts its -1 on the next row's first cell, where it belongs)."""
    diff = np.zeros(n_cells + 1, np.int32)
    for q in range(len(lengths)):
        w = view[q]
        first_row, count, xs = _row_crossings(u, v, starts[q], lengths[q])
        for i in range(len(count) - 1):
            line = base[w] + (first_row + i - r0[w]) * cols[w]        # the row's first cell
            for j in range(count[i], count[i + 1] - 1, 2):
                lo = int(np.ceil(xs[j])) - c0[w]
                hi = int(np.ceil(xs[j + 1])) - c0[w]                  # exclusive
                if lo < hi:
                    diff[line + lo] += 1
                    diff[line + hi] -= 1
    covered = np.empty(n_cells, np.bool_)
    total = 0
    for i in range(n_cells):
        total += diff[i]
        covered[i] = total > 0
    return covered


@numba.njit(cache=True, nogil=True)
def _scan_pooled(u, v, starts, lengths, view, r0, c0, rows, cols, S, base, n_px):
    """`_scan`'s coverage pooled into S x S blocks (`pool_half_covered`), without the fine
    buffer: every polygon's inside intervals per fine row (as `_scan` finds them) are gathered
    row by row, each row's merged into their union, and each block counts the fine cells of
    its S rows that the union covers (the whole blocks an interval spans through a difference
    array, the partly covered ones at its two ends directly): O(crossings + blocks), not
    O(fine cells). `rows`, `cols`, `r0`, `c0`: the fine canvases (multiples of S); `base`: the
    pooled buffer's view offsets."""
    n_views = len(r0)
    row_base = np.zeros(n_views + 1, np.int64)         # each view's fine rows, numbered on
    for w in range(n_views):
        row_base[w + 1] = row_base[w] + rows[w]
    bound = 0                                          # crossings, at most
    for q in range(len(lengths)):
        s, n = starts[q], lengths[q]
        for k in range(s, s + n):
            nk = k + 1 if k + 1 < s + n else s
            bound += max(int(np.ceil(max(v[k], v[nk]))) - int(np.ceil(min(v[k], v[nk]))), 0)
    key = np.empty(bound // 2 + 1, np.int64)
    ilo = np.empty(bound // 2 + 1, np.int64)
    ihi = np.empty(bound // 2 + 1, np.int64)
    m = 0
    for q in range(len(lengths)):
        w = view[q]
        first_row, count, xs = _row_crossings(u, v, starts[q], lengths[q])
        for i in range(len(count) - 1):
            for j in range(count[i], count[i + 1] - 1, 2):
                lo = int(np.ceil(xs[j])) - c0[w]
                hi = int(np.ceil(xs[j + 1])) - c0[w]                  # exclusive
                if lo < hi:
                    key[m] = row_base[w] + first_row + i - r0[w]
                    ilo[m] = lo
                    ihi[m] = hi
                    m += 1
    # the intervals bucketed by fine row
    n_fine = row_base[n_views]
    at = np.zeros(n_fine + 1, np.int64)
    for t in range(m):
        at[key[t] + 1] += 1
    for r in range(n_fine):
        at[r + 1] += at[r]
    put = at[:n_fine].copy()
    blo = np.empty(m, np.int64)
    bhi = np.empty(m, np.int64)
    for t in range(m):
        p = put[key[t]]
        blo[p] = ilo[t]
        bhi[p] = ihi[t]
        put[key[t]] += 1
    out = np.zeros(n_px, np.bool_)
    widest = 0
    for w in range(n_views):
        widest = max(widest, cols[w] // S)
    direct = np.zeros(widest + 1, np.int64)
    whole = np.zeros(widest + 1, np.int64)
    for w in range(n_views):
        width = cols[w] // S
        for pr in range(rows[w] // S):
            for sr in range(S):
                r = row_base[w] + pr * S + sr
                j0, j1 = at[r], at[r + 1]
                for j in range(j0 + 1, j1):     # by start (few per row)
                    x, y, mm = blo[j], bhi[j], j - 1
                    while mm >= j0 and blo[mm] > x:
                        blo[mm + 1] = blo[mm]
                        bhi[mm + 1] = bhi[mm]
                        mm -= 1
                    blo[mm + 1] = x
                    bhi[mm + 1] = y
                j = j0
                while j < j1:                   # the union, interval by interval
                    lo, hi = blo[j], bhi[j]
                    j += 1
                    while j < j1 and blo[j] <= hi:
                        hi = max(hi, bhi[j])
                        j += 1
                    p_lo, p_hi = lo // S, (hi - 1) // S
                    if p_lo == p_hi:
                        direct[p_lo] += hi - lo
                    else:
                        direct[p_lo] += S * (p_lo + 1) - lo
                        direct[p_hi] += hi - S * p_hi
                        whole[p_lo + 1] += S
                        whole[p_hi] -= S
            line = base[w] + pr * width
            run = 0
            for p in range(width):
                run += whole[p]
                out[line + p] = 2 * (run + direct[p]) >= S * S
                direct[p] = 0
                whole[p] = 0
            whole[width] = 0
    return out


def rasterise_flat(pts: np.ndarray, lengths: np.ndarray, view: np.ndarray, n_views: int,
                   max_shape: tuple[int, int] | None = None) -> list:
    """Union of flattened simple polygons, per view.

    Returns one entry per view: (mask, row0, col0) with boolean mask[j, k] = pixel
    (row0 + j, col0 + k), cropped to the covered pixels; None when no pixel centre is covered; or a
    RasterTooLarge (returned, not raised) when the view spans more than `max_shape` (rows, cols),
    found before anything is allocated. Polygons with fewer than 3 or non-finite vertices are
    ignored.
    """
    cov = coverage(pts, lengths, view, n_views, max_shape)
    results: list = [None] * n_views
    for i, shape in cov.too_large.items():
        results[i] = RasterTooLarge(shape, max_shape)
    for i in np.flatnonzero(cov.live):
        results[i] = crop(cov.canvas(i), int(cov.r0[i]), int(cov.c0[i]))
    return results


def crop(mask: np.ndarray, row0: int, col0: int):
    """(mask cropped to its True pixels, new row0, new col0), or None when none is True."""
    rr = np.flatnonzero(mask.any(axis=1))
    if len(rr) == 0:
        return None
    cc = np.flatnonzero(mask.any(axis=0))
    return mask[rr[0]:rr[-1] + 1, cc[0]:cc[-1] + 1], row0 + int(rr[0]), col0 + int(cc[0])


def pool_half_covered(fine: np.ndarray, S: int) -> np.ndarray:
    """Pixels at least half covered, from a canvas of S x S samples per pixel (shape a multiple
    of S): (rows/S, cols/S) booleans."""
    if S == 1:
        return fine
    R, C = fine.shape
    # sample rows, then sample columns, added slice by slice: numpy's sum over the two strided
    # axes of a boolean array costs several times as much (the same integer counts)
    samples = fine.view(np.uint8).reshape(R // S, S, C // S, S)
    dtype = np.uint16 if 2 * S * S < 1 << 16 else np.int64
    by_row = samples[:, 0].astype(dtype)
    for j in range(1, S):
        by_row += samples[:, j]
    counts = by_row[..., 0].copy()
    for j in range(1, S):
        counts += by_row[..., j]
    return counts * 2 >= S * S
