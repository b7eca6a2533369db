"""The detector node: camera images and poses in, soft detection scores out.

    detector --ros-args -r __ns:=/uav1 --params-file config/detector.yaml

Subscribes (relative names) to `camera/image_raw` (sensor-data QoS, depth 1), `camera/camera_info`
and `pose`; publishes `atr/detections` (PointCloud2, DETECTION_DTYPE) and `atr/markers` for every
processed frame, `atr/annotated` when `publish_annotated` is true, `atr/detections3d`
(vision_msgs/Detection3DArray) when `publish_detection3d` is true, `atr/classes` (the class list,
latched) once, and `/diagnostics` every `diagnostics_period`. Every publisher and subscription
takes `qos_overrides` parameters. The per-frame work is `DetectorFrameStep` (shared with
`atr detect`).

Latest-frame processing: the image callback only parks the newest image in a one-slot mailbox; a
worker thread takes it, so a slow frame never builds a queue. An image that is replaced before
the worker took it is counted as dropped (the oldest goes), and latency stays at about one frame
time. Bad input (see DetectorFrameStep) skips the frame with a throttled warning and a counter.

Prepared views: while no image comes (`prepare_idle` s, and before the first), each new pose or
camera_info has the worker prepare the newest pose's view (`DetectorPipeline.prepare_view`:
its templates rendered, the search's first-use work done), so the first image of a view does
not wait for them; /diagnostics counts them (`views_prepared`).

Pausing: `enabled` false (a parameter, or the `~/enable` std_srvs/SetBool service) destroys the
three input subscriptions, so the node subscribes to nothing and its worker sleeps; true
subscribes again. A parameter rather than a lifecycle: `ros2 run` and any launch file start a
working detector without a lifecycle manager driving its transitions, and the one switch is
visible and settable with the ordinary parameter tools (see docs/detector.md).
"""
from __future__ import annotations

import math
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, PointCloud2
from std_msgs.msg import Header, String
from std_srvs.srv import SetBool
from visualization_msgs.msg import MarkerArray

from atr_ros.core.detector_params import DETECTOR_PARAMS, resolve_detector_values, thresholds_from_values
from atr_ros.interfaces.classes import class_list, classes_message
from atr_ros.interfaces.convert import stamp_to_ns
from atr_ros.interfaces.qos import (diagnostics_qos, latched_qos, overridable, reliable_qos,
                                    sensor_data_qos)
from atr_ros.nodes.detector_step import (RUNTIME_PIPELINE_FIELDS, RejectedInput, SkipFrame, build_step,
                                         resolve_targets_file)
from atr_ros.nodes.diagnostics import PipelineHealth
from atr_ros.nodes.params import ParameterGuard, declare, parameters_help
from atr_ros.nodes.runner import run_node

#: seconds between two warnings of the same kind
WARN_THROTTLE_S = 5.0
#: on shutdown, how long a frame in progress may take to finish before it is abandoned
STOP_WAIT_S = 2.0
#: while no image comes, the newest pose's view is prepared at most this often (a held view costs
#: a lookup per tile; poses come at up to 100 Hz)
PREPARE_SPACING_S = 0.25
#: the parameters that reach the pipeline (node-only ones are the node's own)
PIPELINE_FIELDS = tuple(n for n in RUNTIME_PIPELINE_FIELDS if not any(s.name == n and s.node_only for s in DETECTOR_PARAMS))


