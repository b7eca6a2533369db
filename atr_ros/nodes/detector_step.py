"""The detector's per-frame step, shared by the live node and `atr detect`: messages in
(camera_info, pose, image), detections out (PointCloud2, markers, annotated image).

Both the node and the offline tool build a `DetectorFrameStep` from the same parameter values
(`DETECTOR_PARAMS` + per-class thresholds) and feed it the same messages, so the same bag gives
the same detections live and offline. Every input is validated here; a bad message raises
`RejectedInput` (camera_info, pose) or `SkipFrame` (image) with a short reason the callers count
and a message they log — nothing here can take the node down.
"""
from __future__ import annotations

import ctypes
import functools
import os
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import CameraInfo, Image, PointCloud2
from threadpoolctl import ThreadpoolController
from visualization_msgs.msg import MarkerArray

from atr_ros.core.bands import NoGroundInView
from atr_ros.core.camera import CameraPose, PinholeCamera, mount_transform
from atr_ros.core.detector_params import (DETECTOR_PARAMS, detector_params, resolve_detector_values,
                                          threshold_specs)
from atr_ros.core.models import load_targets
from atr_ros.core.params import ParamSpec, resolve_values
from atr_ros.core.pipeline import DetectorPipeline
from atr_ros.core.pose_buffer import PoseBuffer
from atr_ros.interfaces.convert import (array_to_image, camera_info_to_camera, image_to_gray,
                                        make_header, pose_to_camera_pose, records_to_pointcloud2,
                                        stamp_to_ns)
from atr_ros.interfaces.markers import annotate_image, target_markers
from atr_ros.paths import config_path

#: BLAS threads while a frame is processed (see DetectorFrameStep.process_image)
BLAS_THREADS = 1


@functools.cache
def blas_controller() -> ThreadpoolController:
    """The process's thread pools (BLAS, OpenMP), found once: threadpoolctl's
    threadpool_limits looks them up again on every call, some 2.5 ms per frame."""
    return ThreadpoolController()


def one_blas_thread():
    """The context a search runs in: BLAS_THREADS BLAS threads (see DetectorFrameStep.process_image)."""
    return blas_controller().limit(limits=BLAS_THREADS, user_api="blas")


#: glibc's mallopt parameters (malloc.h) and its largest mmap threshold on 64-bit machines
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_MMAP_THRESHOLD_MAX = 32 * 1024 * 1024


@functools.cache
def keep_freed_memory() -> bool:
    """Make the process keep the memory its frames free for the next frame, as ROS 2's real-time
    guide has nodes do: glibc's heap is never trimmed, and blocks up to 32 MiB come from it
    instead of fresh mmap pages. A frame allocates the same few-MiB arrays every time; handing
    them back to the kernel only to fault them in again page by page cost a third of a nadir
    frame here (3,600 page faults a frame). The process's resident memory stays at its peak.
    True where it took effect; False where the C library is not glibc, or where the environment
    sets glibc's own MALLOC_TRIM_THRESHOLD_ or MALLOC_MMAP_THRESHOLD_ (the user's choice stands):
    then nothing changes."""
    if any(name in os.environ for name in ("MALLOC_TRIM_THRESHOLD_", "MALLOC_MMAP_THRESHOLD_")):
        return False
    try:
        mallopt = ctypes.CDLL("libc.so.6").mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    held = mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_MAX) == 1
    return mallopt(_M_TRIM_THRESHOLD, -1) == 1 and held


#: parameters whose new value is applied to a running pipeline (the others are read_only)
RUNTIME_PIPELINE_FIELDS = tuple(s.name for s in DETECTOR_PARAMS if not s.read_only)


#: a camera nearer than this to the ground plane sees no target (metres tall) from above
MIN_CAMERA_HEIGHT_M = 0.5


def unusable_geometry(camera: PinholeCamera, pose: CameraPose | None, ground_height: float) -> str | None:
    """Why the detector cannot use this view, or None: the camera (nearly) on the ground plane,
    or a lens distortion that folds the image (the distorted radius stops growing before the
    image corners, so rays through the outer pixels are not defined, e.g. k1 = -5)."""
    if pose is not None and float(pose.t[2]) - ground_height < MIN_CAMERA_HEIGHT_M:
        return (f"the camera is {float(pose.t[2]) - ground_height:.3g} m above the ground plane "
                f"(z = {ground_height:g}); at least {MIN_CAMERA_HEIGHT_M:g} m is needed")
    return _distortion_problem(camera) if camera.distorted else None


