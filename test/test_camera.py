"""Camera geometry (atr_ros.core.camera): projection, back-projection onto the ground, phi and r."""
import math

import numpy as np
import pytest

from atr_ros.core.camera import (CameraPose, PinholeCamera, elevation_range, euler_to_matrix,
                                 ground_points, ground_view, matrix_to_quaternion, project_world,
                                 quaternion_to_matrix)

DISTORTIONS = {
    "none": (0.0, 0.0, 0.0, 0.0, 0.0),
    "barrel": (-0.28, 0.09, 0.0012, -0.0008, -0.01),
    "pincushion": (0.15, 0.03, -0.001, 0.0015, 0.0),
}
POSES = {
    "nadir": CameraPose.looking_down([12.0, -7.0, 120.0], 90.0, 37.0),
    "oblique": CameraPose.looking_down([-40.0, 25.0, 80.0], 35.0, 210.0),
    # rolled and pitched: an arbitrary attitude that still sees the ground
    "rolled": CameraPose(CameraPose.looking_down([0, 0, 60.0], 55.0, 0.0).R @ euler_to_matrix(0.0, 0.0, 0.3),
                         np.array([0, 0, 60.0])),
}


def pixel_grid(cam, n=21):
    uu, vv = np.meshgrid(np.linspace(0, cam.width - 1, n), np.linspace(0, cam.height - 1, n))
    return np.stack([uu.ravel(), vv.ravel()], axis=1)


@pytest.mark.parametrize("dist", DISTORTIONS, ids=list(DISTORTIONS))
@pytest.mark.parametrize("pose_name", POSES, ids=list(POSES))
def test_ground_point_projects_back_within_half_a_pixel(dist, pose_name):
    cam = PinholeCamera(610.0, 605.0, 322.4, 238.1, 640, 480, DISTORTIONS[dist])
    pose = POSES[pose_name]
    uv = pixel_grid(cam)
    pts, ok = ground_points(cam, pose, uv, ground_height=3.5)
    assert ok.all()                                     # all these views see only ground
    assert np.allclose(pts[:, 2], 3.5)
    back, depth, front = project_world(cam, pose, pts)
    assert front.all() and np.all(depth > 0)
    err = np.linalg.norm(back - uv, axis=1)
    assert err.max() < 0.5
    assert err.max() < 1e-3   # in fact the iterative undistortion converges far tighter


def test_rays_are_unit_and_invert_projection_under_distortion():
    cam = PinholeCamera(500.0, 500.0, 320.0, 240.0, 640, 480, DISTORTIONS["barrel"])
    uv = pixel_grid(cam, 15)
    d = cam.rays(uv)
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0)
    back, front = cam.project(d * 7.0)
    assert front.all() and np.abs(back - uv).max() < 1e-3


def test_pixels_above_the_horizon_see_no_ground():
    cam = PinholeCamera.from_fov(640, 480, 90.0)
    pose = CameraPose.looking_down([0, 0, 50.0], 10.0, 0.0)   # 10 deg down, 45 deg half-fov
    uv = np.array([[cam.cx, 0.0], [cam.cx, cam.cy], [cam.cx, cam.height - 1.0]])
    pts, ok = ground_points(cam, pose, uv)
    assert ok.tolist() == [False, True, True]
    assert np.all(np.isnan(pts[0]))
    with pytest.raises(ValueError, match="horizon"):
        ground_view(cam, pose, cam.cx, 0.0)
    # a camera below the ground plane sees no ground anywhere
    pts, ok = ground_points(cam, CameraPose.looking_down([0, 0, 1.0], 60.0, 0.0), uv, ground_height=2.0)
    assert not ok.any()


def test_elevation_and_range_of_a_known_geometry():
    cam = PinholeCamera.from_fov(640, 480, 60.0)
    pose = CameraPose.looking_down([0.0, 0.0, 100.0], 45.0, 90.0)   # looking east, 45 deg down
    g, phi, r = ground_view(cam, pose, cam.cx, cam.cy)
    assert np.allclose(g, [100.0, 0.0, 0.0], atol=1e-9)
    assert phi == pytest.approx(math.radians(45.0))
    assert r == pytest.approx(100.0 * math.sqrt(2.0))
    phi, r = elevation_range(pose, np.array([[0.0, 0.0, 0.0], [0.0, 100.0 * math.sqrt(3), 0.0]]))
    assert np.allclose(np.degrees(phi), [90.0, 30.0]) and np.allclose(r, [100.0, 200.0])


