"""Range bands (atr_ros.core.bands): rows grouped by template scale, horizon and max_range cut."""
import math

import numpy as np
import pytest

from atr_ros.core.bands import NoGroundInView, range_bands, row_ranges
from atr_ros.core.camera import CameraPose, PinholeCamera, euler_to_matrix, ground_points, project_world

CAM = PinholeCamera.from_fov(640, 480, 60.0)


def test_nadir_camera_is_one_band_at_the_altitude():
    bands = range_bands(CAM, CameraPose.looking_down([5.0, -3.0, 80.0], 90.0), tolerance=0.1)
    assert len(bands) == 1
    b = bands[0]
    assert (b.row0, b.row1) == (0, 480)
    assert b.depth_near == pytest.approx(80.0, rel=1e-9) and b.depth_far == pytest.approx(80.0, rel=1e-9)
    assert b.ground_point[:2] == pytest.approx([5.0, -3.0], abs=0.2)   # under the camera
    assert b.phi == pytest.approx(math.pi / 2, abs=0.01) and b.r == pytest.approx(80.0, rel=1e-3)


def test_oblique_bands_tile_the_rows_with_scale_within_tolerance():
    pose = CameraPose.looking_down([0.0, 0.0, 100.0], 40.0, heading_deg=30.0)
    bands = range_bands(CAM, pose, tolerance=0.1, min_rows=8)
    assert bands[0].row0 == 0 and bands[-1].row1 == 480
    for a, b in zip(bands, bands[1:]):
        assert a.row1 == b.row0                       # contiguous, no gaps or overlaps
    for b in bands[:-1]:
        assert b.depth_far / b.depth_near <= 1.1 + 1e-9
    # depth (hence scale) decreases down the image: the far rows are at the top
    assert all(a.depth_far > b.depth_far for a, b in zip(bands, bands[1:]))
    # as many bands as 10% scale steps over the whole depth span (greedy cutting: +-1)
    _, depth, _ = row_ranges(CAM, pose)
    steps = math.log(np.nanmax(depth) / np.nanmin(depth)) / math.log(1.1)
    assert math.ceil(steps) <= len(bands) <= math.ceil(steps) + 2
    # the representative ground point projects back to the band's pixel
    for b in bands:
        uv, _, front = project_world(CAM, pose, b.ground_point[None])
        assert front[0] and uv[0] == pytest.approx(b.pixel, abs=1e-6)
        assert b.row0 <= b.pixel[1] < b.row1


def test_rows_above_the_horizon_are_skipped():
    dep = 12.0
    pose = CameraPose.looking_down([0.0, 0.0, 50.0], dep)
    bands = range_bands(CAM, pose, max_range=1e9)
    horizon_row = CAM.cy - CAM.fy * math.tan(math.radians(dep))   # ray parallel to the ground
    assert bands[0].row0 == math.floor(horizon_row) + 1
    assert bands[-1].row1 == 480


def test_ground_beyond_max_range_is_not_searched():
    pose = CameraPose.looking_down([0.0, 0.0, 50.0], 12.0)
    bands = range_bands(CAM, pose, max_range=300.0)
    top = bands[0].row0
    r_top, _, _ = row_ranges(CAM, pose)
    assert np.nanmin(r_top[top]) <= 300.0 < np.nanmin(r_top[top - 1])


def test_rolled_camera_bands_follow_the_depth_across_the_row():
    R = CameraPose.looking_down([0, 0, 60.0], 45.0).R @ euler_to_matrix(0.0, 0.0, math.radians(25.0))
    pose = CameraPose(R, [0, 0, 60.0])
    bands = range_bands(CAM, pose, tolerance=0.1, min_rows=8)
    _, depth, _ = row_ranges(CAM, pose)
    for b in bands:
        if b.rows > 8:   # only bands the min_rows rule did not force can be held to the tolerance
            d = depth[b.row0:b.row1]
            assert np.nanmax(d) / np.nanmin(d) <= 1.1 + 1e-9


@pytest.mark.parametrize("pose, reason", [
    (CameraPose.looking_down([0, 0, 50.0], -30.0), "above_horizon"),       # looking up
    (CameraPose.looking_down([0, 0, -2.0], 90.0), "above_horizon"),        # below the ground
    (CameraPose.looking_down([0, 0, 50.0], 20.0), "beyond_max_range"),
])
def test_no_ground_in_view_says_why(pose, reason):
    with pytest.raises(NoGroundInView) as e:
        range_bands(CAM, pose, max_range=60.0 if reason == "beyond_max_range" else 1e9)
    assert e.value.reason == reason
    assert isinstance(e.value, ValueError)


def test_bad_settings_are_refused():
    pose = CameraPose.looking_down([0, 0, 50.0], 90.0)
    for tol in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="tolerance"):
            range_bands(CAM, pose, tolerance=tol)
    with pytest.raises(ValueError, match="max_range"):
        range_bands(CAM, pose, max_range=0.0)


def test_band_ground_point_is_on_the_ground_plane():
    pose = CameraPose.looking_down([0.0, 0.0, 40.0], 55.0)
    for b in range_bands(CAM, pose, ground_height=3.0):
        assert b.ground_point[2] == pytest.approx(3.0, abs=1e-9)
        pts, ok = ground_points(CAM, pose, np.array([b.pixel]), 3.0)
        assert ok[0] and pts[0] == pytest.approx(b.ground_point)
