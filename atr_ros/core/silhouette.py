"""Silhouettes T(Omega) of a 3-D target model through the real camera (thesis section 2.1).

The thesis projects each target's 3-D polygon into the UAV's view and uses the binary projection
T(Omega) (1 inside the target, 0 outside) as the correlation template. Here the projection is the
camera's own: every vertex of the model, placed at its ground point with world yaw theta, goes
through the pinhole (perspective) and the plumb-bob lens distortion of `PinholeCamera`, and the
silhouette is the union of the projected faces. The whole target must lie in front of the camera
(a target reaching behind the camera's near plane has an unbounded projection and is refused).

Polygons: a convex part (every built-in primitive, and each convex connected component of a mesh
file) projects through the pinhole to the convex hull of its projected vertices, one polygon
instead of hundreds of faces; non-convex parts contribute their front faces (all faces when the
part is not a closed, consistently wound surface). Lens distortion bends the polygons' straight
edges: they are sampled every `EDGE_SAMPLE_PX` pixels before distortion (`_distort_polygons`), so
the silhouette follows the curved edges to a small fraction of a pixel.

Coverage: a pixel is inside when at least half of its area is covered, measured on a 4 x 4 grid
of sample points per pixel (`SUPERSAMPLE`). Areas are unbiased (no half-pixel growth at every edge
as a "touching pixels" rule would give), and features narrower than a pixel do not break into
dashes that change with the target's sub-pixel position. Pixel centres are at integer (u, v), the
convention of `PinholeCamera` (principal point (W-1)/2 for a centred camera) and of OpenCV.
"""
from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field

import cv2
import numba
import numpy as np
import trimesh

from atr_ros.core.camera import CameraPose, PinholeCamera
from atr_ros.core.models import TargetModel
from atr_ros.core.raster import coverage, crop, flatten, next_vertex, view_bounds
from atr_ros.core.types import Template

#: Points nearer than this (metres, along the optical axis) are behind the camera's near plane.
NEAR_PLANE = 1e-2
#: Largest silhouette (rows or columns) rendered when the caller sets no limit.
MAX_EXTENT = 4096
#: Sample points per pixel along each axis: a pixel is in the silhouette when >= half covered.
SUPERSAMPLE = 4
#: Under lens distortion, polygon edges are sampled at most this many pixels apart.
EDGE_SAMPLE_PX = 8.0
#: Faces whose outward normal lies within this angle of +z make a template's top region.
UP_CONE_DEG = 30.0
#: A top region smaller than this share of its silhouette is dropped (it cannot be told apart).
MIN_TOP_SHARE = 0.15
#: A model is walled (its body below the top region is upright walls: a box's, an upright
#: cylinder's) when this share of the area of its faces that face neither up (UP_CONE_DEG) nor
#: down lies within WALL_TILT_DEG of vertical; a sphere's is its curved limb.
WALL_SHARE = 0.9
WALL_TILT_DEG = 10.0


class SilhouetteRefused(ValueError):
    """A silhouette that cannot serve as a template: `reason` is 'too_small' (covers fewer pixels
    than the minimum, or none) or 'too_large' (larger than the allowed extent, or reaching behind
    the camera)."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class MeshPart:
    """One connected component of a model's mesh: rows [start, stop) of RenderModel.vertices."""

    start: int
    stop: int
    faces: np.ndarray      # (F, 3) indices into RenderModel.vertices, counter-clockwise from outside
    convex: bool
    closed: bool           # watertight and consistently wound: back faces can be culled


@dataclass(frozen=True)
class RenderModel:
    """A TargetModel's mesh prepared for the renderer (built once per model): all vertices in one
    array (model frame, metres), split into connected parts."""

    name: str
    vertices: np.ndarray
    parts: tuple[MeshPart, ...]
    #: (F, 3) vertex indices of the faces whose outward normal is within UP_CONE_DEG of +z
    up_faces: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.int64))
    #: whether the body below the top region is upright walls (WALL_SHARE)
    walled: bool = False

    @classmethod
    def from_model(cls, model: TargetModel) -> "RenderModel":
        return cls.from_mesh(model.name, model.mesh)

    @classmethod
    def from_mesh(cls, name: str, mesh: trimesh.Trimesh) -> "RenderModel":
        if len(mesh.faces) == 0:
            raise ValueError(f"model '{name}': mesh has no faces")
        if not np.all(np.isfinite(mesh.vertices)):
            raise ValueError(f"model '{name}': mesh has non-finite vertices")
        verts, parts, n = [], [], 0
        for comp in mesh.split(only_watertight=False) or [mesh]:
            verts.append(np.asarray(comp.vertices, dtype=float))
            parts.append(MeshPart(start=n, stop=n + len(comp.vertices),
                                  faces=np.asarray(comp.faces, dtype=np.int64) + n,
                                  convex=bool(comp.is_convex),
                                  closed=bool(comp.is_watertight and comp.is_winding_consistent)))
            n += len(comp.vertices)
        nz = np.asarray(mesh.face_normals)[:, 2]
        up = nz >= math.cos(math.radians(UP_CONE_DEG))
        # the split renumbers vertices: find each up face's corners among the parts' vertices
        allv = np.concatenate(verts)
        lookup = {tuple(np.round(v, 9)): i for i, v in enumerate(allv)}
        up_faces = np.array([[lookup[tuple(np.round(mesh.vertices[k], 9))] for k in f]
                             for f in np.asarray(mesh.faces)[up]], dtype=np.int64).reshape(-1, 3)
        walled = _walled(nz, np.asarray(mesh.area_faces), up)
        return cls(name=name, vertices=allv, parts=tuple(parts), up_faces=up_faces, walled=walled)


