"""The detector's per-frame step, shared by the live node and `atr detect`: messages in
(camera_info, pose, image), detections out (PointCloud2, markers, annotated image).

Both the node and the offline tool build a `DetectorFrameStep` from the same parameter values
(`DETECTOR_PARAMS` + per-class thresholds) and feed it the same messages, so the same bag gives
the same detections live and offline. Every input is validated here; a bad message raises
`RejectedInput` (camera_info, pose) or `SkipFrame` (image) with a short reason the callers count
and a message they log — nothing here can take the node down.
"""
from __future__ import annotations

import threading
import time
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import CameraInfo, Image, PointCloud2
from threadpoolctl import threadpool_limits
from visualization_msgs.msg import MarkerArray

from atr_ros.core.bands import NoGroundInView
from atr_ros.core.camera import CameraPose, PinholeCamera, mount_transform
from atr_ros.core.models import TargetModel, load_targets
from atr_ros.core.pipeline import POLARITIES, SEARCH_MODES, DetectorParams, DetectorPipeline
from atr_ros.core.pose_buffer import PoseBuffer
from atr_ros.interfaces.convert import (array_to_image, camera_info_to_camera, image_to_gray,
                                   make_header, pose_to_camera_pose, records_to_pointcloud2,
                                   stamp_to_ns)
from atr_ros.interfaces.markers import annotate_image, target_markers
from atr_ros.nodes.params import ParamSpec, existing_file, resolve_values
from atr_ros.paths import config_path

#: The detector's parameters (config/detector.yaml). Per-class thresholds are added by
#: `threshold_specs` once the targets file is read.
DETECTOR_PARAMS = [
    ParamSpec("targets_file", "", "targets file (YAML, see README 'Targets file'); empty: the "
              "installed config/targets.yaml", read_only=True, check=existing_file),
    ParamSpec("a", 0.5, "weight a of the first metric in the dual statistic a*z1 + (1-a)*z2 (thesis eq. 2.4)",
              range=(0.0, 1.0)),
    ParamSpec("azimuth_step_deg", 10.0, "azimuth step of the template bank, degrees",
              range=(0.5, 360.0), read_only=True),
    ParamSpec("polarity", "bright", "target contrast: bright targets on dark ground, dark on "
              "bright, or both", choices=POLARITIES),
    ParamSpec("search_mode", "fast", "fast: frequency-domain region-of-interest pre-screen "
              "(thesis 3.3); exhaustive: every pixel, azimuth and class", choices=SEARCH_MODES),
    ParamSpec("binarize_threshold", 0.5, "threshold T of X-bar(T) in the second metric", range=(0.0, 1.0)),
    ParamSpec("max_range", 500.0, "ground farther than this slant range (metres) is not searched",
              range=(1.0, 100000.0)),
    ParamSpec("ground_height", 0.0, "height of the flat ground plane in the world frame, metres",
              range=(-10000.0, 10000.0)),
    ParamSpec("max_pose_age", 0.1, "an image needs a pose within this many seconds of its stamp",
              range=(0.0, 10.0)),
    ParamSpec("pose_wait", 0.1, "how long a frame waits for the pose of its stamp to arrive, seconds",
              range=(0.0, 2.0)),
    ParamSpec("publish_annotated", False, "publish atr/annotated (the image with candidates drawn)"),
    ParamSpec("world_frame", "map", "frame id of the world (ENU) frame: poses and detections",
              read_only=True, check=lambda v: None if v.strip() else "world_frame must not be empty"),
    ParamSpec("camera_mount", [0.0, 0.0, 0.0, 0.0, 0.0, 0.0], "body->optical transform [x, y, z, "
              "roll, pitch, yaw] (m, rad) when `pose` is the body pose; all zeros: pose is the optical frame",
              length=(6,), read_only=True),
    ParamSpec("band_tolerance", 0.1, "template scale spread allowed inside one range band (0.1 = 10%)",
              range=(0.01, 2.0)),
    ParamSpec("min_band_rows", 8, "a range band is never cut shorter than this many rows",
              range=(1, 100000)),
    ParamSpec("view_tolerance_deg", 15.0, "ray direction spread allowed inside one search tile, degrees "
              "(templates of one view must fit the perspective of the whole tile)", range=(0.5, 180.0)),
    ParamSpec("min_tile_px", 32, "search tiles are never cut narrower or shorter than this (pixels)",
              range=(4, 100000)),
    ParamSpec("default_t1", 0.8, "threshold T1 on z1 for classes the targets file gives none",
              range=(0.0, 1.0), read_only=True),
    ParamSpec("default_t2", 0.7, "threshold T2 on z2 for classes the targets file gives none",
              range=(0.0, 1.0), read_only=True),
    ParamSpec("nominal_altitude", 0.0, "without a pose, search as if seen from nadir at this "
              "height (detections then have no world position); 0: skip frames without a pose",
              range=(0.0, 100000.0)),
    ParamSpec("template_margin", 0.2, "ring of background around every silhouette in the second "
              "metric's window, as a fraction of its mean side: z2 then sees the target's surround",
              range=(0.0, 1.0)),
    ParamSpec("cluster_factor", 0.5, "candidates of one class closer than cluster_factor * (J + K) "
              "are one target (thesis 3.1.2 uses 1: it also merges targets a body length apart)",
              range=(0.05, 2.0)),
    ParamSpec("diagnostics_period", 1.0, "seconds between /diagnostics messages",
              range=(0.1, 60.0), read_only=True),
]

