"""The frames of a simulated bag, for scoring and for training: per UAV namespace and stamp the
ground truth, camera, pose and (streamed on demand) the image.

Topics (see the interfaces page): `NS/ground_truth` (PointCloud2, GROUND_TRUTH_DTYPE),
`NS/camera/camera_info`, `NS/pose`, `NS/camera/image_raw`, all stamped alike per frame, and
optionally `/scenario/targets` (every target of the scenario, u = v = NaN).
A frame is keyed by (namespace, header stamp in ns).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Iterator

import numpy as np

from atr_ros.bag import BagError
from atr_ros.bag.reader import BagReader
from atr_ros.core.camera import CameraPose, PinholeCamera
from atr_ros.core.pose_buffer import PoseBuffer
from atr_ros.core.records import DETECTION_DTYPE, FUSED_DTYPE, GROUND_TRUTH_DTYPE
from atr_ros.sim.progress import Progress
from atr_ros.interfaces.convert import (camera_info_to_camera, image_to_array, image_to_gray,
                                   pointcloud2_to_records, pose_to_camera_pose, stamp_to_ns)

TRUTH_SUFFIX = "/ground_truth"
DETECTIONS_SUFFIX = "/atr/detections"
IMAGE_SUFFIX = "/camera/image_raw"
INFO_SUFFIX = "/camera/camera_info"
POSE_SUFFIX = "/pose"
SCENARIO_TOPIC = "/scenario/targets"
FUSED_TOPIC = "/atr/fused"
#: a pose this close in time to a frame's stamp may be interpolated for it
POSE_MAX_AGE_S = 0.1

Key = tuple[str, int]


@dataclass
class Frame:
    """One simulated frame: its ground truth and view (camera, pose may be None if absent)."""

    source: str
    stamp_ns: int
    truth: np.ndarray
    camera: PinholeCamera | None = None
    pose: CameraPose | None = None

    @property
    def key(self) -> Key:
        return (self.source, self.stamp_ns)


def _records(msg, dtype, path: str, topic: str, stamp_ns: int) -> np.ndarray:
    try:
        return pointcloud2_to_records(msg, dtype)
    except ValueError as e:
        raise BagError(f"{path}: {topic} at stamp {stamp_ns}: {e}") from None


def namespaces_with(topics: dict[str, str], suffix: str, type_name: str) -> list[str]:
    return sorted(t[: -len(suffix)] for t, ty in topics.items()
                  if t.endswith(suffix) and ty == type_name and len(t) > len(suffix))


class TruthBag:
    """The ground truth of a simulated bag (read on construction; images are streamed later).

    Raises BagError naming the file when it cannot be read or holds no `NS/ground_truth` topic.
    """

    def __init__(self, path: str, namespaces: Iterable[str] | None = None, progress: bool = False):
        self.path = str(path)
        self.frames: dict[Key, Frame] = {}
        self.scenario_targets: np.ndarray | None = None
        with BagReader(self.path) as bag:
            topics = bag.topics
            have = namespaces_with(topics, TRUTH_SUFFIX, "sensor_msgs/msg/PointCloud2")
            if not have:
                raise BagError(f"{self.path}: no ground truth in this bag (no NS{TRUTH_SUFFIX} "
                               f"PointCloud2 topic; it has: {', '.join(sorted(topics)) or 'none'})")
            wanted = have if namespaces is None else [n for n in have if n in set(namespaces)]
            self.namespaces = wanted
            read = [ns + s for ns in wanted for s in (TRUTH_SUFFIX, INFO_SUFFIX, POSE_SUFFIX)]
            if topics.get(SCENARIO_TOPIC) == "sensor_msgs/msg/PointCloud2":
                read.append(SCENARIO_TOPIC)
            read = [t for t in read if t in topics]
            cams: dict[str, dict[int, PinholeCamera]] = {ns: {} for ns in wanted}
            poses: dict[str, PoseBuffer] = {ns: PoseBuffer(capacity=1 << 20) for ns in wanted}
            exact: dict[str, dict[int, CameraPose]] = {ns: {} for ns in wanted}
            bar = Progress(bag.message_count(), "reading ground truth", enabled=progress, unit="messages")
            for topic, msg, _ in bag.decoded(read):
                bar.update()
                if topic == SCENARIO_TOPIC:
                    self.scenario_targets = _records(msg, GROUND_TRUTH_DTYPE, self.path, topic, 0)
                    continue
                stamp = stamp_to_ns(msg.header.stamp)
                ns, kind = _split(topic)
                try:
                    if kind == TRUTH_SUFFIX:
                        gt = _records(msg, GROUND_TRUTH_DTYPE, self.path, topic, stamp)
                        self.frames[(ns, stamp)] = Frame(ns, stamp, gt)
                    elif kind == INFO_SUFFIX:
                        cams[ns][stamp] = camera_info_to_camera(msg)
                    elif kind == POSE_SUFFIX:
                        p = pose_to_camera_pose(msg)
                        poses[ns].add(stamp, p)
                        exact[ns][stamp] = p
                except ValueError as e:
                    raise BagError(f"{self.path}: {topic} at stamp {stamp}: {e}") from None
            bar.close()
        for (ns, stamp), fr in self.frames.items():
            fr.pose = exact[ns].get(stamp)
            if fr.pose is None and len(poses[ns]):
                try:
                    fr.pose = poses[ns].lookup(stamp, POSE_MAX_AGE_S)
                except LookupError:
                    fr.pose = None
            fr.camera = cams[ns].get(stamp) or _nearest(cams[ns], stamp)

    def sorted_frames(self) -> list[Frame]:
        return [self.frames[k] for k in sorted(self.frames)]

    def images(self, keys: Iterable[Key] | None = None) -> Iterator[tuple[Frame, np.ndarray, np.ndarray]]:
        """(frame, gray, raw) for every frame (or those keyed) whose image is in the bag, in
        log-time order: gray float32 in [0, 1] (the thesis' X), raw the pixel array as stored
        (uint8 for mono8)."""
        keys = set(self.frames) if keys is None else set(keys)
        topics = sorted({ns + IMAGE_SUFFIX for ns, _ in keys})
        with BagReader(self.path) as bag:
            topics = [t for t in topics if t in bag.topics]
            for topic, msg, _ in bag.decoded(topics):
                key = (topic[: -len(IMAGE_SUFFIX)], stamp_to_ns(msg.header.stamp))
                if key not in keys:
                    continue
                try:
                    gray, raw = image_to_gray(msg), image_to_array(msg)
                except ValueError as e:
                    raise BagError(f"{self.path}: {topic} at stamp {key[1]}: {e}") from None
                yield self.frames[key], gray, raw


def _split(topic: str) -> tuple[str, str]:
    for suffix in (TRUTH_SUFFIX, INFO_SUFFIX, POSE_SUFFIX):
        if topic.endswith(suffix):
            return topic[: -len(suffix)], suffix
    return topic, ""


def _nearest(table: dict[int, PinholeCamera], stamp: int) -> PinholeCamera | None:
    """The camera_info nearest in time (intrinsics rarely change within a bag)."""
    if not table:
        return None
    return table[min(table, key=lambda s: abs(s - stamp))]


def read_detections(path: str, progress: bool = False) -> dict[Key, np.ndarray]:
    """Every `NS/atr/detections` message of a bag, keyed by (NS, header stamp).
    BagError when the bag has none."""
    with BagReader(path) as bag:
        topics = [t for t, ty in bag.topics.items()
                  if t.endswith(DETECTIONS_SUFFIX) and ty == "sensor_msgs/msg/PointCloud2"]
        if not topics:
            raise BagError(f"{path}: no detections in this bag (no NS{DETECTIONS_SUFFIX} PointCloud2 "
                           f"topic; it has: {', '.join(sorted(bag.topics)) or 'none'})")
        out: dict[Key, np.ndarray] = {}
        bar = Progress(sum(bag.message_count(t) for t in topics), "reading detections", enabled=progress,
                       unit="messages")
        for topic, msg, _ in bag.decoded(topics):
            bar.update()
            stamp = stamp_to_ns(msg.header.stamp)
            out[(topic[: -len(DETECTIONS_SUFFIX)], stamp)] = _records(msg, DETECTION_DTYPE, path, topic, stamp)
        bar.close()
    return out


def read_fused(path: str) -> list[tuple[int, np.ndarray]]:
    """(header stamp, FUSED_DTYPE records) of every `/atr/fused` message (any namespace prefix
    ending in /atr/fused), in stamp order. BagError when there is none."""
    with BagReader(path) as bag:
        topics = [t for t, ty in bag.topics.items()
                  if (t == FUSED_TOPIC or t.endswith(FUSED_TOPIC)) and ty == "sensor_msgs/msg/PointCloud2"]
        if not topics:
            raise BagError(f"{path}: no fused targets in this bag (no {FUSED_TOPIC} PointCloud2 topic; "
                           f"it has: {', '.join(sorted(bag.topics)) or 'none'})")
        out = []
        for topic, msg, _ in bag.decoded(topics):
            stamp = stamp_to_ns(msg.header.stamp)
            out.append((stamp, _records(msg, FUSED_DTYPE, path, topic, stamp)))
    return sorted(out, key=lambda p: p[0])
