"""The class list a ground station needs to read `class_id` (our VisionInfo): the targets file's
classes with their names, shapes, sizes and thresholds, as YAML text in a std_msgs/String that
the detector publishes once on `atr/classes` with a transient-local (latched) profile, so a
subscriber that joins later still receives it.

vision_msgs' VisionInfo points at a database (a parameter or a URL) instead; a plain text topic
needs nothing the ground station may not have installed:

    ros2 topic echo --qos-durability transient_local --once /uav1/atr/classes
"""
from __future__ import annotations

import yaml
from std_msgs.msg import String

#: the first line of the text: what it is and its layout version
HEADER = "# atr_ros class list, version 1: class_id indexes classes"


def class_list(names: list[str], shapes: list[str], sizes: list[tuple[float, float, float]],
               thresholds: list[tuple[float, float]], params: list[dict] | None = None,
               targets_file: str = "") -> dict:
    """The class list as plain data: per class_id its name, shape, bounding size (length,
    width, height, metres), T1/T2 and the shape's own keys (radius, size, ...)."""
    classes = []
    for i, name in enumerate(names):
        entry = {"class_id": i, "name": name, "shape": shapes[i],
                 "size": [round(float(x), 6) for x in sizes[i]],
                 "t1": float(thresholds[i][0]), "t2": float(thresholds[i][1])}
        if params is not None and params[i]:
            entry["shape_params"] = {k: v for k, v in params[i].items()}
        classes.append(entry)
    return {"targets_file": targets_file, "classes": classes}


def classes_message(data: dict) -> String:
    return String(data=HEADER + "\n" + yaml.safe_dump(data, sort_keys=False, default_flow_style=None))


def parse_classes(msg: String) -> dict:
    """The class list of an `atr/classes` message; ValueError when the text is not one."""
    if not msg.data.startswith(HEADER):
        raise ValueError("not an atr_ros class list (unknown first line)")
    try:
        data = yaml.safe_load(msg.data)
    except yaml.YAMLError as e:
        raise ValueError(f"class list is not valid YAML: {' '.join(str(e).split())}") from None
    if not isinstance(data, dict) or not isinstance(data.get("classes"), list):
        raise ValueError("class list has no 'classes' list")
    return data
