"""Templates from 3-D models (atr_ros.core.silhouette, atr_ros.core.templates)."""
import math
import time

import cv2
import numpy as np
import pytest

from atr_ros.core.camera import CameraPose, PinholeCamera, ground_points, project_world
from atr_ros.core.models import TargetModel, build_model, load_targets
from atr_ros.core.raster import RasterTooLarge, rasterise_polygons
from atr_ros.core.silhouette import RenderModel, SilhouetteRefused, render_silhouettes, window_centre, yaw_matrix
from atr_ros.core.templates import TemplateBank, canonical_pose, view_geometries, view_geometry
from atr_ros.paths import config_path

BARREL = (-0.28, 0.09, 0.0012, -0.0008, -0.01)


@pytest.fixture(scope="module")
def models():
    return load_targets(config_path("targets.yaml"))


def camera(dist=(0.0,) * 5, f=800.0):
    return PinholeCamera(f, f, 319.5, 239.5, 640, 480, dist)


def box(lx, ly, lz, name="b"):
    return build_model({"name": name, "shape": "box", "size": [lx, ly, lz]})


def l_prism_model() -> TargetModel:
    """A closed non-convex mesh (an L-shaped prism) as a mesh file would give it."""
    from test_models import l_prism
    mesh = l_prism(1.0, 1.5, shift=(-1.5, -1.0))
    return TargetModel(name="ell", shape="mesh", mesh=mesh, symmetry=2 * math.pi)


def render(model, cam, pose, g, yaw, supersample=4):
    out = render_silhouettes(RenderModel.from_model(model), cam, pose, g, [yaw], supersample=supersample)[0]
    assert not isinstance(out, SilhouetteRefused), out
    return out


def origin_of(t, footprint_rc):
    """Top-left image pixel of template t placed so its footprint centre is at footprint_rc:
    the window centre sits at the nearest integer pixel to footprint - offset."""
    wr, wc = window_centre(t.shape)
    return int(round(footprint_rc[0] - t.offset[0])) - wr, int(round(footprint_rc[1] - t.offset[1])) - wc


def raycast(model, cam, pose, g, yaw, r0, c0, shape):
    """Independent reference: pixel (r0 + j, c0 + k) is inside when the ray through its centre
    (camera.rays: undistorted) hits a face of the mesh (Moller-Trumbore), nothing shared with the
    renderer but the camera model."""
    V = model.mesh.vertices @ yaw_matrix(yaw).T + g
    F = model.mesh.faces
    v0, e1, e2 = V[F[:, 0]], V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]
    rr, cc = np.mgrid[r0:r0 + shape[0], c0:c0 + shape[1]]
    d = cam.rays(np.stack([cc.ravel(), rr.ravel()], axis=1).astype(float)) @ pose.R.T
    hit = np.zeros(len(d), bool)
    for s in range(0, len(d), 2048):
        D = d[s:s + 2048, None, :]
        p = np.cross(D, e2[None])
        det = np.einsum("ptk,tk->pt", p, e1)
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        tv = pose.t - v0
        u = np.einsum("ptk,tk->pt", p, tv) * inv
        q = np.cross(tv, e1)
        v = np.einsum("pk,tk->pt", D[:, 0], q) * inv
        t = np.einsum("tk,tk->t", e2, q)[None] * inv
        hit[s:s + 2048] = np.any(ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0), axis=1)
    return hit.reshape(shape)


def in_window(t, row0, col0, r0, c0, shape):
    out = np.zeros(shape, bool)
    out[row0 - r0:row0 - r0 + t.shape[0], col0 - c0:col0 - c0 + t.shape[1]] = t.mask > 0
    return out


def fresh_origin(t, cam, pose, g):
    uv = project_world(cam, pose, np.asarray(g)[None])[0][0]
    wr, wc = window_centre(t.shape)
    row0, col0 = uv[1] - t.offset[0] - wr, uv[0] - t.offset[1] - wc
    assert abs(row0 - round(row0)) < 1e-6 and abs(col0 - round(col0)) < 1e-6
    return int(round(row0)), int(round(col0))


