"""What people look at: RViz/Foxglove markers of detected or fused targets, and the camera image
with the candidates drawn on it.

Both take record arrays with the fields x, y, z, score, azimuth, class_id, declared (the
detection and the fused layouts both have them), so the fusion node draws its tracks with the
same code.
"""
from __future__ import annotations

import math

import cv2
import numpy as np
from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Point, Quaternion, Vector3
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

#: BGR colours of the annotated image and RGBA of the markers
DECLARED_BGR = (40, 220, 40)
CANDIDATE_BGR = (0, 200, 255)
DECLARED_RGBA = (0.15, 0.85, 0.15, 0.9)
CANDIDATE_RGBA = (1.0, 0.75, 0.0)


def yaw_quaternion(yaw: float) -> Quaternion:
    """Rotation about the world z axis by `yaw` radians."""
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


def _duration(seconds: float) -> Duration:
    ns = int(round(max(0.0, seconds) * 1e9))
    return Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


#: marker namespaces under a topic's own prefix: one box and one label per candidate, record i
#: having id i in both
BOXES, LABELS = "boxes", "labels"


def marker_namespaces(ns: str) -> tuple[str, str]:
    """The box and label namespaces of markers published under prefix `ns`."""
    return f"{ns}/{BOXES}", f"{ns}/{LABELS}"


def _label(records: np.ndarray, i: int, class_names: list[str], with_class_id: bool = False) -> str:
    cid = int(records["class_id"][i])
    name = class_names[cid] if 0 <= cid < len(class_names) else f"class {cid}"
    if with_class_id:        # the class_id of the class list (atr/classes) the name comes from
        name = f"{name} (class {cid})"
    text = f"{name} {float(records['score'][i]):.2f}"
    if "track_id" in (records.dtype.names or ()):
        text = f"#{int(records['track_id'][i])} " + text
    return text


def target_markers(records: np.ndarray, header: Header, class_names: list[str],
                   sizes: list[tuple[float, float, float]], ns: str = "atr",
                   lifetime_s: float = 0.0) -> MarkerArray:
    """One DELETEALL per namespace used (`marker_namespaces(ns)`: a DELETEALL clears its own
    namespace only, in RViz 2 and Foxglove), so every marker of the previous message vanishes,
    then per record with a world position a box of its class' size (length, width, height;
    metres) rotated by its azimuth, green when declared and amber (opacity from the score)
    otherwise, with id = the record's index, and a text label above it (class name, its class_id
    in the class list, score) with the same id in the label namespace. `lifetime_s` 0 keeps
    markers until the next message replaces them."""
    out = MarkerArray()
    box_ns, label_ns = marker_namespaces(ns)
    out.markers += [Marker(header=header, ns=n, id=0, action=Marker.DELETEALL) for n in (box_ns, label_ns)]
    life = _duration(lifetime_s)
    for i in range(len(records)):
        x, y, z = (float(records[k][i]) for k in ("x", "y", "z"))
        if not all(math.isfinite(v) for v in (x, y, z)):
            continue
        cid = int(records["class_id"][i])
        length, width, height = sizes[cid] if 0 <= cid < len(sizes) else (1.0, 1.0, 1.0)
        declared = bool(records["declared"][i])
        score = float(np.clip(records["score"][i], 0.0, 1.0))
        rgba = DECLARED_RGBA if declared else (*CANDIDATE_RGBA, 0.25 + 0.5 * score)
        yaw = float(records["azimuth"][i]) if math.isfinite(float(records["azimuth"][i])) else 0.0
        box = Marker(header=header, ns=box_ns, id=i, type=Marker.CUBE, action=Marker.ADD,
                     lifetime=life, frame_locked=False)
        box.pose.position = Point(x=x, y=y, z=z + height / 2.0)
        box.pose.orientation = yaw_quaternion(yaw)
        box.scale = Vector3(x=float(length), y=float(width), z=float(height))
        box.color = ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])
        text = Marker(header=header, ns=label_ns, id=i, type=Marker.TEXT_VIEW_FACING,
                      action=Marker.ADD, lifetime=life, text=_label(records, i, class_names, with_class_id=True))
        text.pose.position = Point(x=x, y=y, z=z + height + 1.0)
        text.pose.orientation.w = 1.0
        text.scale.z = 1.0
        text.color = ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0)
        out.markers += [box, text]
    return out


def annotate_image(gray: np.ndarray, records: np.ndarray, class_names: list[str],
                   radii_px: np.ndarray | None = None) -> np.ndarray:
    """The frame as BGR uint8 with every candidate drawn at its pixel (u, v): declared ones as
    a thick green square with class and score, the others as a thin amber circle with the score.
    `radii_px` gives each candidate's drawn half-size (default 10 px)."""
    g = np.clip(np.asarray(gray, dtype=np.float32), 0.0, 1.0)
    img = cv2.cvtColor((g * 255.0 + 0.5).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    n = len(records)
    radii = np.full(n, 10.0) if radii_px is None else np.asarray(radii_px, dtype=float)
    order = np.argsort(records["declared"], kind="stable") if n else []   # declared drawn last, on top
    for i in order:
        u, v = float(records["u"][i]), float(records["v"][i])
        if not (math.isfinite(u) and math.isfinite(v)):
            continue
        r = int(max(3, round(radii[i]))) if math.isfinite(radii[i]) else 10
        c = (int(round(u)), int(round(v)))
        if records["declared"][i]:
            cv2.rectangle(img, (c[0] - r, c[1] - r), (c[0] + r, c[1] + r), DECLARED_BGR, 2, cv2.LINE_AA)
            cv2.putText(img, _label(records, i, class_names), (c[0] - r, max(10, c[1] - r - 4)),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.45, DECLARED_BGR, 1, cv2.LINE_AA)
        else:
            cv2.circle(img, c, r, CANDIDATE_BGR, 1, cv2.LINE_AA)
            cv2.putText(img, f"{float(records['score'][i]):.2f}", (c[0] + r + 2, c[1] + 4),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.35, CANDIDATE_BGR, 1, cv2.LINE_AA)
    return img