@functools.lru_cache(maxsize=16)
def _distortion_problem(camera: PinholeCamera) -> str | None:
    """unusable_geometry's lens check, once per camera: along each corner's direction the
    distorted radius must keep growing until it reaches that corner."""
    c = np.array([camera.cx, camera.cy])
    s = np.linspace(0.0, 4.0, 2001)[1:]             # undistorted radius, up to 76 degrees off axis
    for corner in ((0.0, 0.0), (camera.width - 1.0, 0.0), (0.0, camera.height - 1.0),
                   (camera.width - 1.0, camera.height - 1.0)):
        off = np.asarray(corner) - c
        reach = float(np.hypot(*off))
        d = off / np.array([camera.fx, camera.fy])
        d = d / max(float(np.hypot(*d)), 1e-12)
        with np.errstate(all="ignore"):
            uv, _ = camera.project(np.stack([d[0] * s, d[1] * s, np.ones_like(s)], axis=1))
            radius = np.hypot(*(uv - c).T)
            grows = np.isfinite(radius[1:]) & (np.diff(radius) > 0)
        unfolded = radius[: (len(radius) if grows.all() else int(np.argmin(grows)) + 1)]
        if not len(unfolded) or float(np.nanmax(unfolded)) < reach:
            top = float(np.nanmax(unfolded)) if len(unfolded) else 0.0
            return (f"the lens distortion {tuple(round(x, 4) for x in camera.dist)} folds the image: the "
                    f"distorted radius stops growing {top:.0f} px from the centre, before the corner at {reach:.0f} px")
    return None


def resolve_targets_file(values: dict) -> str:
    return values.get("targets_file") or config_path("targets.yaml")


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
    #: wall seconds per stage: 'decode' (message to X), 'view' (camera_info, pose, geometry
    #: checks), then the pipeline's (`atr_ros.core.pipeline.STAGES`)
    stage_s: dict = field(default_factory=dict)


class DetectorFrameStep:
    """Validated messages in, detection messages out (see the module docstring). Thread-safe:
    the node's callbacks add camera_info/poses while its worker processes an image."""

    def __init__(self, pipeline: DetectorPipeline, world_frame: str = "map", max_pose_age: float = 0.1,
                 camera_mount=None, pose_capacity: int = 256, camera_capacity: int = 64):
        keep_freed_memory()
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
        t_decode = time.perf_counter()
        try:
            gray = image_to_gray(msg)
        except ValueError as e:
            raise SkipFrame("bad_image", f"bad image: {e}") from None
        t_view = time.perf_counter()
        camera = self._camera_for(stamp)
        if gray.shape != (camera.height, camera.width):
            raise SkipFrame("image_size_mismatch", f"image is {gray.shape[1]}x{gray.shape[0]} but "
                            f"camera_info says {camera.width}x{camera.height}")
        pose = self._pose_for(stamp)
        why = unusable_geometry(camera, pose, self.pipeline.params.ground_height)
        if why:
            raise SkipFrame("unusable_geometry", why)
        t0 = time.perf_counter()
        try:
            # one BLAS thread: the search's small matrix products gain nothing from OpenBLAS'
            # threads, whose busy-waiting on a shared CPU (several detectors, a recorder, other
            # nodes) cost up to 4x the CPU time and made first frames take 10-30 s instead of 2
            with one_blas_thread():
                detections = self.pipeline.process(gray, camera, pose)
        except NoGroundInView as e:
            raise SkipFrame(e.reason, str(e)) from None
        stages = {"decode": t_view - t_decode, "view": t0 - t_view}
        stages.update(self.pipeline.last_report.stage_s)
        return FrameResult(stamp, detections, gray, camera, pose, time.perf_counter() - t0, stages)

    def prepare_latest(self) -> bool:
        """Prepare the view an image at the newest pose's stamp (with no pose yet: the newest
        camera_info's) would have, its camera and pose chosen as for an image (`_camera_for`,
        `_pose_for`), before such an image comes (`DetectorPipeline.prepare_view`); False when
        there is nothing to do: no camera_info or pose to use, a view the detector cannot use, or
        one it holds already."""
        with self._lock:
            stamp = self.poses.latest_ns
            if stamp is None:
                stamp = max(self._cameras, default=None)
        if stamp is None:
            return False
        try:
            camera, pose = self._camera_for(stamp), self._pose_for(stamp)
        except SkipFrame:
            return False
        if unusable_geometry(camera, pose, self.pipeline.params.ground_height):
            return False
        try:
            with one_blas_thread():
                return self.pipeline.prepare_view(camera, pose)
        except NoGroundInView:
            return False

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
    """A DetectorFrameStep from resolved parameter values (ROS names; targets file read here).
    Returns it with the per-class threshold specs (for the node to declare). Raises ValueError
    naming the targets file / parameter on bad input."""
    models = load_targets(resolve_targets_file(values))
    specs = threshold_specs(models, values["default_t1"], values["default_t2"])
    pipeline = DetectorPipeline(models, detector_params(values, models))
    step = DetectorFrameStep(pipeline, world_frame=values["world_frame"],
                             max_pose_age=values["max_pose_age"], camera_mount=values["camera_mount"])
    return step, specs


def step_from_params_file_values(given: dict, where: str, targets_file: str | None = None,
                                 warn=None) -> DetectorFrameStep:
    """What `atr detect` runs: the values of a params file (see params.load_params_file), or none,
    checked against the same specs the node declares (per-class thresholds included), with an
    optional targets file that overrides the params file's. Thresholds of classes the targets
    file does not have are ignored (as the node does) and reported through `warn(text)`.
    ValueError('<where>: reason') on bad input."""
    given = dict(given)
    if targets_file is not None:
        given["targets_file"] = targets_file
    base = resolve_values(DETECTOR_PARAMS, {k: v for k, v in given.items() if not k.startswith("thresholds.")}, where)
    models = load_targets(resolve_targets_file(base))
    values = resolve_detector_values(given, models, where, warn)
    step, _ = build_step(values, where)
    return step