# -- the error bounds' numbers--------------------------------------------------------------------
def test_box_at_nadir_has_the_projected_area():
    """Nadir view of a box centred under the camera: its silhouette is its top face, at distance
    h - box_height, so the area is f^2 w l / (h - box_height)^2 (f^2 w l / h^2 for a thin box)."""
    f, h = 800.0, 50.0
    cam = camera(f=f)
    pose = CameraPose.looking_down([0.3, -0.2, h], 90.0, 20.0)
    g = np.array([0.3, -0.2, 0.0])
    for lz, expected in ((0.05, f * f * 10 * 6 / h ** 2), (5.0, f * f * 10 * 6 / (h - 5.0) ** 2)):
        for yaw in (0.0, 0.35, 1.2):
            area = render(box(10.0, 6.0, lz), cam, pose, g, yaw).count
            assert area == pytest.approx(expected, rel=0.03)
            assert area == pytest.approx(expected, rel=0.01)  # in fact within 1 %
    # the tall box is 23 % larger than the ground-level formula: perspective, not orthographic
    assert render(box(10.0, 6.0, 5.0), cam, pose, g, 0.0).count > 1.2 * f * f * 60 / h ** 2


def test_sphere_at_nadir_is_a_disk_of_the_projected_radius():
    """A sphere of radius R resting on the ground, centre at distance D = h - R below the camera,
    is seen under the half-angle asin(R / D): an image disk of radius f R / sqrt(D^2 - R^2)."""
    f, h, R = 800.0, 40.0, 2.0
    cam = camera(f=f)
    pose = CameraPose.looking_down([0.0, 0.0, h], 90.0, 0.0)
    t = render(build_model({"name": "s", "shape": "sphere", "radius": R}), cam, pose, [0, 0, 0.0], 0.0)
    D = h - R
    expected = f * R / math.sqrt(D * D - R * R)           # 42.2 px (f R / h would say 40.0)
    assert math.sqrt(t.count / math.pi) == pytest.approx(expected, abs=1.0)
    rows, cols = np.nonzero(t.mask)
    wr, wc = window_centre(t.shape)
    centre = (wr + t.offset[0], wc + t.offset[1])      # the footprint centre is the disk's centre
    radius = np.hypot(rows - centre[0], cols - centre[1])
    assert radius.max() == pytest.approx(expected, abs=1.0)
    assert t.shape[0] == pytest.approx(2 * expected, abs=2) and t.shape[1] == pytest.approx(2 * expected, abs=2)


def test_square_box_repeats_every_90_degrees_rectangle_every_180():
    cam = camera(BARREL)
    pose = CameraPose.looking_down([0.0, -60.0, 50.0], 40.0, 10.0)
    g = ground_points(cam, pose, np.array([[260.3, 330.7]]))[0][0]
    for theta in (0.1, 0.6, 1.3):
        a = render(box(3.0, 3.0, 1.5), cam, pose, g, theta)
        b = render(box(3.0, 3.0, 1.5), cam, pose, g, theta + math.pi / 2)
        assert a.shape == b.shape and np.array_equal(a.mask, b.mask) and np.allclose(a.offset, b.offset)
        c = render(box(5.0, 2.0, 1.5), cam, pose, g, theta)
        d = render(box(5.0, 2.0, 1.5), cam, pose, g, theta + math.pi)
        assert np.array_equal(c.mask, d.mask)
        e = render(box(5.0, 2.0, 1.5), cam, pose, g, theta + math.pi / 2)
        assert e.shape != c.shape or not np.array_equal(c.mask, e.mask)   # a rectangle is not square


def test_symmetry_sets_the_azimuths_rendered(models):
    models = models + [box(5.0, 2.0, 1.5, name="crate")]
    bank = TemplateBank(models)
    cam = camera()
    pose = CameraPose.looking_down([0.0, 0.0, 40.0], 60.0, 0.0)
    g = ground_points(cam, pose, np.array([[cam.cx, cam.cy]]))[0][0]
    out = bank.for_view(cam, pose, g)
    counts = {c.name: len(c.templates) for c in out}
    assert counts == {"box": 9, "sphere": 1, "truck": 36, "tank": 36, "tractor": 36, "crate": 18}
    assert [c.class_id for c in out] == list(range(6))
    # azimuths one step apart, covering the symmetry period exactly once
    az = sorted(t.azimuth for t in out[0].templates)
    assert all(0 <= a < math.pi / 2 for a in az)
    assert np.allclose(np.diff(az), math.radians(10.0))
    # the sphere's single template matches its silhouette at any other yaw to a few boundary pixels
    sphere = out[1].templates[0]
    for yaw in (0.3, 1.0, 2.5):
        other = bank.silhouette(models[1], cam, pose, g, yaw)
        assert abs(other.shape[0] - sphere.shape[0]) <= 1 and abs(other.shape[1] - sphere.shape[1]) <= 1
        assert other.count == pytest.approx(sphere.count, rel=0.03)