def test_looking_down_conventions():
    cam = PinholeCamera.from_fov(640, 480, 60.0)
    # nadir, heading north: image up is north, image right is east
    pose = CameraPose.looking_down([5.0, 5.0, 100.0], 90.0, 0.0)
    g, phi, _ = ground_view(cam, pose, cam.cx, cam.cy)
    assert np.allclose(g, [5.0, 5.0, 0.0]) and phi == pytest.approx(math.pi / 2)
    up, _, _ = ground_view(cam, pose, cam.cx, cam.cy - 100)
    right, _, _ = ground_view(cam, pose, cam.cx + 100, cam.cy)
    assert up[1] > 5.0 + 10 and abs(up[0] - 5.0) < 1e-9
    assert right[0] > 5.0 + 10 and abs(right[1] - 5.0) < 1e-9
    # heading 90 (east): image up is east
    pose = CameraPose.looking_down([0.0, 0.0, 100.0], 90.0, 90.0)
    up, _, _ = ground_view(cam, pose, cam.cx, cam.cy - 100)
    assert up[0] > 10 and abs(up[1]) < 1e-9


def test_pinhole_intrinsics_and_validation():
    K = [[700.0, 0, 330.0], [0, 710.0, 250.0], [0, 0, 1]]
    cam = PinholeCamera.from_K(K, 640, 480, D=[-0.1, 0.01, 0, 0, 0])
    assert np.allclose(cam.K, K) and cam.distorted and len(cam.dist) == 5
    assert not PinholeCamera.from_K(K, 640, 480, D=[]).distorted
    assert PinholeCamera.from_fov(640, 480, 90.0).fx == pytest.approx(320.0)
    # a point on the optical axis lands on the principal point; behind the camera is flagged
    uv, front = cam.project(np.array([[0, 0, 5.0], [0, 0, -5.0]]))
    assert np.allclose(uv[0], [330.0, 250.0]) and front.tolist() == [True, False]
    for bad in (dict(fx=0.0), dict(fy=-1.0), dict(cx=float("nan")), dict(width=0)):
        args = dict(fx=500.0, fy=500.0, cx=320.0, cy=240.0, width=640, height=480)
        args.update(bad)
        with pytest.raises(ValueError):
            PinholeCamera(**args)
    with pytest.raises(ValueError, match="distortion"):
        PinholeCamera(500, 500, 320, 240, 640, 480, (float("inf"), 0, 0, 0, 0))


def test_quaternions_round_trip_and_bad_ones_are_refused():
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        R = quaternion_to_matrix(q)
        assert np.allclose(R @ R.T, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)
        q2 = matrix_to_quaternion(R)
        assert np.allclose(q2, q) or np.allclose(q2, -q)
    # 90 degrees about z in (x, y, z, w)
    assert np.allclose(quaternion_to_matrix([0, 0, math.sin(math.pi / 4), math.cos(math.pi / 4)]),
                       [[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    assert np.allclose(euler_to_matrix(0, 0, math.pi / 2), [[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    for bad in ([0, 0, 0, 0], [float("nan"), 0, 0, 1], [0, 0, 0, 2.0]):
        with pytest.raises(ValueError, match="quaternion"):
            quaternion_to_matrix(bad)


def test_camera_pose_transforms_and_validation():
    pose = CameraPose.looking_down([1.0, 2.0, 30.0], 50.0, 75.0)
    p = np.array([[3.0, -4.0, 0.5], [10.0, 10.0, 0.0]])
    assert np.allclose(pose.camera_to_world(pose.world_to_camera(p)), p)
    assert np.allclose(quaternion_to_matrix(pose.quaternion), pose.R)
    again = CameraPose.from_position_quaternion(pose.t, pose.quaternion)
    assert np.allclose(again.R, pose.R) and np.allclose(again.t, pose.t)
    # a body pose composed with a fixed mount
    body = CameraPose(euler_to_matrix(0, 0, 0.4), np.array([5.0, 0, 20.0]))
    cam = body.compose(np.eye(3), np.array([1.0, 0, 0]))
    assert np.allclose(cam.t, [5 + math.cos(0.4), math.sin(0.4), 20.0])
    with pytest.raises(ValueError, match="rotation"):
        CameraPose(np.diag([1.0, 1.0, -1.0]), np.zeros(3))
    with pytest.raises(ValueError, match="non-finite"):
        CameraPose(np.eye(3), np.array([0, float("nan"), 0]))