def _walled(nz: np.ndarray, area: np.ndarray, up: np.ndarray) -> bool:
    """Whether WALL_SHARE of the area of the faces (their normals' z `nz`, areas `area`) that
    face neither up (`up`) nor down lies within WALL_TILT_DEG of vertical."""
    side = ~up & (nz > -math.cos(math.radians(UP_CONE_DEG)))
    total = float(area[side].sum())
    upright = float(area[side & (np.abs(nz) <= math.sin(math.radians(WALL_TILT_DEG)))].sum())
    return total > 0 and upright >= WALL_SHARE * total


def yaw_matrix(theta: float) -> np.ndarray:
    """Rotation about the world +z axis by theta (0 = the model's length along +x, east)."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def window_centre(shape: tuple[int, int]) -> tuple[int, int]:
    """0-based window centre (ceil(J/2) - 1, ceil(K/2) - 1) of a J x K template: the element that
    the thesis' windowing (m = j + i - ceil(J/2), section 2.2.1) puts on image pixel (i, q)."""
    J, K = shape
    return (J + 1) // 2 - 1, (K + 1) // 2 - 1


def _pinhole_pixels(camera: PinholeCamera, p_cam: np.ndarray) -> np.ndarray:
    """Pixels of optical-frame points (..., 3) through the camera without its lens distortion."""
    z = p_cam[..., 2]
    return np.stack([camera.fx * p_cam[..., 0] / z + camera.cx, camera.fy * p_cam[..., 1] / z + camera.cy],
                    axis=-1)


def _distort_pixels(camera: PinholeCamera, uv: np.ndarray) -> np.ndarray:
    """Where undistorted (pinhole) pixels (N, 2) land through the camera's lens distortion."""
    xn = (uv[:, 0] - camera.cx) / camera.fx
    yn = (uv[:, 1] - camera.cy) / camera.fy
    return camera.project(np.stack([xn, yn, np.ones_like(xn)], axis=1))[0]


def _view_polygons(model: RenderModel, p_cam: np.ndarray, uv: np.ndarray) -> list:
    """Convex pinhole-image polygons whose union is one view's silhouette before lens
    distortion: the convex hull of each convex part's projected vertices (exact: a pinhole maps a
    convex body onto the convex hull of its projected vertices) and the faces of the other parts
    that face the camera."""
    polys = []
    for part in model.parts:
        if part.convex:
            pts = uv[part.start:part.stop]
            hull = cv2.convexHull(pts.astype(np.float32), returnPoints=False)
            if hull is not None and len(hull) >= 3:
                polys.append(pts[hull.ravel()])
            continue
        faces = part.faces
        if part.closed:  # the silhouette of a closed surface is the union of its front faces
            tri = p_cam[faces]
            normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            faces = faces[np.einsum("ij,ij->i", normal, -tri[:, 0]) > 0]
        polys.extend(uv[faces])
    return polys