# -- rendering through the real camera ---------------------------------------------------------
@pytest.mark.parametrize("which", ["truck", "tank", "tractor", "ell"])
def test_silhouette_matches_ray_casting_through_a_distorted_camera(models, which):
    """Pixel-centre sampling (supersample=1) against an independent ray cast, oblique view with
    barrel distortion, target off the image centre: only pixels whose centre lies within a
    hair of a (curved) edge may differ."""
    model = l_prism_model() if which == "ell" else next(m for m in models if m.name == which)
    cam = camera(BARREL, f=700.0)
    pose = CameraPose.looking_down([3.0, -2.0, 22.0], 38.0, 15.0)
    g = ground_points(cam, pose, np.array([[480.2, 371.6]]))[0][0]
    t = render(model, cam, pose, g, 0.7, supersample=1)
    row0, col0 = fresh_origin(t, cam, pose, g)
    r0, c0, shape = row0 - 2, col0 - 2, (t.shape[0] + 4, t.shape[1] + 4)
    ref = raycast(model, cam, pose, g, 0.7, r0, c0, shape)
    mine = in_window(t, row0, col0, r0, c0, shape)
    assert ref.sum() > 400                              # a real target, not a speck
    assert np.sum(ref != mine) <= 3                       # measured: 0-2 of 3,000-13,000 pixels
    # and the default (>= half of each pixel covered) agrees with it to boundary pixels
    t4 = render(model, cam, pose, g, 0.7)
    r4, c4 = fresh_origin(t4, cam, pose, g)
    big = np.zeros((shape[0] + 8, shape[1] + 8), bool)
    big[r4 - r0 + 4:r4 - r0 + 4 + t4.shape[0], c4 - c0 + 4:c4 - c0 + 4 + t4.shape[1]] = t4.mask > 0
    diff = big[4:-4, 4:-4] != ref
    assert np.sum(diff) < 0.1 * ref.sum()
    assert abs(int(t4.count) - int(ref.sum())) < 0.03 * ref.sum()


def test_convex_hull_and_face_by_face_paths_agree(models):
    truck = next(m for m in models if m.name == "truck")
    fast = RenderModel.from_model(truck)
    slow = RenderModel(fast.name, fast.vertices,
                       tuple(type(p)(p.start, p.stop, p.faces, False, p.closed) for p in fast.parts))
    cam = camera()
    pose = CameraPose.looking_down([0.0, 0.0, 35.0], 50.0, 0.0)
    g = ground_points(cam, pose, np.array([[300.4, 260.9]]))[0][0]
    yaws = np.radians([0.0, 33.0, 90.0, 145.0])
    for a, b in zip(render_silhouettes(fast, cam, pose, g, yaws), render_silhouettes(slow, cam, pose, g, yaws)):
        assert a.shape == b.shape and np.array_equal(a.mask, b.mask) and a.offset == b.offset


def test_lens_distortion_scales_the_silhouette_by_its_local_jacobian(models):
    """The same truck on the same ground point, seen through a lens with and without barrel
    distortion: the area ratio is the determinant of the distortion's Jacobian there (~0.8 near
    the corner, ~1 at the centre), and each template's offset finds its own footprint pixel."""
    truck = next(m for m in models if m.name == "truck")
    pose = CameraPose.looking_down([0.0, 0.0, 60.0], 90.0, 0.0)
    plain, dist = camera(), camera(BARREL)
    for px in ([590.0, 440.0], [620.0, 460.0], [330.0, 250.0]):
        g = ground_points(plain, pose, np.array([px]))[0][0]
        a, b = render(truck, plain, pose, g, 0.4), render(truck, dist, pose, g, 0.4)
        xy = (np.array(px) - [plain.cx, plain.cy]) / plain.fx
        eps = 1e-5
        pts = np.array([[xy[0], xy[1], 1], [xy[0] + eps, xy[1], 1], [xy[0], xy[1] + eps, 1]])
        d = dist.project(pts)[0]
        jac = np.linalg.det(np.stack([d[1] - d[0], d[2] - d[0]]) / (eps * plain.fx))
        assert b.count / a.count == pytest.approx(jac, abs=0.02)
        for t, cam in ((a, plain), (b, dist)):
            fresh_origin(t, cam, pose, g)                 # asserts window centre + offset = footprint
    assert jac == pytest.approx(1.0, abs=1e-3) and b.count / a.count < 1.01


