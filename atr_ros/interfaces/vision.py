"""Detections as vision_msgs/Detection3DArray (the REP-less convention of perception stacks such
as yolo_ros), where vision_msgs is installed; our own layout (`atr/detections`, PointCloud2) is
the primary output and needs nothing beyond sensor_msgs.

Each candidate with a world position becomes one Detection3D: bbox centre at the footprint centre
raised by half the class height, yaw = azimuth, size = the class's bounding size; one hypothesis
whose class_id is the class *name* (so the message reads without the targets file) and whose
score is the soft score. Candidates without a world position (no pose) have no 3-D box and are
left out. `detection3d_fields` is the conversion as plain data; `detection3d_array` builds the
message and raises ImportError where vision_msgs is missing.
"""
from __future__ import annotations

import math

import numpy as np


def vision_msgs_available() -> bool:
    try:
        import vision_msgs.msg  # noqa: F401
    except ImportError:
        return False
    return True


def detection3d_fields(records: np.ndarray, class_names: list[str],
                       sizes: list[tuple[float, float, float]]) -> list[dict]:
    """Per record with a finite world position: id, class name, score, declared, box centre
    (x, y, z), yaw and size (length, width, height)."""
    out = []
    for i in range(len(records)):
        x, y, z = (float(records[k][i]) for k in ("x", "y", "z"))
        if not all(math.isfinite(v) for v in (x, y, z)):
            continue
        cid = int(records["class_id"][i])
        name = class_names[cid] if 0 <= cid < len(class_names) else f"class_{cid}"
        length, width, height = sizes[cid] if 0 <= cid < len(sizes) else (1.0, 1.0, 1.0)
        yaw = float(records["azimuth"][i])
        out.append({"id": str(i), "class_id": name, "score": float(records["score"][i]),
                    "declared": bool(records["declared"][i]),
                    "center": (x, y, z + height / 2.0), "yaw": yaw if math.isfinite(yaw) else 0.0,
                    "size": (float(length), float(width), float(height))})
    return out


def detection3d_array(records: np.ndarray, header, class_names: list[str],
                      sizes: list[tuple[float, float, float]]):
    """A vision_msgs/Detection3DArray of the records (see the module docstring)."""
    from vision_msgs.msg import Detection3D, Detection3DArray, ObjectHypothesisWithPose

    from atr_ros.interfaces.markers import yaw_quaternion

    out = Detection3DArray(header=header)
    for f in detection3d_fields(records, class_names, sizes):
        det = Detection3D(header=header, id=f["id"])
        det.bbox.center.position.x, det.bbox.center.position.y, det.bbox.center.position.z = f["center"]
        det.bbox.center.orientation = yaw_quaternion(f["yaw"])
        det.bbox.size.x, det.bbox.size.y, det.bbox.size.z = f["size"]
        hyp = ObjectHypothesisWithPose()
        hyp.hypothesis.class_id = f["class_id"]
        hyp.hypothesis.score = f["score"]
        hyp.pose.pose = det.bbox.center
        det.results.append(hyp)
        out.detections.append(det)
    return out
