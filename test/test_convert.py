"""Message conversion (our cv_bridge): every supported encoding, layouts, and bad input."""
import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import CameraInfo, Image, PointCloud2, PointField

from atr_ros.core.camera import CameraPose, PinholeCamera
from atr_ros.core.records import DETECTION_DTYPE, FUSED_DTYPE, GROUND_TRUTH_DTYPE, empty
from atr_ros.interfaces import convert as cv


@pytest.mark.parametrize("enc,arr,gray", [
    ("mono8", np.array([[0, 255]], np.uint8), [0.0, 1.0]),
    ("mono16", np.array([[0, 65535]], np.uint16), [0.0, 1.0]),
    ("32FC1", np.array([[0.25, 2.0]], np.float32), [0.25, 1.0]),
    ("rgb8", np.array([[[255, 0, 0], [0, 0, 255]]], np.uint8), [0.299, 0.114]),
    ("bgr8", np.array([[[255, 0, 0], [0, 0, 255]]], np.uint8), [0.114, 0.299]),
    ("rgba8", np.array([[[0, 255, 0, 7], [0, 0, 0, 255]]], np.uint8), [0.587, 0.0]),
    ("bgra8", np.array([[[0, 255, 0, 7], [255, 255, 255, 0]]], np.uint8), [0.587, 1.0]),
])
def test_every_encoding_converts_to_unit_gray(enc, arr, gray):
    msg = cv.array_to_image(arr, enc)
    np.testing.assert_array_equal(cv.image_to_array(msg), arr)
    np.testing.assert_allclose(cv.image_to_gray(msg)[0], gray, atol=1e-6)


def test_padded_rows_and_big_endian_mono16_are_honoured():
    msg = Image(height=2, width=2, encoding="mono16", is_bigendian=1, step=6)
    rows = [np.array([1, 2], ">u2").tobytes() + b"\xff\xff", np.array([3, 65535], ">u2").tobytes() + b"\0\0"]
    msg.data = b"".join(rows)
    np.testing.assert_array_equal(cv.image_to_array(msg), [[1, 2], [3, 65535]])


@pytest.mark.parametrize("msg,match", [
    (Image(height=2, width=2, encoding="yuv422", step=4, data=bytes(8)), "unsupported image encoding"),
    (Image(height=0, width=0, encoding="mono8", step=0), "empty image"),
    (Image(height=2, width=4, encoding="mono8", step=3, data=bytes(8)), "step 3 is smaller"),
    (Image(height=4, width=4, encoding="mono8", step=4, data=bytes(10)), "expected step\\*height = 16"),
    (Image(height=1, width=1, encoding="32FC1", step=4, data=np.float32([np.nan]).tobytes()), "NaN"),
])
def test_bad_images_are_refused_with_a_reason(msg, match):
    with pytest.raises(ValueError, match=match):
        cv.image_to_gray(msg)


@pytest.mark.parametrize("dtype", [DETECTION_DTYPE, GROUND_TRUTH_DTYPE, FUSED_DTYPE])
def test_records_round_trip_through_pointcloud2(dtype):
    rec = empty(dtype, 4)
    for name in dtype.names:
        rec[name] = np.arange(4) + 1
    msg = cv.records_to_pointcloud2(rec, cv.make_header(5_000_000_001, "map"))
    assert msg.point_step == dtype.itemsize and msg.width == 4 and msg.header.stamp.nanosec == 1
    assert [f.name for f in msg.fields] == list(dtype.names)
    back = cv.pointcloud2_to_records(msg, dtype)
    assert back.tobytes() == rec.tobytes()
    empty_msg = cv.records_to_pointcloud2(empty(dtype, 0), cv.make_header(0, "map"))
    assert len(cv.pointcloud2_to_records(empty_msg, dtype)) == 0


def test_detection_layout_is_the_contract():
    msg = cv.records_to_pointcloud2(empty(DETECTION_DTYPE, 1), cv.make_header(0, "map"))
    got = [(f.name, f.datatype) for f in msg.fields]
    F = PointField
    assert got == [("x", F.FLOAT32), ("y", F.FLOAT32), ("z", F.FLOAT32), ("u", F.FLOAT32), ("v", F.FLOAT32),
                   ("score", F.FLOAT32), ("z1", F.FLOAT32), ("z2", F.FLOAT32), ("azimuth", F.FLOAT32),
                   ("class_id", F.UINT16), ("declared", F.UINT8)]


def test_pointcloud_with_other_offsets_and_missing_fields():
    rec = empty(DETECTION_DTYPE, 2)
    rec["score"] = [0.5, 0.25]
    msg = cv.records_to_pointcloud2(rec, cv.make_header(0, "map"))
    msg.fields = [f for f in msg.fields if f.name != "z2"]
    with pytest.raises(ValueError, match="lacks field 'z2'"):
        cv.pointcloud2_to_records(msg, DETECTION_DTYPE)
    loose = cv.pointcloud2_to_records(msg)      # without a dtype: whatever fields it has
    np.testing.assert_allclose(loose["score"], [0.5, 0.25])
    short = PointCloud2(width=3, height=1, point_step=39, fields=msg.fields, data=bytes(10))
    with pytest.raises(ValueError, match="bytes of data"):
        cv.pointcloud2_to_records(short, DETECTION_DTYPE)


def test_camera_info_and_pose_round_trip_and_refusals():
    cam = PinholeCamera(500.0, 501.0, 320.0, 240.0, 640, 480, (0.01, 0, 0, 0, 0))
    back = cv.camera_info_to_camera(cv.camera_to_camera_info(cam))
    assert back == cam
    info = cv.camera_to_camera_info(cam)
    info.k = [0.0] * 9
    with pytest.raises(ValueError, match="focal lengths must be positive"):
        cv.camera_info_to_camera(info)
    pose = CameraPose.looking_down([1, 2, 50], 60, 30)
    again = cv.pose_to_camera_pose(cv.camera_pose_to_pose(pose))
    np.testing.assert_allclose(again.R, pose.R, atol=1e-12)
    for q in ([0, 0, 0, 0], [np.nan, 0, 0, 1]):
        msg = PoseStamped()
        msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z, msg.pose.orientation.w = q
        with pytest.raises(ValueError, match="bad pose"):
            cv.pose_to_camera_pose(msg)
    assert isinstance(info, CameraInfo)