# -- offsets ---------------------------------------------------------------------------------------
def test_offset_maps_the_window_centre_onto_the_footprint_centre():
    """A tall box seen obliquely: its silhouette rises above the footprint in the image, and
    window centre + offset is the pixel where the footprint centre projects (the centre of the
    box's bottom face, which is the centroid of that face's projected corners)."""
    cam = camera(BARREL)
    pose = CameraPose.looking_down([0.0, -40.0, 30.0], 30.0, 0.0)
    g = ground_points(cam, pose, np.array([[350.6, 300.2]]))[0][0]
    model = box(2.0, 2.0, 6.0)
    t = render(model, cam, pose, g, 0.3)
    wr, wc = window_centre(t.shape)
    row0, col0 = fresh_origin(t, cam, pose, g)
    foot = (row0 + wr + t.offset[0], col0 + wc + t.offset[1])
    uv = project_world(cam, pose, g[None])[0][0]
    assert foot == pytest.approx((uv[1], uv[0]), abs=1e-9)
    corners = np.array([[x, y, 0.0] for x in (-1, 1) for y in (-1, 1)]) @ yaw_matrix(0.3).T + g
    cuv = project_world(cam, pose, corners)[0]
    assert np.allclose(cuv.mean(axis=0), uv, atol=0.5)   # centre of the footprint's projection
    assert t.offset[0] > 0.25 * t.shape[0]               # the box stands up, above its footprint
    rows, cols = np.nonzero(t.mask)
    assert rows.mean() + row0 < foot[0] - 5


# -- the cache ----------------------------------------------------------------------------------
def boundary_only(a, a_origin, b, b_origin):
    """(n differing pixels, n boundary pixels of b, all differing pixels within 1 px of a boundary
    of either mask) for masks a, b placed at their image origins."""
    r0, c0 = min(a_origin[0], b_origin[0]) - 2, min(a_origin[1], b_origin[1]) - 2
    r1 = max(a_origin[0] + a.shape[0], b_origin[0] + b.shape[0]) + 2
    c1 = max(a_origin[1] + a.shape[1], b_origin[1] + b.shape[1]) + 2
    A = np.zeros((r1 - r0, c1 - c0), np.uint8)
    B = A.copy()
    A[a_origin[0] - r0:a_origin[0] - r0 + a.shape[0], a_origin[1] - c0:a_origin[1] - c0 + a.shape[1]] = a.mask
    B[b_origin[0] - r0:b_origin[0] - r0 + b.shape[0], b_origin[1] - c0:b_origin[1] - c0 + b.shape[1]] = b.mask
    k = np.ones((3, 3), np.uint8)
    edge_a = cv2.dilate(A, k) != cv2.erode(A, k)
    edge_b = cv2.dilate(B, k) != cv2.erode(B, k)
    diff = A != B
    return int(diff.sum()), int((B - cv2.erode(B, k)).sum()), bool(np.all((edge_a | edge_b)[diff]))


def test_cached_templates_differ_from_fresh_renders_only_at_the_boundary(models):
    """Across random views (oblique to nadir, lenses with and without distortion, anywhere in the
    image), every template the bank returns, placed by its offset at the footprint pixel, differs
    from a fresh render of the actual geometry only in pixels within 1 px of a boundary, and in
    fewer than half of the boundary pixels."""
    rng = np.random.default_rng(7)
    n_checked = 0
    for trial in range(10):
        f = rng.uniform(500, 1100)
        cam = camera(BARREL if trial % 2 else (0.0,) * 5, f=f)
        pose = CameraPose.looking_down([rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(40, 150)],
                                       rng.uniform(30, 90), rng.uniform(0, 360))
        uv = np.round([[rng.uniform(40, 600), rng.uniform(40, 440)]])
        g = ground_points(cam, pose, uv)[0][0]
        bank = TemplateBank(models)
        for model, ct in zip(models, bank.for_view(cam, pose, g)):
            for t in ct.templates[::4]:
                fresh = bank.silhouette(model, cam, pose, g, t.azimuth)
                fp = (uv[0][1], uv[0][0])
                n_diff, n_edge, ok = boundary_only(t, origin_of(t, fp), fresh, fresh_origin(fresh, cam, pose, g))
                assert ok, (trial, model.name, t.azimuth)
                assert n_diff <= 0.5 * n_edge
                n_checked += 1
    assert n_checked > 150


