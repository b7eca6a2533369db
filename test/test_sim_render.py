"""The simulator's renderer: exact geometry, z-buffer occlusion, visibility and shading."""
import math

import numpy as np
import pytest

from atr_ros.core.camera import CameraPose, PinholeCamera, project_world
from atr_ros.sim.frames import Simulator
from atr_ros.sim.noise import fractal_noise
from atr_ros.sim.raster import DepthBuffer, fragments
from atr_ros.sim.render import GROUND, Lighting, sun_vector
from atr_ros.sim.scenario import scenario_from_dict

CAM = PinholeCamera.from_fov(640, 480, 60.0)
NO_SHADOW = Lighting(sun=sun_vector(90.0, 60.0), intensity=0.7, ambient=0.3, shadows=False)


def scene(targets=(), trees=(), classes=None, ground=None, runways=()):
    doc = {"frames": 1, "ground": ground or {"material": "grass", "variation": 0.0},
           "targets": list(targets), "trees": list(trees), "runways": list(runways),
           "uavs": [{"trajectory": {"type": "straight", "start": [0, 0], "altitude": 30}}]}
    if classes is not None:
        doc["classes"] = classes
    return Simulator(scenario_from_dict(doc, source="test.yaml"), seed=0)


def nadir(x=0.0, y=0.0, h=41.0):
    return CameraPose.looking_down([x, y, h], 90.0, 0.0)


# --- the rasteriser ------------------------------------------------------------------------------

def test_triangle_covers_exactly_the_pixel_centres_inside_it():
    rng = np.random.default_rng(3)
    for _ in range(20):
        u = rng.uniform(-5, 45, (1, 3))
        v = rng.uniform(-5, 35, (1, 3))
        frags = list(fragments(u, v, np.ones((1, 3)), np.array([[0, 0, 39, 29]])))
        got = set()
        for f in frags:
            got |= set(zip(f.px.tolist(), f.py.tolist()))
        # Brute force: sign of the three edge functions at every pixel centre.
        P = np.stack([u[0], v[0]], axis=1)
        gx, gy = np.meshgrid(np.arange(40.0), np.arange(30.0))
        s = [(P[(i + 1) % 3, 0] - P[i, 0]) * (gy - P[i, 1]) - (P[(i + 1) % 3, 1] - P[i, 1]) * (gx - P[i, 0])
             for i in range(3)]
        inside = ((s[0] >= -1e-9) & (s[1] >= -1e-9) & (s[2] >= -1e-9)) | \
                 ((s[0] <= 1e-9) & (s[1] <= 1e-9) & (s[2] <= 1e-9))
        want = set(zip(gx[inside].astype(int).tolist(), gy[inside].astype(int).tolist()))
        e1, e2 = P[1] - P[0], P[2] - P[0]
        area = abs(e1[0] * e2[1] - e1[1] * e2[0]) / 2
        if area > 1e-6:
            assert got == want


def test_depth_buffer_keeps_the_nearer_surface_whatever_the_order():
    u = np.array([[0.0, 20.0, 0.0], [0.0, 20.0, 0.0]])
    v = np.array([[0.0, 0.0, 20.0], [0.0, 0.0, 20.0]])
    w = np.array([[0.1, 0.1, 0.1], [0.5, 0.5, 0.5]])   # second triangle is nearer (1/z larger)
    for order in ([0, 1], [1, 0]):
        zb = DepthBuffer(21, 21)
        for f in fragments(u[order], v[order], w[order], np.array([[0, 0, 20, 20]] * 2)):
            zb.add(f)
        near = order.index(1)
        assert np.all(zb.tri[zb.tri >= 0] == near)
        assert np.allclose(zb.w[zb.tri >= 0], 0.5)


# --- geometry -----------------------------------------------------------------------------------

