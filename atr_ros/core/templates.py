"""TemplateBank: the templates T(Omega) of every target class for one view (thesis 2.1, 3.1, 3.2).

The thesis writes Omega = {theta, phi, r}: the target's azimuth theta is unknown and searched over,
its elevation angle phi and range r are known from the UAV's pose and the terrain. For each
ground point the bank renders every model's silhouette at azimuth steps through the real camera
(`atr_ros.core.silhouette`), drops the azimuths the model's symmetry or the pixel grid make
redundant, and caches the result by a quantised view geometry.

View geometry and cache key
---------------------------
A silhouette depends on the camera intrinsics and on the camera's pose relative to the target
(6 degrees of freedom), not on where in the world that happens. One degree of freedom is exact to
factor out: turning the camera *and* the target together about the vertical through the ground
point leaves the image unchanged. The bank therefore measures the view in a canonical frame:

* beta: the world yaw of the ground direction that appears straight "up" in the image at the
  target (the ground line in the plane of the ray and the image's -v direction). The canonical
  frame is the world turned by -beta about the ground point, so "up" in the image is +x there.
  Templates are rendered at canonical (relative) yaws psi_k = k * step and labelled with world
  azimuth theta_k = psi_k + beta, exactly: this is the thesis' "azimuth relative to the UAV".
* the remaining five degrees of freedom, quantised into the key:

  - (u, v): pixel where the ground point projects, in cells of `pixel_cell` px (default 16);
  - phi: elevation, in steps of `angle_step_deg` (default 1 degree);
  - r: slant range, geometrically in steps of (1 + `range_ratio`) (default 2 %);
  - b: the camera's bearing from the ground point in the canonical frame, in steps of
    `angle_step_deg` / cos(phi) so that each step moves the line of sight by at most
    `angle_step_deg` (at nadir the bearing has no effect and has a single bin);
  - the camera intrinsics (K, distortion, image size).

On a miss the bank renders through the real camera at the key's representative geometry (the
cell and bin centres) and reuses the result for every view with that key. A UAV flying straight
at constant altitude and attitude keeps every ground point it searches at a fixed pixel, phi, r
and b: all hits. Turning changes only beta: still hits, with the azimuth labels following.

Error bound of a cached template (against a fresh render of the actual geometry): the view
differs by at most +-1 % in scale, +-0.5 degree in line of sight for phi and for b, and a camera
rotation of at most pixel_cell / sqrt(2) / f about its centre (which moves the image of the target
but changes its shape only to second order: by pixel_cell/sqrt(2)/f * tan(off-axis angle), under
2 % at the corner of a 60-degree lens). For a silhouette extending s px from its footprint centre
the boundary moves by at most ~(0.01 + 2 * 0.0087 + 0.02) * s px: under 0.5 px for s <= 10, about
1 px for s = 25. Measured over 60 random views (oblique to nadir, f = 400..1200 px, with and
without barrel distortion, templates up to 158 px across), a cached template placed by its offset
differs from the fresh render only in pixels within 1 px of a boundary, and in at most 40 % of the
boundary pixels (the test suite checks this on 10 random views). `TemplateBank.view_key` exposes the key: a key
change is a geometry change that matters.
"""
from __future__ import annotations

import itertools
import math
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from atr_ros.core.camera import CameraPose, PinholeCamera, elevation_range
from atr_ros.core.detector_params import SPECS as DETECTOR_SPECS
from atr_ros.core.models import TargetModel
from atr_ros.core.silhouette import (NEAR_PLANE, RenderModel, SilhouetteRefused, render_silhouette,
                                     render_silhouettes)
from atr_ros.core.types import ClassTemplates, Template

_UP_CAM = np.array([0.0, -1.0, 0.0])   # image "up" (-v) in the optical frame
AZIMUTH_STEP = DETECTOR_SPECS["azimuth_step_deg"]
#: Serial numbers of banks: a layout key names the bank whose rendering it keys.
_BANK_SERIALS = itertools.count(1)