def test_straight_flight_hits_the_cache_and_turning_relabels_azimuths(models):
    bank = TemplateBank(models[2:])                       # truck, tank, tractor
    cam = camera(BARREL)
    pixel = np.array([[cam.cx, 300.0]])
    first = None
    for k in range(20):                                  # 20 frames, 8 m apart, heading 60 deg
        pos = np.array([8.0 * k * math.sin(math.radians(60)), 8.0 * k * math.cos(math.radians(60)), 120.0])
        pose = CameraPose.looking_down(pos, 50.0, 60.0)
        out = bank.for_view(cam, pose, ground_points(cam, pose, pixel)[0][0])
        first = first or out
    assert bank.stats.misses == 1 and bank.stats.hits == 19 and bank.stats.renders == 108
    assert out[0].meta["view_key"] == first[0].meta["view_key"] and out[0].meta["cached"]
    # the same flight after a 30 degree turn: still hits, every azimuth 30 degrees on
    pose = CameraPose.looking_down([0.0, 0.0, 120.0], 50.0, 30.0)
    turned = bank.for_view(cam, pose, ground_points(cam, pose, pixel)[0][0])
    assert bank.stats.misses == 1
    for a, b in zip(first, turned):
        for ta, tb in zip(a.templates, b.templates):
            assert tb.mask is ta.mask and tb.offset == ta.offset
            # compass heading 60 -> 30 deg is a +30 deg turn in ENU yaw (counter-clockwise)
            d = (tb.azimuth - ta.azimuth - math.radians(30.0)) % (2 * math.pi)
            assert min(d, 2 * math.pi - d) < 1e-9
    # climbing 5 % changes the range bin: a new key, a new render
    pose = CameraPose.looking_down([0.0, 0.0, 126.0], 50.0, 60.0)
    key = bank.view_key(cam, pose, ground_points(cam, pose, pixel)[0][0])
    assert key != first[0].meta["view_key"]
    bank.for_view(cam, pose, ground_points(cam, pose, pixel)[0][0])
    assert bank.stats.misses == 2 and bank.stats.renders == 216


def test_cache_is_least_recently_used_and_bounded(models):
    bank = TemplateBank(models[:1], cache_size=2)
    cam = camera()
    pose = CameraPose.looking_down([0.0, 0.0, 50.0], 90.0, 0.0)
    pts = ground_points(cam, pose, np.array([[100.0, 100.0], [300.0, 100.0], [500.0, 100.0]]))[0]
    for i in (0, 1, 0, 2, 0, 1):
        bank.for_view(cam, pose, pts[i])
    s = bank.stats
    assert (s.misses, s.hits, s.evictions) == (4, 2, 2)  # 1 evicted at the 2nd miss of a 3rd key


def test_canonical_decomposition_reproduces_the_view():
    """view_geometry and canonical_pose are inverse: the actual pose turned by -beta about the
    ground point is rebuilt from (u, v, phi, r, bearing) alone."""
    rng = np.random.default_rng(11)
    cam = camera(BARREL)
    for _ in range(20):
        pose = CameraPose.looking_down([rng.uniform(-9, 9), rng.uniform(-9, 9), rng.uniform(20, 200)],
                                       rng.uniform(20, 90), rng.uniform(0, 360))
        roll = yaw_matrix(rng.uniform(-0.4, 0.4))        # about the optical axis
        pose = CameraPose(pose.R @ roll, pose.t)
        g = ground_points(cam, pose, np.array([[rng.uniform(0, 639), rng.uniform(0, 479)]]))[0][0]
        geo = view_geometry(cam, pose, g)
        rebuilt = canonical_pose(cam, geo.u, geo.v, geo.phi, geo.r, geo.bearing)
        Rz = yaw_matrix(-geo.beta)
        assert np.allclose(rebuilt.R, Rz @ pose.R, atol=1e-9)
        assert np.allclose(rebuilt.t, Rz @ (pose.t - g), atol=1e-7)


