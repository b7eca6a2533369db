"""Range bands: split an oblique camera's image into rows that see the ground at about one range.

The thesis (section 2.1) assumes one known elevation angle phi and range r per image, so one set
of templates T(Omega) fits every target. A real oblique camera sees the ground from a few metres
below it to the horizon: a target's projected size scales with 1/r and its perspective with phi.
A range band is a run of image rows whose templates agree in scale within a tolerance (~10%),
searched with the templates of its representative ground point. Under the pinhole projection a
ground object's image size is f / depth, with depth the ground point's distance along the optical
axis (not its slant range: a nadir camera sees the whole ground plane at one depth and one scale),
so bands are cut on depth. Rows that see no ground (at or above the horizon) or only ground beyond
`max_range` (slant range) belong to no band.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from atr_ros.core.camera import CameraPose, PinholeCamera, elevation_range, ground_points

#: Columns (as fractions of the width) where each row's ground range is sampled.
SAMPLE_COLUMNS = (0.0, 0.25, 0.5, 0.75, 1.0)


class NoGroundInView(ValueError):
    """The image has no row to search: every row is at/above the horizon or beyond max_range.

    `reason` is 'above_horizon' or 'beyond_max_range' (the node counts skipped frames by it).
    """

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class RangeBand:
    """Rows [row0, row1) of the image, seen at about one range.

    `ground_point` is where the ray through the band's representative pixel (`pixel` = (u, v):
    the band's middle row, at the sampled column nearest the principal point) meets the ground;
    `phi` (radians) and `r` (metres) are the thesis' elevation angle and range of that point.
    `depth_near`, `depth_far` bound the depths (along the optical axis) of the band's sampled
    ground points: template scales in the band differ by their ratio.
    """

    row0: int
    row1: int
    pixel: tuple[float, float]
    ground_point: np.ndarray
    phi: float
    r: float
    depth_near: float
    depth_far: float

    @property
    def rows(self) -> int:
        return self.row1 - self.row0


def row_ranges(camera: PinholeCamera, pose: CameraPose, ground_height: float = 0.0):
    """Per image row, at the sampled columns: the slant range and the depth (metres, along the
    optical axis) of the ground seen there.

    Returns (H, C) slant ranges and (H, C) depths, NaN where a sample sees no ground, and the
    sampled columns (C,).
    """
    cols = np.array([f * (camera.width - 1) for f in SAMPLE_COLUMNS])
    rows = np.arange(camera.height, dtype=float)
    uu, vv = np.meshgrid(cols, rows)
    pts, ok = ground_points(camera, pose, np.stack([uu.ravel(), vv.ravel()], axis=1), ground_height)
    r = np.full(len(pts), np.nan)
    depth = np.full(len(pts), np.nan)
    if ok.any():
        r[ok] = elevation_range(pose, pts[ok])[1]
        depth[ok] = pose.world_to_camera(pts[ok])[:, 2]
    shape = (camera.height, len(cols))
    return r.reshape(shape), depth.reshape(shape), cols


def range_bands(camera: PinholeCamera, pose: CameraPose, ground_height: float = 0.0,
                max_range: float = float("inf"), tolerance: float = 0.1,
                min_rows: int = 8) -> list[RangeBand]:
    """The image's range bands, nearest rows first within each run of searchable rows.

    A row is searchable when at least one sampled column sees ground no farther than `max_range`.
    Consecutive searchable rows join a band while the band's largest sampled depth stays within
    (1 + tolerance) times its smallest, i.e. template scales (f / depth) within the tolerance. A band is never cut below `min_rows` rows (a rolled camera's single row can span
    more than the tolerance; tiny bands would cost a template bank each and find nothing).
    Raises NoGroundInView when no row is searchable, ValueError for a bad tolerance/max_range.
    """
    if not np.isfinite(tolerance) or tolerance <= 0:
        raise ValueError(f"band tolerance must be a positive number, got {tolerance}")
    if not max_range > 0:
        raise ValueError(f"max_range must be positive, got {max_range}")
    r, depth, cols = row_ranges(camera, pose, ground_height)
    sees = np.isfinite(r)
    if not sees.any():
        raise NoGroundInView("above_horizon", "the camera sees no ground: every row of the image looks "
                             "at or above the horizon (or the camera is below the ground plane)")
    in_range = sees & (r <= max_range)
    if not in_range.any():
        raise NoGroundInView("beyond_max_range", f"all the ground in view is farther than max_range = "
                             f"{max_range:g} m (nearest {np.nanmin(r):.1f} m)")
    near = np.min(np.where(in_range, depth, np.inf), axis=1)
    far = np.max(np.where(in_range, depth, -np.inf), axis=1)
    searchable = in_range.any(axis=1)
    bands: list[tuple[int, int, float, float]] = []   # row0, row1, depth_near, depth_far
    v = 0
    H = camera.height
    while v < H:
        if not searchable[v]:
            v += 1
            continue
        start, lo, hi = v, near[v], far[v]
        v += 1
        while v < H and searchable[v]:
            nlo, nhi = min(lo, near[v]), max(hi, far[v])
            if nhi > (1.0 + tolerance) * nlo and v - start >= min_rows:
                break
            lo, hi = nlo, nhi
            v += 1
        prev = bands[-1] if bands else None
        if prev is not None and prev[1] == start and v - start < min_rows:
            # a short tail (the run of searchable rows ended): join it to the band before it
            bands[-1] = (prev[0], v, min(prev[2], lo), max(prev[3], hi))
        else:
            bands.append((start, v, lo, hi))
    return [_make_band(camera, pose, ground_height, r0, r1, cols, in_range, lo, hi, max_range)
            for r0, r1, lo, hi in bands]


def _make_band(camera, pose, ground_height, row0, row1, cols, in_range, lo, hi, max_range) -> RangeBand:
    """The band [row0, row1) with its representative pixel: the band's middle row (or the row
    nearest it with an in-range sample) at the principal point's column when that pixel sees
    ground in range, else at the in-range sampled column nearest to it."""
    mid = (row0 + row1 - 1) / 2.0
    band_rows = np.arange(row0, row1)
    has = in_range[row0:row1].any(axis=1)
    row = int(band_rows[has][np.argmin(np.abs(band_rows[has] - mid))])
    u = float(np.clip(camera.cx, 0.0, camera.width - 1.0))
    pts, ok = ground_points(camera, pose, np.array([[u, float(row)]]), ground_height)
    if not ok[0] or elevation_range(pose, pts)[1][0] > max_range:
        ok_cols = np.flatnonzero(in_range[row])
        u = float(cols[ok_cols[np.argmin(np.abs(cols[ok_cols] - camera.cx))]])
        pts, _ = ground_points(camera, pose, np.array([[u, float(row)]]), ground_height)
    phi, r = elevation_range(pose, pts)
    return RangeBand(row0=int(row0), row1=int(row1), pixel=(u, float(row)), ground_point=pts[0],
                     phi=float(phi[0]), r=float(r[0]), depth_near=float(lo), depth_far=float(hi))


@dataclass(frozen=True)
class SearchTile:
    """Rows [row0, row1) x columns [col0, col1) of the image searched with the templates of one
    view: those of the ground point under `pixel` (u, v), at elevation `phi` and range `r`.
    `band` is the index of the range band the tile belongs to."""

    row0: int
    row1: int
    col0: int
    col1: int
    pixel: tuple[float, float]
    ground_point: np.ndarray
    phi: float
    r: float
    band: int

    @property
    def shape(self) -> tuple[int, int]:
        return self.row1 - self.row0, self.col1 - self.col0


def _angle_splits(lo: int, hi: int, centre: float, focal: float, max_angle: float, min_px: int) -> list[int]:
    """Cut points splitting pixels [lo, hi) into the fewest equal-angle pieces (as seen from the
    camera, about the principal point) each spanning at most `max_angle` radians, none under
    `min_px` pixels."""
    a0, a1 = math.atan((lo - 0.5 - centre) / focal), math.atan((hi - 0.5 - centre) / focal)
    n = max(1, math.ceil((a1 - a0) / max_angle - 1e-9))
    n = max(1, min(n, (hi - lo) // max(1, min_px)))
    cuts = [lo] + [int(round(centre + 0.5 + focal * math.tan(a0 + (a1 - a0) * k / n))) for k in range(1, n)] + [hi]
    return sorted(set(min(max(c, lo), hi) for c in cuts))


def search_tiles(camera: PinholeCamera, pose: CameraPose, ground_height: float = 0.0,
                 max_range: float = float("inf"), tolerance: float = 0.1,
                 view_tolerance_deg: float = 10.0, min_rows: int = 8, min_tile_px: int = 32) -> list[SearchTile]:
    """The range bands cut further into tiles whose rays differ by at most `view_tolerance_deg`
    across their columns and across their rows, so one view's templates fit the perspective of
    the whole tile (a tall target leans with the ray: at 25 degrees off the optical axis a
    1 m box shows 0.47 m of its side, while a 10-degree tile keeps the lean within ~5 degrees
    of its centre's, about 0.09 m). Neither bands nor tiles are cut below `min_tile_px` (a small
    tile costs as much overlap as a large one and gains less). A tile none of whose corners or centre sees ground
    within max_range is left out. Raises like `range_bands`."""
    if not np.isfinite(view_tolerance_deg) or view_tolerance_deg <= 0:
        raise ValueError(f"view tolerance must be a positive angle, got {view_tolerance_deg}")
    # bands are never cut below a tile's minimum either: a tile's overlap costs as much as a tall one's
    bands = range_bands(camera, pose, ground_height, max_range, tolerance, max(min_rows, min_tile_px))
    step = math.radians(view_tolerance_deg)
    cols = _angle_splits(0, camera.width, camera.cx, camera.fx, step, min_tile_px)
    rects = []
    for b_index, band in enumerate(bands):
        rows = _angle_splits(band.row0, band.row1, camera.cy, camera.fy, step, min_tile_px)
        rects += [(r0, r1, c0, c1, b_index) for r0, r1 in zip(rows, rows[1:]) for c0, c1 in zip(cols, cols[1:])]
    tiles = _make_tiles(camera, pose, ground_height, max_range, rects)
    if not tiles:
        raise NoGroundInView("beyond_max_range", f"no part of the image sees ground within max_range = "
                             f"{max_range:g} m")
    return tiles


def _make_tiles(camera, pose, ground_height, max_range, rects) -> list[SearchTile]:
    """The tiles of image rectangles (row0, row1, col0, col1, band): each one's ground point is
    where its centre's ray meets the ground, or, where that sees no ground within max_range, the
    nearest of its corners and edge midpoints that does; rectangles with none are left out. All
    rectangles' rays in one pass (the same values as one at a time: every step is per ray)."""
    if not rects:
        return []
    r = np.array([q[:4] for q in rects], float)
    r0, r1, c0, c1 = r.T
    cu, cv = (c0 + c1 - 1) / 2.0, (r0 + r1 - 1) / 2.0
    samples = np.stack([np.stack(p, axis=1) for p in (
        (cu, cv), (c0, r0), (c1 - 1, r0), (c0, r1 - 1), (c1 - 1, r1 - 1),
        (cu, r0), (cu, r1 - 1), (c0, cv), (c1 - 1, cv))], axis=1)              # (T, 9, 2)
    pts, ok = ground_points(camera, pose, samples.reshape(-1, 2), ground_height)
    phi, rng = np.full(len(pts), np.nan), np.full(len(pts), np.inf)
    if ok.any():
        phi[ok], rng[ok] = elevation_range(pose, pts[ok])
    ok &= rng <= max_range
    shape = (len(rects), 9)
    pts, ok, phi, rng = pts.reshape(*shape, 3), ok.reshape(shape), phi.reshape(shape), rng.reshape(shape)
    out = []
    for k, (row0, row1, col0, col1, band) in enumerate(rects):
        if not ok[k].any():
            continue
        i = 0 if ok[k, 0] else int(np.flatnonzero(ok[k])[np.argmin(np.hypot(*(samples[k][ok[k]] - samples[k, 0]).T))])
        out.append(SearchTile(int(row0), int(row1), int(col0), int(col1),
                              (float(samples[k, i, 0]), float(samples[k, i, 1])), pts[k, i], float(phi[k, i]),
                              float(rng[k, i]), band))
    return out


def tiles_at(camera: PinholeCamera, pose: CameraPose, tiles: list[SearchTile], ground_height: float = 0.0,
             max_range: float = float("inf")) -> list[SearchTile]:
    """The same image rectangles as `tiles` (from another, nearby pose) with their ground points,
    elevation and range seen from `pose`; rectangles that see no ground within max_range now are
    left out. Raises NoGroundInView when none is left."""
    out = _make_tiles(camera, pose, ground_height, max_range, [(t.row0, t.row1, t.col0, t.col1, t.band) for t in tiles])
    if not out:
        raise NoGroundInView("beyond_max_range", "no part of the image sees ground within "
                             f"max_range = {max_range:g} m")
    return out
