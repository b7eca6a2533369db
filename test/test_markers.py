"""Markers clear what the previous message drew: a marker consumer that applies a MarkerArray as
RViz 2 and Foxglove do (visualization_msgs/Marker: DELETEALL deletes every marker of its own
namespace, or all of them when the namespace is empty) holds exactly the last message's
candidates."""
from __future__ import annotations

import numpy as np
import pytest
from visualization_msgs.msg import Marker

from atr_ros.core.records import DETECTION_DTYPE, FUSED_DTYPE
from atr_ros.interfaces.convert import make_header
from atr_ros.interfaces.markers import target_markers
from atr_ros.nodes.fusion import fused_markers

NAMES = ["box", "sphere"]
SIZES = [(2.0, 2.0, 1.0), (1.6, 1.6, 1.6)]


class MarkerConsumer:
    """What a display holds: (ns, id) -> marker."""

    def __init__(self):
        self.held: dict[tuple[str, int], Marker] = {}

    def apply(self, array) -> None:
        for m in array.markers:
            if m.action == Marker.DELETEALL:
                self.held = {k: v for k, v in self.held.items() if m.ns and k[0] != m.ns}
            elif m.action == Marker.DELETE:
                self.held.pop((m.ns, m.id), None)
            else:
                self.held[(m.ns, m.id)] = m

    def of_type(self, kind: int) -> list[Marker]:
        return [m for m in self.held.values() if m.type == kind]


def candidates(n: int, dtype=DETECTION_DTYPE) -> np.ndarray:
    recs = np.zeros(n, dtype)
    recs["x"], recs["y"] = np.arange(n) * 5.0, 1.0
    recs["score"], recs["class_id"], recs["declared"] = 0.9, np.arange(n) % 2, 1
    if "n_uavs" in (dtype.names or ()):
        recs["n_uavs"] = 2
    return recs


@pytest.mark.parametrize("draw", ["detector", "fusion"])
def test_three_then_one_candidate_leaves_one_box_and_one_label(draw):
    def markers(n, stamp):
        header = make_header(stamp, "map")
        if draw == "detector":
            return target_markers(candidates(n), header, NAMES, SIZES, ns="atr/detections")
        return fused_markers(candidates(n, FUSED_DTYPE), header, NAMES, SIZES)

    view = MarkerConsumer()
    view.apply(markers(3, 1))
    assert len(view.of_type(Marker.CUBE)) == 3 and len(view.of_type(Marker.TEXT_VIEW_FACING)) == 3
    view.apply(markers(1, 2))
    boxes, labels = view.of_type(Marker.CUBE), view.of_type(Marker.TEXT_VIEW_FACING)
    assert len(boxes) == 1 and len(labels) == 1, sorted(view.held)
    assert boxes[0].pose.position.x == 0.0 and labels[0].pose.position.x == 0.0
    view.apply(markers(0, 3))              # nothing found: the empty message clears the view
    assert not view.held


def test_every_namespace_used_gets_its_own_deleteall_and_labels_name_the_class_list_entry():
    out = target_markers(candidates(2), make_header(1, "map"), NAMES, SIZES, ns="atr/detections")
    used = {m.ns for m in out.markers if m.action == Marker.ADD}
    cleared = {m.ns for m in out.markers if m.action == Marker.DELETEALL}
    assert used == cleared == {"atr/detections/boxes", "atr/detections/labels"}
    assert out.markers[0].action == out.markers[1].action == Marker.DELETEALL    # before any ADD
    labels = sorted(m.text for m in out.markers if m.type == Marker.TEXT_VIEW_FACING)
    assert labels == ["box (class 0) 0.90", "sphere (class 1) 0.90"]