def _distort_polygons(camera: PinholeCamera, pts: np.ndarray, lengths: np.ndarray):
    """Flattened pinhole polygons through the lens distortion: each edge sampled at most
    EDGE_SAMPLE_PX apart before it is distorted (distortion bends straight edges, and dents the
    edges of a convex polygon that face the image centre under barrel distortion; the rasteriser's
    even-odd rule fills such polygons exactly). The chord between samples 8 px apart stays within
    ~0.01 px of the true curve for |k1| <= 0.3. Returns (points, lengths), polygon order kept."""
    if len(lengths) == 0:
        return pts, lengths
    nxt = next_vertex(lengths)
    poly = np.repeat(np.arange(len(lengths)), lengths)
    n_seg = np.maximum(np.ceil(np.linalg.norm(pts[nxt] - pts, axis=1) / EDGE_SAMPLE_PX), 1).astype(np.int64)
    edge = np.repeat(np.arange(len(pts)), n_seg)
    k = np.arange(len(edge)) - np.repeat(np.cumsum(n_seg) - n_seg, n_seg)
    samples = pts[edge] + (k / n_seg[edge])[:, None] * (pts[nxt[edge]] - pts[edge])  # in order round
    return _distort_pixels(camera, samples), np.bincount(poly[edge], minlength=len(lengths))


def render_silhouettes(model: RenderModel, camera: PinholeCamera, pose: CameraPose,
                       ground_point: np.ndarray, yaws, min_pixels: int = 1,
                       max_shape: tuple[int, int] | None = None, azimuths=None,
                       supersample: int = SUPERSAMPLE) -> list:
    """T(Omega) of `model` standing at `ground_point` (world, its footprint centre) at each world
    yaw in `yaws`, seen by `camera` at `pose`: the binary silhouette (pixels at least half covered,
    on a `supersample` x `supersample` grid per pixel; 1 = pixel centres), cropped to its J x K
    bounding box. All yaws are projected and rasterised together.

    `Template.offset` = (d_row, d_col) goes from the window centre (`window_centre`) to the
    (sub-pixel) pixel where `ground_point` projects, so a correlation peak whose window centre is
    at (i, q) puts the target's footprint centre at (i + d_row, q + d_col). `Template.azimuth` is
    the matching entry of `azimuths` when given, else the yaw.

    Returns one entry per yaw: a Template, or a SilhouetteRefused (returned, not raised) when fewer
    than `min_pixels` pixels are covered, when the extent exceeds `max_shape` (rows, cols; default
    MAX_EXTENT square), or when part of the target reaches behind the camera's near plane. Raises
    ValueError when the ground point itself is behind the camera.
    """
    g = np.asarray(ground_point, dtype=float).reshape(3)
    gc = pose.world_to_camera(g)[0]
    if not gc[2] > NEAR_PLANE:
        raise ValueError(f"ground point {g.tolist()} is behind the camera (depth {gc[2]:.3g} m)")
    S = int(supersample)
    if S < 1:
        raise ValueError(f"supersample must be a positive integer, got {supersample!r}")
    yaws = [float(y) for y in yaws]
    azimuths = yaws if azimuths is None else [float(a) for a in azimuths]
    limit = max_shape or (MAX_EXTENT, MAX_EXTENT)
    n = len(yaws)
    out: list = [None] * n
    world = np.einsum("yij,nj->yni", np.stack([yaw_matrix(y) for y in yaws]), model.vertices) + g
    p_cam = (world - pose.t) @ pose.R                                   # (Y, N, 3) optical frame
    in_front = np.all(p_cam[:, :, 2] > NEAR_PLANE, axis=1)
    for y in np.flatnonzero(~in_front):
        out[y] = SilhouetteRefused("too_large", f"'{model.name}' reaches behind the camera's near plane: "
                                   f"its projection is unbounded")
    uv = _pinhole_pixels(camera, np.where(in_front[:, None, None], p_cam, 1.0))
    polys, view = [], []
    for y in np.flatnonzero(in_front):
        vp = _view_polygons(model, p_cam[y], uv[y])
        polys += vp
        view += [y] * len(vp)
    if len(model.up_faces):         # views n + y: the up-facing faces alone (the top region)
        for y in np.flatnonzero(in_front):
            tri = list(uv[y][model.up_faces])
            polys += tri
            view += [n + y] * len(tri)
    pts, lengths = flatten(polys)
    view = np.asarray(view, dtype=np.int64)
    if camera.distorted:
        pts, lengths = _distort_polygons(camera, pts, lengths)
    # refuse oversized views (in whole pixels) before the fine grid is allocated
    u_min, u_max, v_min, v_max = view_bounds(pts, lengths, view, 2 * n)
    with np.errstate(invalid="ignore"):
        rows, cols = np.floor(v_max) - np.ceil(v_min) + 1, np.floor(u_max) - np.ceil(u_min) + 1
    big = np.isfinite(rows[:n]) & ((rows[:n] > limit[0]) | (cols[:n] > limit[1]))
    for y in np.flatnonzero(big):
        out[y] = SilhouetteRefused("too_large", f"'{model.name}' silhouette spans {int(rows[y])} x "
                                   f"{int(cols[y])} px, more than the allowed {limit[0]} x {limit[1]}")
    if big.any():
        big = np.concatenate([big, big])        # a view's top region goes with it
        keep = ~big[view]
        pts, lengths, view = pts[np.repeat(keep, lengths)], lengths[keep], view[keep]
    # sample j of pixel p sits at p - 1/2 + (j + 1/2)/S: integer S*p + j on the fine grid, and
    # canvases aligned to multiples of S pool into whole pixels
    fine = S * (pts + 0.5) - 0.5 if S > 1 else pts
    cov = coverage(fine, lengths, view, 2 * n, align=S, pooled=True)       # whole pixels, half covered
    uv_g = camera.project(gc[None, :])[0][0]
    need = max(1, int(min_pixels))
    for y in range(n):
        if out[y] is not None:
            continue
        cropped = crop(cov.canvas(y), int(cov.r0[y]), int(cov.c0[y])) if cov.live[y] else None
        mask, row0, col0 = (None, 0, 0) if cropped is None else cropped
        count = 0 if mask is None else int(mask.sum())
        if count < need:
            out[y] = SilhouetteRefused("too_small", f"'{model.name}' silhouette covers {count} px, "
                                       f"fewer than the minimum {need}")
            continue
        wr, wc = window_centre(mask.shape)
        m = mask.astype(np.float32)
        m.flags.writeable = False  # templates are shared between cache hits
        out[y] = Template(mask=m, azimuth=azimuths[y],
                          offset=(float(uv_g[1] - (row0 + wr)), float(uv_g[0] - (col0 + wc))),
                          top=_top_region(cov, n + y, mask, row0, col0),
                          surface=Surface(model, camera, pose, g, yaws[y], m, (row0, col0)))
    return out