#: BLAS threads while a frame is processed (see DetectorFrameStep.process_image)
BLAS_THREADS = 1

#: parameters whose new value is applied to a running pipeline (the others are read_only)
RUNTIME_PIPELINE_FIELDS = ("a", "polarity", "search_mode", "binarize_threshold", "max_range",
                           "ground_height", "band_tolerance", "min_band_rows", "nominal_altitude",
                           "template_margin", "view_tolerance_deg", "min_tile_px", "cluster_factor")


def resolve_targets_file(values: dict) -> str:
    return values.get("targets_file") or config_path("targets.yaml")


def threshold_specs(models: list[TargetModel], default_t1: float, default_t2: float) -> list[ParamSpec]:
    """`thresholds.<class>.t1` / `.t2` for every class, defaulting to the targets file's
    thresholds (else default_t1/t2); changeable at run time."""
    specs = []
    for m in models:
        th = m.thresholds or {}
        for key, default in (("t1", default_t1), ("t2", default_t2)):
            specs.append(ParamSpec(f"thresholds.{m.name}.{key}", float(th.get(key, default)),
                                   f"threshold {key.upper()} on z{key[1]} of class '{m.name}' "
                                   f"(normalised, [0, 1])", range=(0.0, 1.0)))
    return specs


def thresholds_from_values(values: dict, class_names: list[str]) -> dict[str, tuple[float, float]]:
    out = {}
    for name in class_names:
        t1, t2 = values.get(f"thresholds.{name}.t1"), values.get(f"thresholds.{name}.t2")
        if t1 is not None and t2 is not None:
            out[name] = (float(t1), float(t2))
    return out


def pipeline_params(values: dict, class_names: list[str]) -> DetectorParams:
    """DetectorParams from the node's parameter values (validated by their specs already)."""
    return DetectorParams(
        a=values["a"], binarize_threshold=values["binarize_threshold"], polarity=values["polarity"],
        search_mode=values["search_mode"], azimuth_step_deg=values["azimuth_step_deg"],
        default_t1=values["default_t1"], default_t2=values["default_t2"],
        thresholds=thresholds_from_values(values, class_names), max_range=values["max_range"],
        ground_height=values["ground_height"], band_tolerance=values["band_tolerance"],
        min_band_rows=int(values["min_band_rows"]), nominal_altitude=values["nominal_altitude"],
        template_margin=values["template_margin"], view_tolerance_deg=values["view_tolerance_deg"],
        min_tile_px=int(values["min_tile_px"]), cluster_factor=values["cluster_factor"])


class RejectedInput(ValueError):
    """A camera_info or pose message the detector cannot use; `what` is the counter name."""

    def __init__(self, what: str, message: str):
        super().__init__(message)
        self.what = what


