"""Message conversion between ROS messages and the core's numpy types (our cv_bridge).

Every function validates what it is given and raises ValueError with a message that says what
is wrong, so a node can skip the frame with a clear warning instead of crashing.
"""
from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import CameraInfo, Image, PointCloud2, PointField
from std_msgs.msg import Header

from atr_ros.core.camera import CameraPose, PinholeCamera

# --- time -------------------------------------------------------------------------------

def stamp_to_ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    ns = int(ns)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def make_header(stamp_ns: int, frame_id: str) -> Header:
    return Header(stamp=ns_to_stamp(stamp_ns), frame_id=frame_id)


# --- images -------------------------------------------------------------------------------

#: encoding -> (numpy dtype, channels)
IMAGE_ENCODINGS = {
    "mono8": (np.uint8, 1), "mono16": (np.uint16, 1), "32FC1": (np.float32, 1),
    "rgb8": (np.uint8, 3), "bgr8": (np.uint8, 3), "rgba8": (np.uint8, 4), "bgra8": (np.uint8, 4),
}
# ITU-R BT.601 luma weights, as OpenCV's cvtColor uses for RGB->GRAY.
_LUMA = np.array([0.299, 0.587, 0.114], dtype=np.float32)


def image_to_array(msg: Image) -> np.ndarray:
    """The raw pixel array (H, W) or (H, W, C) of an Image, honouring step and endianness."""
    enc = msg.encoding
    if enc not in IMAGE_ENCODINGS:
        raise ValueError(f"unsupported image encoding '{enc}' (supported: {', '.join(IMAGE_ENCODINGS)})")
    dtype, ch = IMAGE_ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h == 0 or w == 0:
        raise ValueError(f"empty image ({w}x{h})")
    itemsize = np.dtype(dtype).itemsize
    row = w * ch * itemsize
    if step < row:
        raise ValueError(f"image step {step} is smaller than width*channels*size = {row} for {enc} {w}x{h}")
    data = msg.data
    buf = data.tobytes() if hasattr(data, "tobytes") else bytes(data)
    if len(buf) < step * h:
        raise ValueError(f"image data has {len(buf)} bytes, expected step*height = {step * h}")
    dt = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<") if itemsize > 1 else np.dtype(dtype)
    rows = np.frombuffer(buf, dtype=np.uint8, count=step * h).reshape(h, step)[:, :row]
    arr = np.ascontiguousarray(rows).view(dt).reshape(h, w, ch) if ch > 1 else \
        np.ascontiguousarray(rows).view(dt).reshape(h, w)
    return arr.astype(dtype, copy=False)


def image_to_gray(msg: Image) -> np.ndarray:
    """A float32 grayscale image in [0, 1] (the thesis' X: 0 black, 1 white)."""
    arr = image_to_array(msg)
    enc = msg.encoding
    if enc == "mono8":
        g = arr.astype(np.float32) * (1.0 / 255.0)
    elif enc == "mono16":
        g = arr.astype(np.float32) * (1.0 / 65535.0)
    elif enc == "32FC1":
        g = arr.astype(np.float32)
        if not np.all(np.isfinite(g)):
            raise ValueError("32FC1 image contains NaN or inf")
        g = np.clip(g, 0.0, 1.0)
    else:
        c = arr[..., :3].astype(np.float32) * (1.0 / 255.0)
        w = _LUMA if enc.startswith("rgb") else _LUMA[::-1]
        g = c @ w
    return g


