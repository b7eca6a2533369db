"""A vectorised z-buffer triangle rasteriser in numpy.

Triangles arrive as screen coordinates (u = column, v = row; pixel centres at integers, as
`PinholeCamera` projects) with inverse depths 1/z at their corners. A pixel is covered when
its centre lies inside the triangle (edge functions); 1/z is affine in screen space, so
interpolating it with screen barycentrics is exact, and the nearest surface is the one with
the largest 1/z. Every (triangle, pixel-in-its-bounding-box) pair is generated at once with
`np.repeat`, in chunks that bound the memory, so the cost is numpy's, not Python's.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Upper bound on (triangle, pixel) pairs examined per chunk.
CHUNK_PAIRS = 1 << 20


@dataclass
class Fragments:
    """The covered pixels of one chunk: triangle index, pixel (px, py), 1/z, barycentrics."""

    tri: np.ndarray
    px: np.ndarray
    py: np.ndarray
    w: np.ndarray
    b: np.ndarray     # (P, 3) screen-space barycentric weights of the triangle's corners


def fragments(u: np.ndarray, v: np.ndarray, w: np.ndarray, bounds: np.ndarray,
              chunk_pairs: int = CHUNK_PAIRS):
    """Yield `Fragments` for triangles with screen corners (T, 3) u, v, inverse depths (T, 3) w,
    each clipped to its own inclusive pixel rectangle bounds (T, 4) = x0, y0, x1, y1."""
    if len(u) == 0:
        return
    x0 = np.maximum(np.ceil(u.min(axis=1)), bounds[:, 0]).astype(np.int64)
    x1 = np.minimum(np.floor(u.max(axis=1)), bounds[:, 2]).astype(np.int64)
    y0 = np.maximum(np.ceil(v.min(axis=1)), bounds[:, 1]).astype(np.int64)
    y1 = np.minimum(np.floor(v.max(axis=1)), bounds[:, 3]).astype(np.int64)
    nx = np.maximum(x1 - x0 + 1, 0)
    ny = np.maximum(y1 - y0 + 1, 0)
    area2 = (u[:, 1] - u[:, 0]) * (v[:, 2] - v[:, 0]) - (u[:, 2] - u[:, 0]) * (v[:, 1] - v[:, 0])
    count = nx * ny
    keep = np.flatnonzero((count > 0) & (np.abs(area2) > 1e-12))
    if len(keep) == 0:
        return
    cum = np.cumsum(count[keep])
    start = 0
    while start < len(keep):
        base = cum[start - 1] if start else 0
        stop = int(np.searchsorted(cum, base + chunk_pairs, side="right"))
        stop = max(stop, start + 1)     # one huge triangle still goes, alone
        ids = keep[start:stop]
        yield from _chunk(ids, u, v, w, x0, y0, nx, count, area2)
        start = stop


def _chunk(ids, u, v, w, x0, y0, nx, count, area2):
    c = count[ids]
    total = int(c.sum())
    tri = np.repeat(ids, c)
    first = np.repeat(np.cumsum(c) - c, c)
    local = np.arange(total, dtype=np.int64) - first
    nxt = nx[tri]
    px = x0[tri] + local % nxt
    py = y0[tri] + local // nxt
    fx = px.astype(np.float64)
    fy = py.astype(np.float64)
    ut, vt = u[tri], v[tri]
    # Edge function of the edge opposite each corner; divided by the signed area they are
    # the barycentric weights, all >= 0 inside whatever the winding.
    inv = 1.0 / area2[tri]
    b0 = ((ut[:, 1] - fx) * (vt[:, 2] - fy) - (ut[:, 2] - fx) * (vt[:, 1] - fy)) * inv
    b1 = ((ut[:, 2] - fx) * (vt[:, 0] - fy) - (ut[:, 0] - fx) * (vt[:, 2] - fy)) * inv
    b2 = 1.0 - b0 - b1
    eps = -1e-9
    inside = (b0 >= eps) & (b1 >= eps) & (b2 >= eps)
    if not inside.any():
        return
    tri, px, py = tri[inside], px[inside], py[inside]
    b = np.stack([b0[inside], b1[inside], b2[inside]], axis=1)
    wi = np.einsum("ij,ij->i", b, w[tri])
    yield Fragments(tri=tri, px=px, py=py, w=wi, b=b)


class DepthBuffer:
    """Keeps, per pixel, the fragment with the largest 1/z (the nearest surface)."""

    def __init__(self, width: int, height: int):
        self.width, self.height = int(width), int(height)
        n = self.width * self.height
        self.w = np.zeros(n, np.float64)
        self.tri = np.full(n, -1, np.int64)
        self.b = np.zeros((n, 3), np.float64)

    def add(self, f: Fragments) -> None:
        ok = (f.px >= 0) & (f.px < self.width) & (f.py >= 0) & (f.py < self.height)
        if not ok.all():
            f = Fragments(f.tri[ok], f.px[ok], f.py[ok], f.w[ok], f.b[ok])
        if len(f.tri) == 0:
            return
        pix = f.py * self.width + f.px
        np.maximum.at(self.w, pix, f.w)
        win = np.flatnonzero(f.w >= self.w[pix])
        # Ties (a pixel centre on a shared edge) go to the last fragment, explicitly, so the
        # triangle and its barycentrics always come from the same fragment.
        _, last = np.unique(pix[win][::-1], return_index=True)
        sel = win[len(win) - 1 - last]
        self.tri[pix[sel]] = f.tri[sel]
        self.b[pix[sel]] = f.b[sel]