class DetectorNode(Node):
    def __init__(self, **kwargs):
        super().__init__("detector", **kwargs)
        self._guard = ParameterGuard(self, DETECTOR_PARAMS, on_change=self._on_parameters)
        values = declare(self, DETECTOR_PARAMS)
        self.step, threshold_specs = build_step(values)
        self._guard.add(threshold_specs)
        th_values = declare(self, threshold_specs)
        self.pipeline = self.step.pipeline
        self.pipeline.update(thresholds=thresholds_from_values(th_values, self.pipeline.class_names))
        declared_names = {s.name for s in threshold_specs}
        overrides = getattr(self, "_parameter_overrides", {})     # rclpy keeps no public list of them
        for name in sorted(n for n in overrides if n not in declared_names and self.ignored_parameter(n)):
            self.get_logger().warning(f"ignoring parameter {name}: no such class in the targets file")
        self._pose_wait = values["pose_wait"]
        self._prepare_idle = values["prepare_idle"]
        self._publish_annotated = values["publish_annotated"]
        self._detection3d = None
        if values["publish_detection3d"]:
            from atr_ros.interfaces.vision import detection3d_array, vision_msgs_available
            if not vision_msgs_available():
                raise ValueError("publish_detection3d is true but vision_msgs is not installed "
                                 "(ros-jazzy-vision-msgs)")
            self._detection3d = detection3d_array

        self.health = PipelineHealth.for_period(f"atr_ros detector: {self.get_fully_qualified_name()}",
                                                values["diagnostics_period"], hardware_id=self.get_namespace(),
                                                input_name="image", reference_name="camera_info")
        self.health.expected_rate_hz = values["expected_rate"]
        self.health.set_value("classes", ", ".join(self.pipeline.class_names))

        out = overridable()
        self.pub_detections = self.create_publisher(PointCloud2, "atr/detections", reliable_qos(),
                                                    qos_overriding_options=out)
        self.pub_markers = self.create_publisher(MarkerArray, "atr/markers", reliable_qos(),
                                                 qos_overriding_options=out)
        self.pub_annotated = self.create_publisher(Image, "atr/annotated", reliable_qos(depth=2),
                                                   qos_overriding_options=out)
        self.pub_classes = self.create_publisher(String, "atr/classes", latched_qos(), qos_overriding_options=out)
        self.pub_diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", diagnostics_qos(),
                                                     qos_overriding_options=out)
        self.pub_detection3d = None
        if self._detection3d is not None:
            from vision_msgs.msg import Detection3DArray
            self.pub_detection3d = self.create_publisher(Detection3DArray, "atr/detections3d", reliable_qos(),
                                                         qos_overriding_options=out)
        self._inputs = ((Image, "camera/image_raw", self._on_image, sensor_data_qos(1)),
                        (CameraInfo, "camera/camera_info", self._on_camera_info, sensor_data_qos(10)),
                        (PoseStamped, "pose", self._on_pose, sensor_data_qos(50)))
        self._subscriptions_held: list = []
        self._input_qos: list = []
        # created even when starting paused: creating them declares their qos_overrides
        # parameters, so the overrides given are checked now and kept for when it is enabled
        self._subscribe(first=True)
        self._enabled = True
        self._set_enabled(values["enabled"])
        self.create_service(SetBool, "~/enable", self._on_enable)
        self.create_timer(values["diagnostics_period"], self._publish_diagnostics)

        self._mailbox_lock = threading.Condition()
        self._mailbox: tuple[Image, float] | None = None
        self._last_image = -math.inf       # monotonic time of the last image received
        self._prepare_wanted = False       # a new pose or camera_info came while no image did
        self._next_prepare = 0.0
        self._views_prepared = 0
        self._stopping = False
        self._publish_lock = threading.Lock()
        self._closed = False
        self._camera_info_per_frame = False
        self._worker = threading.Thread(target=self._work, name="detector-worker", daemon=True)
        self._worker.start()
        self._publish_classes(values)
        self._guard.active = True

    def started(self) -> None:
        """Called by run_node once the start-up checks passed."""
        self.get_logger().info(
            f"detector ready: classes {', '.join(self.pipeline.class_names)}; search_mode "
            f"{self.pipeline.params.search_mode}, polarity {self.pipeline.params.polarity}"
            + ("" if self._enabled else "; paused (enabled is false)"))

    def ignored_parameter(self, name: str) -> bool:
        """A threshold of a class the targets file lacks: ignored with a warning, not refused, by
        the rule `atr detect` applies (resolve_detector_values)."""
        if not name.startswith("thresholds."):
            return False
        try:
            resolve_detector_values({name: 0.5}, self.pipeline.models, name, warn=lambda text: None)
        except ValueError:
            return False
        return True

    # --- parameters ---------------------------------------------------------------------------

    def _on_parameters(self, changes: dict) -> None:
        """Apply accepted run-time changes (the guard validated them already)."""
        fields = {k: v for k, v in changes.items() if k in PIPELINE_FIELDS}
        thresholds = {}
        for name in self.pipeline.class_names:
            keys = (f"thresholds.{name}.t1", f"thresholds.{name}.t2")
            if any(k in changes for k in keys):
                thresholds[name] = tuple(float(changes.get(k, self.get_parameter(k).value)) for k in keys)
        if thresholds:
            fields["thresholds"] = thresholds
        if fields:
            self.pipeline.update(**fields)
        if "max_pose_age" in changes:
            self.step.max_pose_age = float(changes["max_pose_age"])
        if "pose_wait" in changes:
            self._pose_wait = float(changes["pose_wait"])
        if "prepare_idle" in changes:
            self._prepare_idle = float(changes["prepare_idle"])
        if "publish_annotated" in changes:
            self._publish_annotated = bool(changes["publish_annotated"])
        if "expected_rate" in changes:
            self.health.expected_rate_hz = float(changes["expected_rate"])
        if "enabled" in changes:
            self._set_enabled(bool(changes["enabled"]))
        if thresholds:
            self._publish_classes()
        self.get_logger().info("parameters changed: " + ", ".join(f"{k}={v}" for k, v in changes.items()))

    def _on_enable(self, request, response):
        from rclpy.parameter import Parameter
        result = self.set_parameters([Parameter("enabled", Parameter.Type.BOOL, bool(request.data))])[0]
        response.success = bool(result.successful)
        response.message = ("enabled" if request.data else "paused: subscribed to nothing") \
            if result.successful else result.reason
        return response

    def _subscribe(self, first: bool = False) -> None:
        for i, (cls, topic, callback, qos) in enumerate(self._inputs):
            if first:
                sub = self.create_subscription(cls, topic, callback, qos, qos_overriding_options=overridable())
                self._input_qos.append(sub.qos_profile)     # with the qos_overrides applied
            else:
                sub = self.create_subscription(cls, topic, callback, self._input_qos[i])
            self._subscriptions_held.append(sub)

    def _set_enabled(self, enabled: bool) -> None:
        if enabled == self._enabled:
            return
        self._enabled = enabled
        if enabled:
            self._subscribe()
        else:
            for sub in self._subscriptions_held:
                self.destroy_subscription(sub)
            self._subscriptions_held = []
            mailbox = getattr(self, "_mailbox_lock", None)
            if mailbox is not None:
                with mailbox:
                    self._mailbox = None
        self.health.set_paused(not enabled)
        if hasattr(self, "_worker"):
            self.get_logger().info("enabled" if enabled else "paused: subscribed to nothing")

    def _publish_classes(self, values: dict | None = None) -> None:
        """The class list on atr/classes (latched): names, shapes, sizes, current thresholds."""
        models = self.pipeline.models
        th = self.pipeline.class_thresholds()
        if values is not None:
            self._targets_file = resolve_targets_file(values)
        self.pub_classes.publish(classes_message(class_list(
            [m.name for m in models], [m.shape for m in models], self.step.sizes, th,
            [m.params for m in models], getattr(self, "_targets_file", ""))))

    # --- inputs -------------------------------------------------------------------------------

    def _on_image(self, msg: Image) -> None:
        self.health.note_received()
        with self._mailbox_lock:
            self._last_image = time.monotonic()
            self._prepare_wanted = False       # images flow: each brings its own view
            if self._mailbox is not None:
                self.health.note_dropped()     # the older frame was never processed
            self._mailbox = (msg, time.monotonic())
            self._mailbox_lock.notify()

    def _on_camera_info(self, msg: CameraInfo) -> None:
        self.health.note_reference()
        try:
            self.step.add_camera_info(msg)
        except RejectedInput as e:
            self._reject(e)
            return
        self._want_prepare()

    def _on_pose(self, msg: PoseStamped) -> None:
        try:
            self.step.add_pose(msg)
        except RejectedInput as e:
            self._reject(e)
            return
        self._want_prepare()

    def _want_prepare(self) -> None:
        """While no image comes (`prepare_idle`), the worker prepares the newest pose's view."""
        with self._mailbox_lock:
            idle = self._prepare_idle
            if idle > 0 and time.monotonic() - self._last_image >= idle and not self._prepare_wanted:
                self._prepare_wanted = True
                self._mailbox_lock.notify()

    def _reject(self, e: RejectedInput) -> None:
        self.health.note_rejected(e.what)
        self.get_logger().warning(f"rejected {e.what}: {e}", throttle_duration_sec=WARN_THROTTLE_S)

    # --- the worker ---------------------------------------------------------------------------

    def _work(self) -> None:
        while True:
            with self._mailbox_lock:
                job = self._next_job()
                if job is None:
                    return
            if job == "prepare":
                self._prepare()
                continue
            msg, received = job
            try:
                self._process(msg, received)
            except Exception as e:  # a bug must not kill the node: count it, say it, go on
                if self._stopping:
                    return           # shutting down: the frame is abandoned, nothing to say
                self.health.note_skipped("detector_error")
                self.get_logger().error(f"frame failed: {type(e).__name__}: {e}",
                                        throttle_duration_sec=WARN_THROTTLE_S)
            finally:
                self.health.end_frame()

    def _next_job(self):
        """(Under the mailbox lock.) The newest image (and its arrival time), else "prepare" when
        a view is to be prepared (at most every PREPARE_SPACING_S), waiting for either; None
        once the node stops."""
        while True:
            if self._stopping:
                return None
            if self._mailbox is not None:
                job, self._mailbox = self._mailbox, None
                self.health.begin_frame()
                return job
            if self._prepare_wanted:
                wait = self._next_prepare - time.monotonic()
                if wait <= 0:
                    self._prepare_wanted = False
                    self._next_prepare = time.monotonic() + PREPARE_SPACING_S
                    return "prepare"
                self._mailbox_lock.wait(timeout=wait)
            else:
                self._mailbox_lock.wait()

    def _prepare(self) -> None:
        """The newest pose's view made ready (`DetectorFrameStep.prepare_latest`); counted in
        /diagnostics (views_prepared, prepare_ms)."""
        t0 = time.perf_counter()
        try:
            done = self.step.prepare_latest()
        except Exception as e:  # as a frame's: said, never fatal
            if not self._stopping:
                self.get_logger().warning(f"preparing the view failed: {type(e).__name__}: {e}",
                                          throttle_duration_sec=WARN_THROTTLE_S)
            return
        if done:
            self._views_prepared += 1
            self.health.set_value("views_prepared", self._views_prepared)
            self.health.set_value("prepare_ms", f"{(time.perf_counter() - t0) * 1e3:.0f}")

    def _process(self, msg: Image, received: float) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        # the image may overtake its own pose/camera_info on the way here: wait a little for them
        self.step.wait_inputs(stamp, self._pose_wait, need_camera_info=self._camera_info_per_frame)
        self._camera_info_per_frame = self.step.has_camera_info_at(stamp)
        try:
            result = self.step.process_image(msg)
        except SkipFrame as e:
            self.health.note_skipped(e.reason)
            self.get_logger().warning(f"frame skipped ({e.reason}): {e}", throttle_duration_sec=WARN_THROTTLE_S)
            return
        with self._publish_lock:
            if self._closed:        # stopped while this frame was processed: it is abandoned
                return
            detections = self.step.detections_message(result)
            self.pub_detections.publish(detections)
            # the views for people are built only while someone subscribes (image_proc's lazy way)
            if self.pub_markers.get_subscription_count():
                self.pub_markers.publish(self.step.markers_message(result))
            if self._publish_annotated and self.pub_annotated.get_subscription_count():
                self.pub_annotated.publish(self.step.annotated_message(result, msg.header.frame_id))
            if self.pub_detection3d is not None and self.pub_detection3d.get_subscription_count():
                self.pub_detection3d.publish(self._detection3d(result.detections, detections.header,
                                                               self.pipeline.class_names, self.step.sizes))
        report = self.pipeline.last_report
        if report is not None:
            self.health.set_value("range_bands", report.bands)
            self.health.set_value("search_tiles", len(report.tiles))
        for stage, seconds in result.stage_s.items():
            self.health.set_value(f"stage_ms.{stage}", f"{seconds * 1e3:.2f}")
        self.health.set_value("last_detections", len(result.detections))
        self.health.set_value("last_declared", int(result.detections["declared"].sum()))
        self.health.note_processed(result.frame_time_s, time.monotonic() - received)
        self.get_logger().debug(f"frame {stamp}: {len(result.detections)} candidates, "
                                f"{int(result.detections['declared'].sum())} declared, {result.frame_time_s * 1e3:.0f} ms")

    def _publish_diagnostics(self) -> None:
        self.pub_diagnostics.publish(self.health.array(Header(stamp=self.get_clock().now().to_msg())))

    def stop(self) -> bool:
        """No new frame is taken; a frame in progress may finish (and publish) for STOP_WAIT_S,
        then it is abandoned: nothing is published once this returns. False when the worker is
        still in that frame (`run_node` then leaves without the interpreter's shutdown)."""
        with self._mailbox_lock:
            self._stopping = True
            self._mailbox_lock.notify_all()
        self._worker.join(timeout=STOP_WAIT_S)
        with self._publish_lock:
            self._closed = True
        finished = not self._worker.is_alive()
        if finished:
            self.pipeline.close()
        return finished


def help_text() -> str:
    return ("The detector node (atr_ros): camera images and poses in, soft detection scores out.\n"
            "Topics (relative): camera/image_raw, camera/camera_info, pose in; atr/detections, atr/markers,\n"
            "atr/annotated, atr/classes, /diagnostics out. Parameters:\n"
            + parameters_help(DETECTOR_PARAMS, [
                ("thresholds.<class>.t1, thresholds.<class>.t2 (double in [0, 1]; run time)",
                 "per-class thresholds; else the targets file's, else default_t1 / default_t2"),
                ("qos_overrides.<topic>.<publisher|subscription>.<history|depth|reliability> (fixed at start)",
                 "QoS of any of the node's topics (rclpy QoSOverridingOptions)")]))


def main(argv: list[str] | None = None) -> int:
    return run_node("detector", DetectorNode, argv, help_text)


if __name__ == "__main__":
    sys.exit(main())