class Surface:
    """Where one silhouette came from (the model, the camera and its pose, the ground point and
    yaw it was placed at, the mask and its top-left pixel), so its surface normals can be found
    when first asked: rendering them for every template would cost more than the silhouettes,
    and only templates at competing candidates need them (`atr_ros.core.contrast.shaded_fit`).
    It keeps the view, not the projected vertices, so a cached bank holds little per template."""

    __slots__ = ("_model", "_camera", "_pose", "_ground_point", "_yaw", "_mask", "_origin", "_normals", "_lock")

    def __init__(self, model: RenderModel, camera: PinholeCamera, pose: CameraPose, ground_point: np.ndarray,
                 yaw: float, mask: np.ndarray, origin: tuple[int, int]):
        self._model, self._camera, self._pose = model, camera, pose
        self._ground_point, self._yaw, self._mask, self._origin = ground_point, float(yaw), mask, origin
        self._normals = None
        self._lock = threading.Lock()

    @property
    def walled(self) -> bool:
        """Whether the model's body below its top region is upright walls (RenderModel.walled)."""
        return self._model.walled

    @property
    def normals(self) -> np.ndarray:
        """(J, K, 3) float32, read-only: per silhouette pixel the unit outward normal (optical
        frame) of the nearest face seen through the pixel centre; zero where no face covers the
        centre (a pixel at least half covered whose centre is not) and outside the silhouette."""
        with self._lock:
            if self._normals is None:
                # the vertices exactly as render_silhouettes placed them
                world = np.einsum("ij,nj->ni", yaw_matrix(self._yaw), self._model.vertices) + self._ground_point
                p_cam = (world - self._pose.t) @ self._pose.R
                self._normals = surface_normals(self._model, self._camera, p_cam, self._mask, self._origin)
            return self._normals