@pytest.mark.parametrize("yaw", [0.0, 30.0, 73.0])
def test_nadir_box_covers_f2_w_l_over_h2_pixels(yaw):
    sim = scene(targets=[{"class": "crate", "position": [0, 0], "yaw_deg": yaw}],
                classes=[{"name": "crate", "shape": "box", "size": [4.0, 2.0, 1.0]}])
    r = sim.renderer.render(CAM, nadir(h=41.0), NO_SHADOW)
    expected = CAM.fx ** 2 * 4.0 * 2.0 / 40.0 ** 2           # top face 40 m below the camera
    covered = int((r.object_index == 0).sum())
    assert covered == pytest.approx(expected, rel=0.03)
    assert r.alone[0] == covered and r.visible_fraction(0) == 1.0
    # The same count from the pixels alone: the bright box against the dark uniform grass.
    assert int((r.radiance > 0.4).sum()) == covered
    if yaw == 0.0:
        # Axis-aligned, the count is exactly the pixel centres inside the projected top face.
        half_u, half_v = CAM.fx * 2.0 / 40.0, CAM.fy * 1.0 / 40.0
        cols = np.arange(640)[np.abs(np.arange(640) - CAM.cx) <= half_u]
        rows = np.arange(480)[np.abs(np.arange(480) - CAM.cy) <= half_v]
        assert covered == len(cols) * len(rows)


def test_sphere_at_nadir_is_a_disk_of_radius_f_r_over_distance():
    sim = scene(targets=[{"class": "sphere", "position": [0, 0]}])
    r = sim.renderer.render(CAM, nadir(h=30.0), NO_SHADOW)
    R, d = 0.8, 30.0 - 0.8                                   # camera to the sphere's centre
    radius_px = CAM.fx * R / math.sqrt(d * d - R * R)        # the silhouette cone's radius
    area = int((r.object_index == 0).sum())
    assert math.sqrt(area / math.pi) == pytest.approx(radius_px, abs=0.5)


def test_ground_truth_pixel_lands_on_the_rendered_target():
    sim = scene(targets=[{"class": "box", "position": [3, -2], "yaw_deg": 30},
                         {"class": "truck", "position": [-6, 4], "yaw_deg": 100},
                         {"class": "tank", "position": [7, 6], "yaw_deg": 10}])
    for pose in (nadir(1, 1, 35.0), CameraPose.looking_down([0, -30, 30.0], 50.0, 0.0)):
        r = sim.renderer.render(CAM, pose, NO_SHADOW)
        gt = sim.ground_truth(CAM, pose, r)
        assert len(gt) == 3
        img = r.radiance
        background = float(np.median(img[r.object_index == GROUND]))
        for rec in gt:
            u, v = int(round(float(rec["u"]))), int(round(float(rec["v"])))
            i = [k for k, o in sim.scene.targets if o.class_id == rec["class_id"]][0]
            assert r.object_index[v, u] == i
            assert img[v, u] > background + 0.1   # even a face in shade (ambient only)
            assert rec["visible"] == pytest.approx(1.0)
            assert rec["z"] == 0.0


def test_ground_texture_is_sampled_in_perspective():
    """A runway edge line projects where the camera model says it should, also obliquely."""
    sim = scene(runways=[{"center": [0, 20], "length": 400, "width": 40, "heading_deg": 90}])
    pose = CameraPose.looking_down([0, -20, 25.0], 45.0, 0.0)
    r = sim.renderer.render(CAM, pose, NO_SHADOW)
    # The edge line nearer the camera covers y in [0.6, 1.5] m (0.9 m wide, 0.6 m in).
    for x in (-10.0, 0.0, 12.0):
        (u0, v0), (_, v1) = project_world(CAM, pose, np.array([[x, 0.6, 0], [x, 1.5, 0]]))[0]
        col = r.radiance[:, int(round(u0))]
        lo, hi = int(min(v0, v1)) - 8, int(max(v0, v1)) + 8     # the near line only
        lit = lo + np.flatnonzero(col[lo:hi] > 0.5)
        assert lit.min() == pytest.approx(min(v0, v1), abs=1.0)
        assert lit.max() == pytest.approx(max(v0, v1), abs=1.0)
        assert len(lit) == lit.max() - lit.min() + 1             # one solid line


# --- occlusion and visibility ----------------------------------------------------------------

def test_tree_canopy_hides_part_of_a_target_and_visible_fraction_counts_it():
    tgt = [{"class": "box", "position": [0, 0], "yaw_deg": 0}]
    open_sim = scene(targets=tgt)
    tree_sim = scene(targets=tgt, trees=[{"position": [1.6, 0.0], "radius": 2.0, "height": 6.0}])
    pose = nadir(0, 0, 30.0)
    r_open = open_sim.renderer.render(CAM, pose, NO_SHADOW)
    r_tree = tree_sim.renderer.render(CAM, pose, NO_SHADOW)
    seen_alone = int((r_open.object_index == 0).sum())
    seen = int((r_tree.object_index == 0).sum())
    # The target's silhouette alone is the same with or without the tree ...
    assert r_tree.alone[0] == seen_alone
    # ... the tree (object 1) wins the z-buffer where it covers the box ...
    assert np.all(r_tree.object_index[r_open.object_index == 0] != GROUND)
    assert 0 < seen < seen_alone
    # ... and the visible fraction is exactly the ratio of the two renders.
    frac = r_tree.visible_fraction(0)
    assert frac == pytest.approx(seen / seen_alone)
    assert 0.2 < frac < 0.8
    assert r_open.visible_fraction(0) == 1.0