@dataclass(frozen=True)
class ViewGeometry:
    """The view of one ground point, in the canonical frame described in the module docstring.

    u, v: pixel of the ground point; phi: elevation (rad); r: slant range (m); beta: world yaw of
    the image's "up" ground direction at the point (rad); bearing: the camera's bearing from the
    point in the canonical frame (rad, (-pi, pi]).
    """

    u: float
    v: float
    phi: float
    r: float
    beta: float
    bearing: float


@dataclass(frozen=True)
class ViewKey:
    """Quantised view geometry: equal keys share their templates (see the module docstring)."""

    camera: PinholeCamera
    cell: tuple[int, int]      # (u // pixel_cell, v // pixel_cell)
    phi_bin: int               # round(phi / angle_step)
    range_bin: int             # round(log(r) / log(1 + range_ratio))
    bearing_bin: int           # round(b / (2 pi / bearing_bins)) mod bearing_bins
    bearing_bins: int


@dataclass
class BankStats:
    """Cache diagnostics: lookups that hit/missed, silhouettes rasterised, entries evicted,
    classes refused (too small/large), and the wall time spent rendering."""

    hits: int = 0
    misses: int = 0
    renders: int = 0
    evictions: int = 0
    refused: int = 0
    render_seconds: float = 0.0

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True)
class _Canonical:
    """One class's templates in the canonical frame: relative yaws, masks, offsets; `layouts`
    holds what the search makes of these masks (`atr_ros.core.search.LayoutCache`) for as long
    as the bank keeps them."""

    yaws: tuple[float, ...]
    templates: tuple[Template, ...]
    refused: str | None
    dropped: int
    layouts: dict = field(default_factory=dict, compare=False, repr=False)


def view_geometry(camera: PinholeCamera, pose: CameraPose, ground_point) -> ViewGeometry:
    """The canonical view geometry of a ground point (world, on the terrain under a target).

    Raises ValueError for a non-finite point, a point at or above the camera's horizon (the camera
    not above it) or one behind the camera.
    """
    g = np.asarray(ground_point, dtype=float).reshape(-1)
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        raise ValueError(f"ground point must be 3 finite numbers, got {np.asarray(ground_point).tolist()}")
    return view_geometries(camera, pose, g[None, :])[0]


def view_geometries(camera: PinholeCamera, pose: CameraPose, ground_points: np.ndarray) -> list[ViewGeometry]:
    """`view_geometry` of each of some ground points ((N, 3), finite), the same values as one at a
    time: each point is taken to the camera frame on its own (a batched product rounds
    differently), every other step is per point. Raises ValueError like `view_geometry` for the
    first point at or above the horizon or behind the camera."""
    g = np.asarray(ground_points, dtype=float).reshape(-1, 3)
    if not len(g):
        return []
    above = np.flatnonzero(~(pose.t[2] - g[:, 2] > 0))
    if len(above):
        raise ValueError(f"ground point {g[above[0]].tolist()} is at or above the horizon: the camera "
                         f"(z = {pose.t[2]:.3g} m) is not above it")
    g_cam = np.concatenate([pose.world_to_camera(p) for p in g])
    behind = np.flatnonzero(~(g_cam[:, 2] > NEAR_PLANE))
    if len(behind):
        raise ValueError(f"ground point {g[behind[0]].tolist()} is behind the camera "
                         f"(depth {g_cam[behind[0], 2]:.3g} m)")
    uv = camera.project(g_cam)[0]
    phi, r = elevation_range(pose, g)
    sight = ((g - pose.t) / r[:, None]).tolist()    # line of sight, world
    rel = (pose.t - g).tolist()
    w0, w1, w2 = (pose.R @ _UP_CAM).tolist()        # image "up", world
    out = []
    for (u, v), p, rng, (d0, d1, d2), (x, y, _) in zip(uv.tolist(), phi.tolist(), r.tolist(), sight, rel):
        k = w2 / d2                                 # the ground direction that appears "up" (d2 < 0)
        beta = math.atan2(w1 - k * d1, w0 - k * d0)
        c, s = math.cos(beta), math.sin(beta)
        out.append(ViewGeometry(u, v, p, rng, beta, math.atan2(-s * x + c * y, c * x + s * y)))
    return out