def surface_normals(model: RenderModel, camera: PinholeCamera, p_cam: np.ndarray, mask: np.ndarray,
                    origin: tuple[int, int]) -> np.ndarray:
    """Per pixel of `mask` (whose element (0, 0) is image pixel `origin` = (row, col)) the unit
    outward normal of the nearest face whose projection covers the pixel centre: every face that
    faces the camera (all faces of an open part, turned towards it) is rasterised at the pixel
    centres of its bounding box, depth-tested by 1/z interpolated across the face (exact under
    perspective). `p_cam`: the model's vertices in the optical frame, where the normals are given
    (one rotation from the world's for the whole template, which a fit with a free light direction
    absorbs). Lens distortion moves the vertices, not the faces' straight edges (faces are small)."""
    J, K = mask.shape
    out = np.zeros((J, K, 3), np.float32)
    faces = np.concatenate([p.faces for p in model.parts])
    closed = np.concatenate([np.full(len(p.faces), p.closed) for p in model.parts])
    tri = p_cam[faces]                                                   # (F, 3, 3)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    facing = np.einsum("ij,ij->i", normal, -tri[:, 0])
    keep = (facing > 0) | ~closed
    tri, normal, facing = tri[keep], normal[keep], facing[keep]
    normal = normal * np.where(facing < 0, -1.0, 1.0)[:, None]           # an open part's back side
    length = np.linalg.norm(normal, axis=1)
    good = length > 0
    tri, normal, length = tri[good], normal[good], length[good]
    if not len(tri):
        out.flags.writeable = False
        return out
    uv = camera.project(tri.reshape(-1, 3))[0].reshape(-1, 3, 2) - np.array([origin[1], origin[0]], float)
    _nearest_faces(uv, np.ascontiguousarray(tri[:, :, 2]), (normal / length[:, None]).astype(np.float32),
                   np.ascontiguousarray(mask > 0), out)
    out.flags.writeable = False
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _nearest_faces(uv, z, unit_normal, mask, out):
    """`surface_normals`' rasterisation: each face (image corners uv (F, 3, 2) as col, row on the
    mask's grid, depths z (F, 3)) at the pixel centres of its bounding box inside the mask, by its
    barycentric weights (a centre on an edge counts, within 1e-9), the nearest face (largest 1/z
    interpolated across it; of equal ones the first) writing its unit normal into `out`."""
    J, K = mask.shape
    best = np.full((J, K), -np.inf)
    for f in range(uv.shape[0]):
        ax, ay = uv[f, 0, 0], uv[f, 0, 1]
        bx, by = uv[f, 1, 0], uv[f, 1, 1]
        cx, cy = uv[f, 2, 0], uv[f, 2, 1]
        area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
        if area == 0:
            continue
        c_lo = max(int(np.ceil(min(ax, bx, cx) - 1e-9)), 0)
        r_lo = max(int(np.ceil(min(ay, by, cy) - 1e-9)), 0)
        c_hi = min(int(np.floor(max(ax, bx, cx) + 1e-9)), K - 1)
        r_hi = min(int(np.floor(max(ay, by, cy) + 1e-9)), J - 1)
        for row in range(r_lo, r_hi + 1):
            py = float(row)
            for col in range(c_lo, c_hi + 1):
                if not mask[row, col]:
                    continue
                px = float(col)
                w0 = ((cx - bx) * (py - by) - (cy - by) * (px - bx)) / area
                w1 = ((ax - cx) * (py - cy) - (ay - cy) * (px - cx)) / area
                w2 = ((bx - ax) * (py - ay) - (by - ay) * (px - ax)) / area
                if w0 < -1e-9 or w1 < -1e-9 or w2 < -1e-9:
                    continue
                inv_depth = w0 / z[f, 0] + w1 / z[f, 1] + w2 / z[f, 2]
                if inv_depth > best[row, col]:
                    best[row, col] = inv_depth
                    out[row, col, 0] = unit_normal[f, 0]
                    out[row, col, 1] = unit_normal[f, 1]
                    out[row, col, 2] = unit_normal[f, 2]


def _top_region(cov, view: int, mask: np.ndarray, row0: int, col0: int):
    """The top region of a silhouette (`mask` at pixel (row0, col0)) from the pixel coverage of
    its up-facing faces, on the mask's own grid; None when it covers under MIN_TOP_SHARE of it."""
    if not cov.live[view]:
        return None
    fine = cov.canvas(view)
    tr0, tc0 = int(cov.r0[view]), int(cov.c0[view])
    top = np.zeros(mask.shape, bool)
    r_a, r_b = max(row0, tr0), min(row0 + mask.shape[0], tr0 + fine.shape[0])
    c_a, c_b = max(col0, tc0), min(col0 + mask.shape[1], tc0 + fine.shape[1])
    if r_a < r_b and c_a < c_b:
        top[r_a - row0:r_b - row0, c_a - col0:c_b - col0] = fine[r_a - tr0:r_b - tr0, c_a - tc0:c_b - tc0]
    top &= mask.astype(bool)
    if top.sum() < MIN_TOP_SHARE * mask.sum():
        return None
    top.flags.writeable = False
    return top


def render_silhouette(model: RenderModel, camera: PinholeCamera, pose: CameraPose,
                      ground_point: np.ndarray, yaw: float, min_pixels: int = 1,
                      max_shape: tuple[int, int] | None = None) -> Template:
    """One silhouette (see `render_silhouettes`); raises SilhouetteRefused instead of returning it."""
    result = render_silhouettes(model, camera, pose, ground_point, [yaw], min_pixels, max_shape)[0]
    if isinstance(result, SilhouetteRefused):
        raise result
    return result