def test_target_cut_by_the_frame_edge_is_half_visible():
    sim = scene(targets=[{"class": "plate", "position": [0, 0], "yaw_deg": 0}],
                classes=[{"name": "plate", "shape": "box", "size": [3.0, 3.0, 0.02]}])
    h = 30.0
    # Put the camera so the plate's centre sits on the image's left border (u = -0.5).
    x_edge = (CAM.cx + 0.5) / CAM.fx * (h - 0.02)
    r = sim.renderer.render(CAM, nadir(x_edge, 0, h), NO_SHADOW)
    assert r.alone_in_image[0] < r.alone[0]
    assert r.visible_fraction(0) == pytest.approx(0.5, abs=0.03)
    gt = sim.ground_truth(CAM, nadir(x_edge, 0, h), r)
    assert len(gt) == 1 and gt["visible"][0] == pytest.approx(0.5, abs=0.03)


def test_targets_outside_the_view_are_not_listed():
    sim = scene(targets=[{"class": "box", "position": [0, 0]}, {"class": "box", "position": [200, 0]}])
    r = sim.renderer.render(CAM, nadir(0, 0, 30.0), NO_SHADOW)
    gt = sim.ground_truth(CAM, nadir(0, 0, 30.0), r)
    assert len(gt) == 1 and gt["x"][0] == 0.0


# --- shading -----------------------------------------------------------------------------------

def test_lambertian_shading_of_box_faces_and_ground():
    sim = scene(targets=[{"class": "box", "position": [0, 0], "yaw_deg": 0, "albedo": 0.8}],
                ground={"material": "grass", "albedo": 0.2, "variation": 0.0})
    sun = sun_vector(90.0, 30.0)                   # low in the east
    light = Lighting(sun=sun, intensity=0.7, ambient=0.25, shadows=False)
    pose = CameraPose.looking_down([0, -12, 10.0], 35.0, 0.0)   # sees the top and the south face
    r = sim.renderer.render(CAM, pose, light)
    box = r.object_index == 0
    top = 0.8 * (0.25 + 0.7 * sun[2])              # normal (0, 0, 1)
    south = 0.8 * 0.25                             # normal (0, -1, 0): the sun is due east
    vals = np.round(r.radiance[box], 5)
    assert np.isclose(vals, top, atol=1e-4).sum() > 50
    assert np.isclose(vals, south, atol=1e-4).sum() > 50
    ground = r.radiance[r.object_index == GROUND]
    assert np.allclose(ground, 0.2 * (0.25 + 0.7 * sun[2]), atol=1e-5)


def test_shadow_falls_away_from_the_sun_with_only_ambient_light():
    sim = scene(targets=[{"class": "box", "position": [0, 0], "yaw_deg": 0}],
                ground={"material": "grass", "albedo": 0.2, "variation": 0.0})
    light = Lighting(sun=sun_vector(90.0, 45.0), intensity=0.7, ambient=0.3, shadows=True)
    pose = nadir(0, 0, 30.0)
    r = sim.renderer.render(CAM, pose, light)
    # The box is 2 x 2 x 1 m: with the sun 45 degrees up in the east its shadow reaches 1 m
    # west of its west face; east of the box the ground is lit.
    (uw, vw), (ue, ve) = project_world(CAM, pose, np.array([[-1.5, 0, 0], [1.5, 0, 0]]))[0]
    assert r.radiance[int(round(vw)), int(round(uw))] == pytest.approx(0.2 * 0.3, abs=1e-5)
    lit = 0.2 * (0.3 + 0.7 * math.sin(math.radians(45)))
    assert r.radiance[int(round(ve)), int(round(ue))] == pytest.approx(lit, abs=1e-5)