class SkipFrame(Exception):
    """An image that is not processed; `reason` is its diagnostic counter."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


@dataclass
class FrameResult:
    stamp_ns: int
    detections: np.ndarray          # DETECTION_DTYPE
    gray: np.ndarray
    camera: PinholeCamera
    pose: CameraPose | None
    frame_time_s: float             # pipeline time of this frame


class DetectorFrameStep:
    """Validated messages in, detection messages out (see the module docstring). Thread-safe:
    the node's callbacks add camera_info/poses while its worker processes an image."""

    def __init__(self, pipeline: DetectorPipeline, world_frame: str = "map", max_pose_age: float = 0.1,
                 camera_mount=None, pose_capacity: int = 256, camera_capacity: int = 64):
        self.pipeline = pipeline
        self.world_frame = world_frame
        self.max_pose_age = float(max_pose_age)
        self.mount = mount_transform(camera_mount) if camera_mount is not None else None
        self.poses = PoseBuffer(pose_capacity)
        self._bad_pose_stamps: OrderedDict[int, str] = OrderedDict()
        self._cameras: OrderedDict[int, PinholeCamera | str] = OrderedDict()   # stamp -> camera or error
        self._capacity = int(camera_capacity)
        self._lock = threading.Condition()
        models = pipeline.models
        self.sizes = [tuple(float(x) for x in (m.mesh.bounds[1] - m.mesh.bounds[0])) for m in models]

    # --- inputs ---------------------------------------------------------------------------

    def _remember(self, table: OrderedDict, stamp: int, value) -> None:
        table[stamp] = value
        table.move_to_end(stamp)
        while len(table) > self._capacity:
            table.popitem(last=False)

    def _store(self, table: OrderedDict, stamp: int, value) -> None:
        """Remember value under stamp and wake a frame waiting for its inputs (wait_inputs)."""
        with self._lock:
            self._remember(table, stamp, value)
            self._lock.notify_all()

    def add_camera_info(self, msg: CameraInfo) -> PinholeCamera:
        stamp = stamp_to_ns(msg.header.stamp)
        try:
            camera = camera_info_to_camera(msg)
        except ValueError as e:
            self._store(self._cameras, stamp, str(e))
            raise RejectedInput("camera_info", str(e)) from None
        self._store(self._cameras, stamp, camera)
        return camera

    def add_pose(self, msg: PoseStamped) -> CameraPose:
        stamp = stamp_to_ns(msg.header.stamp)
        try:
            frame = msg.header.frame_id
            if frame and frame.lstrip("/") != self.world_frame.lstrip("/"):
                raise ValueError(f"pose is in frame '{frame}', expected the world frame '{self.world_frame}'")
            pose = pose_to_camera_pose(msg)
            if self.mount is not None:
                pose = pose.compose(*self.mount)
        except ValueError as e:
            self._store(self._bad_pose_stamps, stamp, str(e))
            raise RejectedInput("pose", str(e)) from None
        with self._lock:
            self.poses.add(stamp, pose)
            self._bad_pose_stamps.pop(stamp, None)
            self._lock.notify_all()
        return pose

    def wait_inputs(self, stamp_ns: int, timeout_s: float, need_camera_info: bool = False) -> bool:
        """Wait (up to `timeout_s`) until a pose (good or bad) at or after `stamp_ns` has
        arrived, and a camera_info at or after it with `need_camera_info` or when none has come
        yet (the first image of a stream is published with its camera_info and may overtake
        it), so an image that overtook its own pose is matched with it. True when they are there."""
        def ready():
            latest = self.poses.latest_ns
            pose_ok = (latest is not None and latest >= stamp_ns) or stamp_ns in self._bad_pose_stamps
            cam_ok = bool(self._cameras) and (not need_camera_info or max(self._cameras) >= stamp_ns)
            return bool(pose_ok and cam_ok)
        with self._lock:
            return self._lock.wait_for(ready, timeout=max(0.0, timeout_s))

    def has_camera_info_at(self, stamp_ns: int) -> bool:
        with self._lock:
            return stamp_ns in self._cameras

    def _camera_for(self, stamp: int) -> PinholeCamera:
        """The camera_info of the image's own stamp, else the latest good one before it, else
        the latest good one."""
        with self._lock:
            if stamp in self._cameras:
                cam = self._cameras[stamp]
                if isinstance(cam, str):
                    raise SkipFrame("bad_camera_info", f"the frame's camera_info is unusable: {cam}")
                return cam
            good = [(s, c) for s, c in self._cameras.items() if not isinstance(c, str)]
        if not good:
            raise SkipFrame("no_camera_info", "no valid camera_info received yet")
        before = [sc for sc in good if sc[0] <= stamp]
        return max(before or good, key=lambda sc: sc[0])[1]

    def _pose_for(self, stamp: int) -> CameraPose | None:
        with self._lock:
            if stamp in self._bad_pose_stamps:
                raise SkipFrame("bad_pose", f"the frame's pose is unusable: {self._bad_pose_stamps[stamp]}")
            try:
                return self.poses.lookup(stamp, self.max_pose_age)
            except LookupError as e:
                if self.pipeline.params.nominal_altitude > 0:
                    return None
                raise SkipFrame("no_pose", str(e)) from None

    # --- one frame --------------------------------------------------------------------------

    def process_image(self, msg: Image) -> FrameResult:
        """Detections for one image; SkipFrame(reason) when the frame cannot be processed."""
        stamp = stamp_to_ns(msg.header.stamp)
        try:
            gray = image_to_gray(msg)
        except ValueError as e:
            raise SkipFrame("bad_image", f"bad image: {e}") from None
        camera = self._camera_for(stamp)
        if gray.shape != (camera.height, camera.width):
            raise SkipFrame("image_size_mismatch", f"image is {gray.shape[1]}x{gray.shape[0]} but "
                            f"camera_info says {camera.width}x{camera.height}")
        pose = self._pose_for(stamp)
        t0 = time.perf_counter()
        try:
            # one BLAS thread: the search's small matrix products gain nothing from OpenBLAS'
            # threads, whose busy-waiting on a shared CPU (several detectors, a recorder, other
            # nodes) cost up to 4x the CPU time and made first frames take 10-30 s instead of 2
            with threadpool_limits(limits=BLAS_THREADS, user_api="blas"):
                detections = self.pipeline.process(gray, camera, pose)
        except NoGroundInView as e:
            raise SkipFrame(e.reason, str(e)) from None
        return FrameResult(stamp, detections, gray, camera, pose, time.perf_counter() - t0)

    # --- outputs ----------------------------------------------------------------------------

    def detections_message(self, result: FrameResult) -> PointCloud2:
        return records_to_pointcloud2(result.detections, make_header(result.stamp_ns, self.world_frame))

    def markers_message(self, result: FrameResult) -> MarkerArray:
        return target_markers(result.detections, make_header(result.stamp_ns, self.world_frame),
                              self.pipeline.class_names, self.sizes, ns="atr/detections")

    def annotated_message(self, result: FrameResult, frame_id: str = "") -> Image:
        det = result.detections
        radii = np.full(len(det), 10.0)
        if result.pose is not None and len(det):
            pts = np.stack([det["x"], det["y"], det["z"]], axis=1).astype(float)
            depth = result.pose.world_to_camera(pts)[:, 2]
            half = np.array([max(self.sizes[int(c)][:2]) / 2.0 for c in det["class_id"]])
            with np.errstate(invalid="ignore", divide="ignore"):
                radii = np.where(depth > 0, result.camera.fx * half / depth, 10.0)
        img = annotate_image(result.gray, det, self.pipeline.class_names, radii)
        return array_to_image(img, "bgr8", make_header(result.stamp_ns, frame_id))