def canonical_pose(camera: PinholeCamera, u: float, v: float, phi: float, r: float,
                   bearing: float) -> CameraPose:
    """The camera pose, in the canonical frame with the ground point at the origin, that sees the
    origin at pixel (u, v) from elevation phi, range r and bearing `bearing`, with the ground +x
    direction appearing straight "up" in the image there (the inverse of `view_geometry`)."""
    cp = math.cos(phi)
    position = r * np.array([cp * math.cos(bearing), cp * math.sin(bearing), math.sin(phi)])
    d_w = -position / r
    d_c = camera.rays(np.array([[u, v]]))[0]
    k = float(_UP_CAM @ d_c)                   # cos of the angle between the ray and image "up"
    cx = float(d_w[0])
    alpha = math.sqrt(max(1.0 - k * k, 0.0) / max(1.0 - cx * cx, 1e-12))
    w_w = alpha * np.array([1.0, 0.0, 0.0]) + (k - alpha * cx) * d_w
    M_c = np.stack([d_c, _UP_CAM, np.cross(d_c, _UP_CAM)], axis=1)
    M_w = np.stack([d_w, w_w, np.cross(d_w, w_w)], axis=1)
    U, _, Vt = np.linalg.svd(M_w @ np.linalg.inv(M_c))  # re-orthonormalise rounding
    return CameraPose(U @ Vt, position)


def wrap_azimuth(angle: float, period: float) -> float:
    """An azimuth modulo the model's yaw symmetry period (period 0: any yaw, reported as 0)."""
    return float(angle % period) if period > 0 else 0.0


def wrap_azimuths(angles: np.ndarray, period: float) -> np.ndarray:
    """`wrap_azimuth` of each of an array of azimuths (the same values: numpy's float remainder
    is Python's)."""
    return np.mod(angles, period) if period > 0 else np.zeros_like(angles)