def test_camouflage_textures_the_target_and_dark_polarity_inverts_contrast():
    sim = scene(targets=[{"class": "box", "position": [0, 0], "camouflage": 0.6}])
    r = sim.renderer.render(CAM, nadir(h=20.0), NO_SHADOW)
    top = r.radiance[r.object_index == 0]
    assert top.std() > 0.05                        # blotches, not a flat face
    doc = {"frames": 1, "ground": {"material": "sand", "variation": 0.0},
           "appearance": {"polarity": "dark", "contrast": 0.4},
           "targets": [{"class": "box", "position": [0, 0]}],
           "uavs": [{"trajectory": {"type": "straight", "start": [0, 0], "altitude": 20}}]}
    dark = Simulator(scenario_from_dict(doc, "dark.yaml"), 0)
    r = dark.renderer.render(CAM, nadir(h=20.0), NO_SHADOW)
    assert r.radiance[r.object_index == 0].mean() < 0.5 * r.radiance[r.object_index == GROUND].mean()


def test_noise_is_deterministic_and_seed_dependent():
    x = np.linspace(-50, 50, 1000)
    a = fractal_noise(x, x * 0.3, 3.0, seed=5)
    assert np.array_equal(a, fractal_noise(x, x * 0.3, 3.0, seed=5))
    assert not np.allclose(a, fractal_noise(x, x * 0.3, 3.0, seed=6))
    big = np.linspace(0, 4000, 200_000)
    n = fractal_noise(big, big * 0.7 + 11, 2.0, seed=1)
    assert abs(float(n.mean())) < 0.1 and 0.8 < float(n.std()) < 1.2
    # Smooth: neighbouring samples 1 cm apart differ by a tiny fraction of the spread.
    fine = np.arange(0.0, 30.0, 0.01)
    assert np.abs(np.diff(fractal_noise(fine, 0 * fine, 3.0, seed=5, octaves=1))).max() < 0.05


def test_any_mesh_file_is_a_target_class(tmp_path):
    import trimesh
    cone = trimesh.creation.cone(radius=1.5, height=2.0, sections=64)
    cone.export(tmp_path / "cone.stl")
    doc = {"frames": 1, "ground": {"material": "grass", "variation": 0.0},
           "classes": [{"name": "cone", "mesh": "cone.stl"}],
           "targets": [{"class": "cone", "position": [1.0, -1.0], "yaw_deg": 0}],
           "uavs": [{"trajectory": {"type": "straight", "start": [0, 0], "altitude": 30}}]}
    sim = Simulator(scenario_from_dict(doc, source=str(tmp_path / "s.yaml"), base_dir=str(tmp_path)), 0)
    pose = nadir(1.0, -1.0, 30.0)
    r = sim.renderer.render(CAM, pose, NO_SHADOW)
    # Seen from straight above, the cone's silhouette is its base disk, 30 m away.
    disk = math.pi * (CAM.fx * 1.5 / 30.0) ** 2
    assert int((r.object_index == 0).sum()) == pytest.approx(disk, rel=0.03)
    gt = sim.ground_truth(CAM, pose, r)
    assert len(gt) == 1 and gt["class_id"][0] == 0 and gt["visible"][0] == pytest.approx(1.0)


def test_shallow_view_shows_sky_above_the_horizon_and_a_raised_ground():
    from atr_ros.sim.render import SKY
    doc = {"frames": 1, "ground_height": 12.0,
           "runways": [{"center": [0, 60], "length": 300, "width": 30, "heading_deg": 0}],
           "targets": [{"class": "truck", "position": [0, 40], "yaw_deg": 90}],
           "uavs": [{"camera": {"width": 160, "height": 120, "depression_deg": 12, "hfov_deg": 70},
                     "trajectory": {"type": "straight", "start": [5, -10], "heading_deg": 0, "altitude": 10}}]}
    sim = Simulator(scenario_from_dict(doc, "horizon.yaml"), 0)
    f = sim.frame(0, 0)
    assert f.true_pose.t[2] == 22.0                      # altitude is above the ground plane
    sky = f.render.object_index == SKY
    # The horizon row: where the ray's downward component crosses zero.
    horizon = sim.cameras[0].cy - sim.cameras[0].fy * math.tan(math.radians(12))
    assert np.all(sky[:int(horizon) - 1]) and not sky[int(horizon) + 2:].any()
    gt = f.ground_truth
    assert len(gt) == 1 and gt["z"][0] == 12.0 and gt["visible"][0] == pytest.approx(1.0)
    u, v = int(round(float(gt["u"][0]))), int(round(float(gt["v"][0])))
    assert f.render.object_index[v, u] == 0
