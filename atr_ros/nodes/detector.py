"""The detector node: camera images and poses in, soft detection scores out.

    detector --ros-args -r __ns:=/uav1 --params-file config/detector.yaml

Subscribes (relative names) to `camera/image_raw` (sensor-data QoS, depth 1), `camera/camera_info`
and `pose`; publishes `atr/detections` (PointCloud2, DETECTION_DTYPE) and `atr/markers` for every
processed frame, `atr/annotated` when `publish_annotated` is true, and `/diagnostics` about once a
second. The per-frame work is `DetectorFrameStep` (shared with `atr detect`).

Latest-frame processing: the image callback only parks the newest image in a one-slot mailbox; a
worker thread takes it, so a slow frame never builds a queue. An image that is replaced before
the worker took it is counted as dropped (the oldest goes), and latency stays at about one frame
time. Bad input (see DetectorFrameStep) skips the frame with a throttled warning and a counter.
"""
from __future__ import annotations

import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, PointCloud2
from std_msgs.msg import Header
from visualization_msgs.msg import MarkerArray

from atr_ros.core.detector_params import DETECTOR_PARAMS, thresholds_from_values
from atr_ros.interfaces.convert import stamp_to_ns
from atr_ros.interfaces.qos import diagnostics_qos, reliable_qos, sensor_data_qos
from atr_ros.nodes.detector_step import RUNTIME_PIPELINE_FIELDS, RejectedInput, SkipFrame, build_step
from atr_ros.nodes.diagnostics import PipelineHealth
from atr_ros.nodes.params import ParameterGuard, declare
from atr_ros.nodes.runner import run_node

#: seconds between two warnings of the same kind
WARN_THROTTLE_S = 5.0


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
        for name in sorted(n for n in overrides if n.startswith("thresholds.")):
            if name not in declared_names:   # rclpy would drop it silently
                self.get_logger().warning(f"ignoring parameter {name}: no such class in the targets file")
        self._pose_wait = values["pose_wait"]
        self._publish_annotated = values["publish_annotated"]
        self._guard.active = True

        self.health = PipelineHealth(f"atr_ros detector: {self.get_fully_qualified_name()}",
                                     hardware_id=self.get_namespace())
        self.health.set_value("classes", ", ".join(self.pipeline.class_names))

        self.pub_detections = self.create_publisher(PointCloud2, "atr/detections", reliable_qos())
        self.pub_markers = self.create_publisher(MarkerArray, "atr/markers", reliable_qos())
        self.pub_annotated = self.create_publisher(Image, "atr/annotated", reliable_qos(depth=2))
        self.pub_diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", diagnostics_qos())
        self.create_subscription(Image, "camera/image_raw", self._on_image, sensor_data_qos(1))
        self.create_subscription(CameraInfo, "camera/camera_info", self._on_camera_info, sensor_data_qos(10))
        self.create_subscription(PoseStamped, "pose", self._on_pose, sensor_data_qos(50))
        self.create_timer(values["diagnostics_period"], self._publish_diagnostics)

        self._mailbox_lock = threading.Condition()
        self._mailbox: tuple[Image, float] | None = None
        self._stopping = False
        self._camera_info_per_frame = False
        self._worker = threading.Thread(target=self._work, name="detector-worker", daemon=True)
        self._worker.start()
        self.get_logger().info(
            f"detector ready: classes {', '.join(self.pipeline.class_names)}; search_mode "
            f"{self.pipeline.params.search_mode}, polarity {self.pipeline.params.polarity}")

    # --- parameters ---------------------------------------------------------------------------

    def _on_parameters(self, changes: dict) -> None:
        """Apply accepted run-time changes (the guard validated them already)."""
        fields = {k: v for k, v in changes.items() if k in RUNTIME_PIPELINE_FIELDS}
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
        if "publish_annotated" in changes:
            self._publish_annotated = bool(changes["publish_annotated"])
        self.get_logger().info("parameters changed: " + ", ".join(f"{k}={v}" for k, v in changes.items()))

    # --- inputs -------------------------------------------------------------------------------

    def _on_image(self, msg: Image) -> None:
        self.health.note_received()
        with self._mailbox_lock:
            if self._mailbox is not None:
                self.health.note_dropped()     # the older frame was never processed
            self._mailbox = (msg, time.monotonic())
            self._mailbox_lock.notify()

    def _on_camera_info(self, msg: CameraInfo) -> None:
        try:
            self.step.add_camera_info(msg)
        except RejectedInput as e:
            self._reject(e)

    def _on_pose(self, msg: PoseStamped) -> None:
        try:
            self.step.add_pose(msg)
        except RejectedInput as e:
            self._reject(e)

    def _reject(self, e: RejectedInput) -> None:
        self.health.note_rejected(e.what)
        self.get_logger().warning(f"rejected {e.what}: {e}", throttle_duration_sec=WARN_THROTTLE_S)

    # --- the worker ---------------------------------------------------------------------------

    def _work(self) -> None:
        while True:
            with self._mailbox_lock:
                self._mailbox_lock.wait_for(lambda: self._mailbox is not None or self._stopping)
                if self._stopping:
                    return
                msg, received = self._mailbox
                self._mailbox = None
            try:
                self._process(msg, received)
            except Exception as e:  # a bug must not kill the node: count it, say it, go on
                self.health.note_skipped("detector_error")
                self.get_logger().error(f"frame failed: {type(e).__name__}: {e}",
                                        throttle_duration_sec=WARN_THROTTLE_S)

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
        self.pub_detections.publish(self.step.detections_message(result))
        self.pub_markers.publish(self.step.markers_message(result))
        if self._publish_annotated:
            self.pub_annotated.publish(self.step.annotated_message(result, msg.header.frame_id))
        report = self.pipeline.last_report
        if report is not None:
            self.health.set_value("range_bands", report.bands)
            self.health.set_value("search_tiles", len(report.tiles))
        self.health.set_value("last_detections", len(result.detections))
        self.health.set_value("last_declared", int(result.detections["declared"].sum()))
        self.health.note_processed(result.frame_time_s, time.monotonic() - received)
        self.get_logger().debug(f"frame {stamp}: {len(result.detections)} candidates, "
                                f"{int(result.detections['declared'].sum())} declared, {result.frame_time_s * 1e3:.0f} ms")

    def _publish_diagnostics(self) -> None:
        self.pub_diagnostics.publish(self.health.array(Header(stamp=self.get_clock().now().to_msg())))

    def stop(self) -> None:
        with self._mailbox_lock:
            self._stopping = True
            self._mailbox_lock.notify_all()
        self._worker.join(timeout=5.0)


def main(argv: list[str] | None = None) -> int:
    return run_node("detector", DetectorNode, argv)


if __name__ == "__main__":
    sys.exit(main())
