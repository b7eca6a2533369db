import numpy as np
import pytest

from atr_ros.core.camera import CameraPose, euler_to_matrix
from atr_ros.core.pose_buffer import PoseBuffer, slerp


def pose(x, yaw_deg):
    return CameraPose(euler_to_matrix(np.pi, 0.0, np.radians(yaw_deg)), [x, 0.0, 100.0])


def test_interpolates_position_and_rotation_between_bracketing_poses():
    buf = PoseBuffer()
    buf.add(2_000_000_000, pose(20.0, 40.0))
    buf.add(1_000_000_000, pose(10.0, 20.0))   # out of order on purpose
    p = buf.lookup(1_250_000_000, max_age_s=1.0)
    assert p.t == pytest.approx([12.5, 0.0, 100.0])
    np.testing.assert_allclose(p.R, pose(0, 25.0).R, atol=1e-9)


def test_nearest_within_max_age_else_lookup_error_with_reason():
    buf = PoseBuffer()
    with pytest.raises(LookupError, match="no pose received"):
        buf.lookup(0, 0.1)
    buf.add(1_000_000_000, pose(10.0, 0.0))
    assert buf.lookup(1_050_000_000, 0.1).t[0] == 10.0
    with pytest.raises(LookupError, match="0.500 s away"):
        buf.lookup(1_500_000_000, 0.1)


def test_gap_wider_than_max_age_is_not_interpolated_across():
    buf = PoseBuffer()
    buf.add(0, pose(0.0, 0.0))
    buf.add(10_000_000_000, pose(100.0, 0.0))
    with pytest.raises(LookupError):
        buf.lookup(5_000_000_000, 0.5)


def test_capacity_bounds_memory_and_same_stamp_replaces():
    buf = PoseBuffer(capacity=3)
    for k in range(10):
        buf.add(k, pose(float(k), 0.0))
    assert len(buf) == 3 and buf.latest_ns == 9
    buf.add(9, pose(99.0, 0.0))
    assert len(buf) == 3 and buf.lookup(9, 0.0).t[0] == 99.0


def test_slerp_takes_the_short_way():
    q0 = np.array([0, 0, 0, 1.0])
    q1 = -np.array([0, 0, np.sin(0.25), np.cos(0.25)])  # same rotation as +, opposite sign
    q = slerp(q0, q1, 0.5)
    assert abs(abs(q[3]) - np.cos(0.125)) < 1e-12