def array_to_image(arr: np.ndarray, encoding: str, header: Header | None = None) -> Image:
    """An Image message from a pixel array (little-endian, tightly packed rows)."""
    if encoding not in IMAGE_ENCODINGS:
        raise ValueError(f"unsupported image encoding '{encoding}'")
    dtype, ch = IMAGE_ENCODINGS[encoding]
    a = np.ascontiguousarray(arr, dtype=np.dtype(dtype).newbyteorder("<"))
    if (a.ndim == 2 and ch != 1) or (a.ndim == 3 and a.shape[2] != ch) or a.ndim not in (2, 3):
        raise ValueError(f"array of shape {a.shape} does not fit encoding {encoding}")
    msg = Image()
    if header is not None:
        msg.header = header
    msg.height, msg.width = int(a.shape[0]), int(a.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = int(a.shape[1] * ch * a.dtype.itemsize)
    msg.data = a.tobytes()
    return msg


# --- camera info and pose -------------------------------------------------------------------

def camera_info_to_camera(msg: CameraInfo) -> PinholeCamera:
    K = np.asarray(msg.k, dtype=float)
    if K.size != 9:
        raise ValueError("camera_info K must have 9 elements")
    model = msg.distortion_model
    D = list(msg.d)
    if D and model not in ("plumb_bob", "rational_polynomial", ""):
        raise ValueError(f"unsupported distortion model '{model}' (plumb_bob is)")
    if model == "rational_polynomial" and any(abs(x) > 0 for x in D[5:]):
        raise ValueError("rational_polynomial with k4..k6 is not supported")
    try:
        return PinholeCamera.from_K(K, msg.width, msg.height, D[:5] if D else None)
    except ValueError as e:
        raise ValueError(f"bad camera_info: {e}") from None


def camera_to_camera_info(cam: PinholeCamera, header: Header | None = None) -> CameraInfo:
    msg = CameraInfo()
    if header is not None:
        msg.header = header
    msg.width, msg.height = int(cam.width), int(cam.height)
    msg.distortion_model = "plumb_bob"
    msg.d = [float(x) for x in cam.dist]
    msg.k = [float(x) for x in cam.K.ravel()]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    msg.p = [cam.fx, 0.0, cam.cx, 0.0, 0.0, cam.fy, cam.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return msg


def pose_to_camera_pose(msg: PoseStamped) -> CameraPose:
    p, q = msg.pose.position, msg.pose.orientation
    try:
        return CameraPose.from_position_quaternion([p.x, p.y, p.z], [q.x, q.y, q.z, q.w])
    except ValueError as e:
        raise ValueError(f"bad pose: {e}") from None


def camera_pose_to_pose(pose: CameraPose, header: Header | None = None) -> PoseStamped:
    msg = PoseStamped()
    if header is not None:
        msg.header = header
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in pose.t)
    q = pose.quaternion
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = (float(v) for v in q)
    return msg


# --- point clouds <-> record arrays -----------------------------------------------------------

_NP_TO_FIELD = {
    np.dtype("i1"): PointField.INT8, np.dtype("u1"): PointField.UINT8,
    np.dtype("<i2"): PointField.INT16, np.dtype("<u2"): PointField.UINT16,
    np.dtype("<i4"): PointField.INT32, np.dtype("<u4"): PointField.UINT32,
    np.dtype("<f4"): PointField.FLOAT32, np.dtype("<f8"): PointField.FLOAT64,
}
_FIELD_TO_NP = {v: k for k, v in _NP_TO_FIELD.items()}


def records_to_pointcloud2(records: np.ndarray, header: Header) -> PointCloud2:
    """A PointCloud2 (height 1, width = len(records)) whose fields are the dtype's, in order."""
    dt = records.dtype
    fields = []
    for name in dt.names:
        sub, offset = dt.fields[name][0], dt.fields[name][1]
        if sub not in _NP_TO_FIELD:
            raise ValueError(f"field '{name}' has a dtype ({sub}) PointField cannot carry")
        fields.append(PointField(name=name, offset=int(offset), datatype=_NP_TO_FIELD[sub], count=1))
    msg = PointCloud2()
    msg.header = header
    msg.height = 1
    msg.width = int(len(records))
    msg.fields = fields
    msg.is_bigendian = False
    msg.point_step = int(dt.itemsize)
    msg.row_step = int(dt.itemsize * len(records))
    msg.is_dense = False  # NaN positions are allowed (no world coordinates)
    msg.data = np.ascontiguousarray(records).tobytes()
    return msg


def pointcloud2_to_records(msg: PointCloud2, dtype: np.dtype | None = None) -> np.ndarray:
    """Records of a PointCloud2. With `dtype`, every field of dtype must be present with the
    same type (any offsets/extra fields are fine) and the result has exactly that dtype."""
    if msg.is_bigendian:
        raise ValueError("big-endian PointCloud2 is not supported")
    n = int(msg.width) * int(msg.height)
    step = int(msg.point_step)
    data = msg.data
    buf = data.tobytes() if hasattr(data, "tobytes") else bytes(data)
    if n and len(buf) < n * step:
        raise ValueError(f"PointCloud2 has {len(buf)} bytes of data, expected {n}*{step}")
    have = {}
    for f in msg.fields:
        if f.datatype not in _FIELD_TO_NP or f.count != 1:
            continue
        have[f.name] = (_FIELD_TO_NP[f.datatype], int(f.offset))
    want = dtype if dtype is not None else None
    if want is None:
        names = [f.name for f in msg.fields if f.name in have]
        want = np.dtype({"names": names, "formats": [have[k][0] for k in names],
                         "offsets": [have[k][1] for k in names], "itemsize": step})
        return np.frombuffer(buf, dtype=want, count=n).copy() if n else np.zeros(0, want)
    for name in want.names:
        if name not in have:
            raise ValueError(f"PointCloud2 lacks field '{name}' (has: {', '.join(have) or 'none'})")
        if have[name][0] != want[name]:
            raise ValueError(f"PointCloud2 field '{name}' is {have[name][0]}, expected {want[name]}")
    view = np.dtype({"names": list(want.names), "formats": [want[k] for k in want.names],
                     "offsets": [have[k][1] for k in want.names], "itemsize": step})
    out = np.zeros(n, dtype=want)
    if n:
        raw = np.frombuffer(buf, dtype=view, count=n)
        for name in want.names:
            out[name] = raw[name]
    return out