def test_view_geometries_of_many_points_equal_each_points_own():
    """The detector takes every tile's view geometry in one pass: the same values, to the last bit,
    as each point's alone (the camera-frame product is taken point by point for that)."""
    rng = np.random.default_rng(5)
    cam = camera(BARREL)
    for _ in range(40):
        pose = CameraPose.looking_down([rng.uniform(-9, 9), rng.uniform(-9, 9), rng.uniform(20, 200)],
                                       rng.uniform(20, 90), rng.uniform(0, 360))
        pose = CameraPose(pose.R @ yaw_matrix(rng.uniform(-0.4, 0.4)), pose.t)
        pts, ok = ground_points(cam, pose, np.column_stack([rng.uniform(0, 639, 24), rng.uniform(0, 479, 24)]))
        pts = pts[ok]
        together = view_geometries(cam, pose, pts)
        assert len(together) == len(pts)
        assert together == [view_geometries(cam, pose, p[None, :])[0] for p in pts]
        assert together == [view_geometry(cam, pose, p) for p in pts]
    pose = CameraPose.looking_down([0.0, 0.0, 50.0], 30.0, 0.0)
    assert view_geometries(cam, pose, np.zeros((0, 3))) == []
    with pytest.raises(ValueError, match="behind the camera"):
        view_geometries(cam, pose, np.array([[0.0, 10.0, 0.0], [0.0, -100.0, 0.0]]))


# -- refusals ---------------------------------------------------------------------------------
def test_ground_points_the_camera_cannot_see_are_refused(models):
    bank = TemplateBank(models)
    cam = camera()
    pose = CameraPose.looking_down([0.0, 0.0, 50.0], 30.0, 0.0)
    for g, message in (([0.0, 100.0, 60.0], "horizon"), ([0.0, 100.0, 50.0], "horizon"),
                       ([0.0, -100.0, 0.0], "behind the camera"), ([0.0, float("nan"), 0.0], "finite"),
                       ([1.0, 2.0], "3 finite numbers")):
        with pytest.raises(ValueError, match=message):
            bank.for_view(cam, pose, g)
        with pytest.raises(ValueError, match=message):
            bank.silhouette(models[0], cam, pose, g, 0.0)


def test_far_targets_are_refused_and_near_identical_azimuths_dropped(models):
    bank = TemplateBank(models, min_pixels=10)
    cam = camera()
    pose = CameraPose.looking_down([0.0, 0.0, 400.0], 90.0, 0.0)
    out = bank.for_view(cam, pose, [0.0, 0.0, 0.0])       # a 2 m box is 4 x 4 px from 400 m
    by = {c.name: c for c in out}                         # a 1.6 m sphere 3 x 3 px
    assert by["sphere"].templates == [] and "fewer than the minimum 10" in by["sphere"].meta["refused"]
    assert by["box"].meta["refused"] is None
    assert 1 <= len(by["box"].templates) < 9              # square box: identical neighbours merged
    for c in out:
        ts = c.templates
        for a, b in zip(ts, ts[1:] + ts[:1] if len(ts) > 1 else []):
            assert a.shape != b.shape or not np.array_equal(a.mask, b.mask) or \
                max(abs(a.offset[0] - b.offset[0]), abs(a.offset[1] - b.offset[1])) >= 0.5
    assert bank.stats.refused == 1
    with pytest.raises(SilhouetteRefused, match="fewer than the minimum") as err:
        bank.silhouette(models[1], cam, pose, [0.0, 0.0, 0.0], 0.0)
    assert err.value.reason == "too_small"


def test_targets_too_large_or_reaching_behind_the_camera_are_refused(models):
    bank = TemplateBank(models)
    cam = camera()
    pose = CameraPose.looking_down([0.0, 0.0, 2.0], 90.0, 0.0)      # below the 3.1 m truck's roof
    out = bank.for_view(cam, pose, [0.0, 0.0, 0.0])
    truck = next(c for c in out if c.name == "truck")
    assert truck.templates == [] and "reaches behind the camera" in truck.meta["refused"]
    pose = CameraPose.looking_down([0.0, 0.0, 9.0], 90.0, 0.0)      # above it, but wider than the image
    with pytest.raises(SilhouetteRefused, match="more than the allowed 480 x 640") as err:
        bank.silhouette(models[2], cam, pose, [0.0, 0.0, 0.0], 0.0)
    assert err.value.reason == "too_large"