class TemplateBank:
    """Templates of every target class for a view, cached by quantised view geometry.

    `for_view(camera, pose, ground_point)` returns one ClassTemplates per model (class_id = model
    index; thresholds t1, t2 from the model's `thresholds` or the defaults; templates ordered by
    azimuth). A model with yaw symmetry S (TargetModel.symmetry) is rendered at
    ceil(S / step) evenly spaced azimuths over [0, S) (one when S = 0), and an azimuth whose mask
    and offset (within 0.5 px) equal its predecessor's is dropped. Templates covering fewer than
    `min_pixels` pixels, or larger than the image, are dropped; a class left with none has an empty
    `templates` list and `meta['refused']` says why (the detector skips it for that view).

    `meta` of each ClassTemplates: view_key, phi, r, beta (see the module docstring), refused,
    dropped (templates dropped for size), cached (whether this lookup was a cache hit), and
    layout_key = (this bank's serial number, view_key, class_id): the search keeps the layout of
    the masks by it (`atr_ros.core.search.LayoutCache`), and takes masks under such a key as the
    renderer's own (valid 0/1 arrays, frozen); layout_slot, where it keeps it: a dict of the
    bank's entry, so the layout and its caches go when the bank lets the view go.
    """

    def __init__(self, models: list[TargetModel], azimuth_step_deg: float = 10.0, cache_size: int = 64, *,
                 angle_step_deg: float = 1.0, range_ratio: float = 0.02, pixel_cell: int = 16,
                 min_pixels: int = 8):
        if not models:
            raise ValueError("TemplateBank needs at least one target model")
        azimuth_step_deg = AZIMUTH_STEP.coerce(azimuth_step_deg)     # the detector parameter's own limits
        for name, val, lo, hi in (("angle_step_deg", angle_step_deg, 0.0, 10.0),
                                  ("range_ratio", range_ratio, 0.0, 0.5)):
            if not (isinstance(val, (int, float)) and math.isfinite(val) and lo < val <= hi):
                raise ValueError(f"{name} must be in ({lo:g}, {hi:g}], got {val!r}")
        for name, val in (("cache_size", cache_size), ("pixel_cell", pixel_cell), ("min_pixels", min_pixels)):
            if not (isinstance(val, int) and val >= 1):
                raise ValueError(f"{name} must be a positive integer, got {val!r}")
        self.models = list(models)
        self.azimuth_step = math.radians(azimuth_step_deg)
        self.cache_size = cache_size
        self.angle_step = math.radians(angle_step_deg)
        self.range_ratio = float(range_ratio)
        self.pixel_cell = pixel_cell
        self.min_pixels = min_pixels
        self._render_models = [RenderModel.from_model(m) for m in self.models]
        self._yaws = [self.relative_yaws(m) for m in self.models]
        self._cache: OrderedDict[ViewKey, list[_Canonical]] = OrderedDict()
        self._lock = threading.Lock()   # a node may look up from several callback threads
        self.stats = BankStats()
        self.serial = next(_BANK_SERIALS)

    # -- geometry -------------------------------------------------------------------------
    def relative_yaws(self, model: TargetModel) -> list[float]:
        """Azimuths (relative to the view's beta) rendered for a model: evenly spaced over its
        symmetry period, no more than one azimuth step apart."""
        period = model.symmetry
        if period <= 0:
            return [0.0]
        n = max(1, math.ceil(period / self.azimuth_step - 1e-9))
        return [k * period / n for k in range(n)]

    def view_key(self, camera: PinholeCamera, pose: CameraPose, ground_point) -> ViewKey:
        """The cache key of a view: equal keys share templates; a key change is a geometry change
        that matters. Raises ValueError like `view_geometry`."""
        return self._quantise(camera, view_geometry(camera, pose, ground_point))

    def _quantise(self, camera: PinholeCamera, geo: ViewGeometry) -> ViewKey:
        phi_bin = max(1, int(round(geo.phi / self.angle_step)))
        phi_q = min(phi_bin * self.angle_step, math.pi / 2)
        # bins of the bearing: each moves the line of sight by at most angle_step at this phi
        lowest = max(phi_q - self.angle_step / 2, 0.0)
        n_b = max(1, math.ceil(2 * math.pi * math.cos(lowest) / self.angle_step - 1e-9))
        b_bin = int(round(geo.bearing / (2 * math.pi / n_b))) % n_b
        return ViewKey(camera=camera,
                       cell=(int(math.floor(geo.u / self.pixel_cell)), int(math.floor(geo.v / self.pixel_cell))),
                       phi_bin=phi_bin,
                       range_bin=int(round(math.log(geo.r) / math.log1p(self.range_ratio))),
                       bearing_bin=b_bin, bearing_bins=n_b)

    def representative_pose(self, key: ViewKey) -> CameraPose:
        """The canonical-frame camera pose (ground point at the origin) a key is rendered at."""
        return canonical_pose(key.camera,
                              (key.cell[0] + 0.5) * self.pixel_cell, (key.cell[1] + 0.5) * self.pixel_cell,
                              min(key.phi_bin * self.angle_step, math.pi / 2),
                              (1.0 + self.range_ratio) ** key.range_bin,
                              key.bearing_bin * 2 * math.pi / key.bearing_bins)

    # -- templates ------------------------------------------------------------------------
    def _max_shape(self, camera: PinholeCamera) -> tuple[int, int]:
        return int(camera.height), int(camera.width)

    def silhouette(self, model: TargetModel, camera: PinholeCamera, pose: CameraPose,
                   ground_point, azimuth: float) -> Template:
        """One uncached render of `model` at `ground_point` with world yaw `azimuth` (radians),
        through the actual camera and pose. Raises ValueError for a ground point the camera cannot
        see, SilhouetteRefused (a ValueError) for a silhouette under `min_pixels` or larger than
        the image."""
        view_geometry(camera, pose, ground_point)  # validates the point
        rm = next((r for m, r in zip(self.models, self._render_models) if m is model), None)
        rm = rm or RenderModel.from_model(model)
        self.stats.renders += 1
        return render_silhouette(rm, camera, pose, ground_point, azimuth, self.min_pixels,
                                 self._max_shape(camera))

    def _render_key(self, key: ViewKey) -> list[_Canonical]:
        t0 = time.perf_counter()
        pose = self.representative_pose(key)
        origin = np.zeros(3)
        out = []
        for rm, yaws in zip(self._render_models, self._yaws):
            kept_yaws, kept, refusals, dropped = [], [], {}, 0
            self.stats.renders += len(yaws)
            rendered = render_silhouettes(rm, key.camera, pose, origin, yaws, self.min_pixels,
                                          self._max_shape(key.camera))
            for yaw, t in zip(yaws, rendered):
                if isinstance(t, SilhouetteRefused):
                    refusals.setdefault(t.reason, str(t))
                    dropped += 1
                    continue
                if kept and _same(kept[-1], t):
                    continue
                kept_yaws.append(yaw)
                kept.append(t)
            if len(kept) > 1 and _same(kept[-1], kept[0]):
                kept_yaws.pop()  # the period wraps round: the last one equals the first
                kept.pop()
            refused = None
            if not kept:
                refused = "; ".join(refusals.values()) or "no silhouette"
                self.stats.refused += 1
            out.append(_Canonical(tuple(kept_yaws), tuple(kept), refused, dropped))
        self.stats.render_seconds += time.perf_counter() - t0
        return out

    def for_view(self, camera: PinholeCamera, pose: CameraPose, ground_point) -> list[ClassTemplates]:
        """ClassTemplates of every model for targets standing at `ground_point` (see the class
        docstring). Raises ValueError for a ground point at/above the horizon or behind the
        camera."""
        geo = view_geometry(camera, pose, ground_point)
        key = self._quantise(camera, geo)
        with self._lock:
            entry = self._cache.get(key)
            hit = entry is not None
            if hit:
                self.stats.hits += 1
                self._cache.move_to_end(key)
            else:
                self.stats.misses += 1
                entry = self._render_key(key)
                self._cache[key] = entry
                while len(self._cache) > self.cache_size:
                    self._cache.popitem(last=False)
                    self.stats.evictions += 1
        result = []
        for class_id, (model, canon) in enumerate(zip(self.models, entry)):
            period = model.symmetry if model.symmetry > 0 else 0.0
            templates = [Template(mask=t.mask, azimuth=wrap_azimuth(yaw + geo.beta, period), offset=t.offset,
                                  top=t.top, surface=t.surface)
                         for yaw, t in zip(canon.yaws, canon.templates)]
            result.append(ClassTemplates(
                class_id=class_id, name=model.name, templates=templates,
                meta={"view_key": key, "layout_key": (self.serial, key, class_id), "layout_slot": canon.layouts,
                      "phi": geo.phi, "r": geo.r,
                      "beta": geo.beta, "refused": canon.refused, "dropped": canon.dropped, "cached": hit}))
        return result

    def clear_cache(self) -> None:
        with self._lock:
            self._cache.clear()


def _same(a: Template, b: Template) -> bool:
    """Identical masks and offsets within half a pixel: the detector cannot tell them apart."""
    return (a.mask.shape == b.mask.shape and np.array_equal(a.mask, b.mask)
            and abs(a.offset[0] - b.offset[0]) < 0.5 and abs(a.offset[1] - b.offset[1]) < 0.5)