def build_step(values: dict, where: str = "parameters") -> tuple[DetectorFrameStep, list[ParamSpec]]:
    """A DetectorFrameStep from resolved parameter values (targets file read here). Returns it
    with the per-class threshold specs (for the node to declare, or the offline tool to check).
    Raises ValueError naming the targets file / parameter on bad input."""
    models = load_targets(resolve_targets_file(values))
    specs = threshold_specs(models, values["default_t1"], values["default_t2"])
    merged = {**{s.name: s.default for s in specs}, **values}
    pipeline = DetectorPipeline(models, pipeline_params(merged, [m.name for m in models]))
    step = DetectorFrameStep(pipeline, world_frame=values["world_frame"],
                             max_pose_age=values["max_pose_age"], camera_mount=values["camera_mount"])
    return step, specs


def step_from_params_file_values(given: dict, where: str, targets_file: str | None = None,
                                 warn=None) -> DetectorFrameStep:
    """What `atr detect` runs: the values of a params file (see params.load_params_file) checked
    against the same specs the node declares (per-class thresholds included), with an optional
    targets file that overrides the params file's. Thresholds of classes the targets file does
    not have are ignored (as the node does) and reported through `warn(text)`.
    ValueError('<where>: reason') on bad input."""
    base_names = {s.name for s in DETECTOR_PARAMS}
    base = {k: v for k, v in given.items() if not k.startswith("thresholds.")}
    if targets_file is not None:
        base["targets_file"] = targets_file
    values = resolve_values(DETECTOR_PARAMS, base, where)
    step, specs = build_step(values, where)
    per_class = {k: v for k, v in given.items() if k.startswith("thresholds.") and k not in base_names}
    known = {s.name for s in specs}
    for name in sorted(set(per_class) - known):
        if warn is not None and len(name.split(".")) == 3 and name.split(".")[2] in ("t1", "t2"):
            warn(f"{where}: ignoring {name}: no class '{name.split('.')[1]}' in the targets file")
        else:   # not even shaped like a threshold: a typo must not pass silently
            raise ValueError(f"{where}: unknown parameter {name}")
        per_class.pop(name)
    th = resolve_values(specs, per_class, where)
    step.pipeline.update(thresholds=thresholds_from_values(th, step.pipeline.class_names))
    return step