def test_bank_arguments(models):
    for bad in (dict(azimuth_step_deg=0.0), dict(azimuth_step_deg=float("nan")), dict(azimuth_step_deg=200.0),
                dict(cache_size=0), dict(pixel_cell=2.5), dict(range_ratio=-0.1), dict(min_pixels=0)):
        with pytest.raises(ValueError):
            TemplateBank(models, **bad)
    with pytest.raises(ValueError, match="at least one"):
        TemplateBank([])
    mine = [box(2, 2, 1, "a"), build_model({"name": "b", "shape": "box", "size": [2, 2, 1],
                                              "thresholds": {"t1": 0.6}})]
    bank = TemplateBank(mine, azimuth_step_deg=30.0)
    out = bank.for_view(camera(), CameraPose.looking_down([0, 0, 30.0], 90, 0), [0, 0, 0])
    assert [len(c.templates) for c in out] == [3, 3]       # 0, 30, 60 deg over a 90 deg period


# -- the rasteriser --------------------------------------------------------------------------
def test_pooling_the_samples_counts_each_pixel_s_samples():
    """`pool_half_covered`: a pixel is in when at least half of its S x S samples are."""
    from atr_ros.core.raster import pool_half_covered
    rng = np.random.default_rng(3)
    for S, (R, C) in [(1, (5, 7)), (2, (8, 6)), (3, (9, 12)), (4, (40, 28)), (5, (15, 10))]:
        fine = rng.random((R, C)) < rng.random()
        counts = np.array([[fine[i * S:(i + 1) * S, j * S:(j + 1) * S].sum() for j in range(C // S)]
                           for i in range(R // S)])
        got = pool_half_covered(fine, S)
        assert got.dtype == bool and np.array_equal(got, counts * 2 >= S * S)


@pytest.mark.parametrize("S", [1, 2, 3, 4])
def test_pooled_coverage_is_the_fine_coverage_pooled(S):
    """`coverage(pooled=True)` (each fine row's intervals merged and counted into whole pixels)
    gives `pool_half_covered` of the fine coverage, canvas by canvas: overlapping polygons of one
    view (a union, not a sum), concave and self-crossing ones (even-odd), vertices on sample
    centres (the top-left rule), empty views."""
    from atr_ros.core.raster import coverage, flatten, pool_half_covered
    rng = np.random.default_rng(20 + S)
    for _ in range(40):
        n_views = int(rng.integers(1, 6))
        polys, view = [], []
        for w in range(n_views):
            for _ in range(int(rng.integers(0, 5))):
                n = int(rng.integers(3, 9))
                centre, radius = rng.uniform(0, 60, 2) * S, rng.uniform(1, 25, n) * S
                angle = np.sort(rng.uniform(0, 2 * np.pi, n)) if rng.random() < 0.7 else rng.uniform(0, 2 * np.pi, n)
                pts = np.stack([centre[0] + radius * np.cos(angle), centre[1] + radius * np.sin(angle)], 1)
                polys.append(np.round(pts) if rng.random() < 0.3 else pts)
                view.append(w)
        if not polys:
            continue
        pts, lengths = flatten(polys)
        fine = coverage(pts, lengths, np.array(view), n_views, align=S)
        pooled = coverage(pts, lengths, np.array(view), n_views, align=S, pooled=True)
        assert np.array_equal(fine.live, pooled.live)
        for w in np.flatnonzero(fine.live):
            assert (pooled.r0[w], pooled.c0[w]) == (fine.r0[w] // S, fine.c0[w] // S)
            assert np.array_equal(pooled.canvas(w), pool_half_covered(fine.canvas(w), S))


def test_rasteriser_samples_pixel_centres_with_the_top_left_rule():
    sq = np.array([[-0.4, -0.4], [2.4, -0.4], [2.4, 1.4], [-0.4, 1.4]])   # centres (0..2, 0..1)
    exact = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]])    # edges through centres
    tri_a, tri_b = exact[[0, 1, 2]], exact[[0, 2, 3]]                      # the same square, split
    thin = np.array([[0.1, 0.0], [0.9, 0.0], [0.9, 5.0], [0.1, 5.0]])     # between two centres
    # a non-convex L (clockwise): 3 x 1 plus 1 x 1 above its left end, 4 px exactly
    ell = np.array([[0, 0], [0, 2], [1, 2], [1, 1], [3, 1], [3, 0]], float) - 0.5
    res = rasterise_polygons([[sq], [exact], [tri_a, tri_b], [thin], [sq + 100.0, sq], [ell]])
    mask, row0, col0 = res[0]
    assert (row0, col0) == (0, 0) and mask.shape == (2, 3) and mask.all()
    for r in res[1:3]:     # edges on centres: top and left edges own them, exact area 2, no crack
        mask, row0, col0 = r
        assert (row0, col0) == (0, 0) and mask.shape == (1, 2) and mask.all()
    assert res[3] is None                                # covers no pixel centre
    mask, row0, col0 = res[4]
    assert (row0, col0) == (0, 0) and mask.shape == (102, 103) and mask.sum() == 12
    mask, row0, col0 = res[5]
    assert (row0, col0) == (0, 0) and mask.astype(int).tolist() == [[1, 1, 1], [1, 0, 0]]
    refused = rasterise_polygons([[sq * 100], [sq]], max_shape=(50, 50))
    assert isinstance(refused[0], RasterTooLarge) and refused[0].shape == (180, 280)
    assert refused[1][0].shape == (2, 3)


def test_half_covered_pixels_are_in_the_silhouette():
    """supersample 4: a pixel is in when >= 8 of its 16 sample points are covered. A flat 3 x 1 m
    plate at 10 m under an f = 100 px camera is 30 x 10 px; moved a quarter pixel it stays
    30 x 10 px, where pixel-centre sampling of a shape whose edges fall on centres would not."""
    cam = PinholeCamera(100.0, 100.0, 50.0, 50.0, 101, 101)
    pose = CameraPose.looking_down([0.0, 0.0, 10.0], 90.0, 0.0)
    plate = box(3.0, 1.0, 1e-6)
    for shift in (0.0, 0.0025, 0.0049):                   # metres: 0, 1/40 and ~1/20 px
        t = render(plate, cam, pose, [0.05 + shift, 0.05, 0.0], 0.0)
        assert t.shape == (10, 30) and t.count == 300


def test_rendering_36_azimuths_of_3_classes_takes_tens_of_ms(models):
    bank = TemplateBank(models[2:])
    cam = camera(BARREL)
    pose = CameraPose.looking_down([0.0, 0.0, 120.0], 50.0, 30.0)
    g = ground_points(cam, pose, np.array([[cam.cx, 300.0]]))[0][0]
    bank.for_view(cam, pose, g)                           # warm-up (imports, caches of numpy)
    times = []
    for _ in range(3):
        bank.clear_cache()
        t0 = time.perf_counter()
        out = bank.for_view(cam, pose, g)
        times.append(time.perf_counter() - t0)
    assert sum(len(c.templates) for c in out) == 108
    print(f"\n3 classes x 36 azimuths, cold: {1000 * min(times):.1f} ms")
    assert min(times) < 1.0                               # generous: ~40 ms on a 2-core laptop


@pytest.mark.parametrize("f,h,R", [(800.0, 60.0, 0.8), (1200.0, 100.0, 1.5), (600.0, 30.0, 0.5)])
def test_sphere_disk_radius_is_f_R_over_h_within_a_pixel(f, h, R):
    """The silhouette's geometry: with h the camera's height above the sphere's centre, the disk's
    radius is f R / h to within 1 px (exactly f R / sqrt(h^2 - R^2), which differs by << 1 px)."""
    cam = camera(f=f)
    pose = CameraPose.looking_down([0.0, 0.0, h + R], 90.0, 0.0)
    t = render(build_model({"name": "s", "shape": "sphere", "radius": R}), cam, pose, [0, 0, 0.0], 0.0)
    assert math.sqrt(t.count / math.pi) == pytest.approx(f * R / h, abs=1.0)


def test_a_template_labelled_with_another_azimuth_keeps_every_other_field():
    """`Template.with_azimuth` is `dataclasses.replace(t, azimuth=...)`: every field carried over,
    whatever fields the class has."""
    import dataclasses
    from atr_ros.core.types import Template
    t = Template(np.ones((3, 4), np.float32), 0.25, (1.5, -0.5), top=np.zeros((3, 4), np.float32), surface=object())
    turned = t.with_azimuth(1.0)
    assert turned.azimuth == 1.0
    for f in dataclasses.fields(Template):
        if f.name != "azimuth":
            assert getattr(turned, f.name) is getattr(t, f.name), f.name
