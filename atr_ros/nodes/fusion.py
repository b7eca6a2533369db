"""The fusion node: detections of several UAVs in, fused targets out.

    fusion --ros-args --params-file config/fusion.yaml

Subscribes to the `atr/detections` topics named in `input_topics`, or, when that list is empty,
to every PointCloud2 topic ending in `/atr/detections` in a namespace `uav_namespaces` allows, as
UAVs join (the graph is polled once a second); for each UAV namespace NS also to `NS/pose` and
`NS/camera/camera_info`, so that each
detection frame gets its field of view (a FrameView: negative evidence where the UAV looked and
found nothing). Publishes `atr/fused` (PointCloud2, FUSED_DTYPE, reliable) and
`atr/fused_markers` at `publish_rate`, and `/diagnostics` once a second: one status per UAV
(STALE when it sent nothing for `stale_timeout` seconds; its silence is not evidence) and one for
the node. The fusion itself is `atr_ros.core.fusion` (the same code `atr fuse` runs offline).

Detection inputs are best effort (a late radio packet is worth less than the next one); with
`input_deadline` > 0 they also request a DDS deadline, and a missed deadline marks the UAV stale
at once — but DDS then only matches publishers that offer a deadline at least as short, so the
default is 0 and staleness comes from the receive clock alone.

Any process on the DDS domain can publish (without SROS2, see docs/fusion.md "Trusting the
inputs"), so the node trusts no input blindly: discovery stays inside `uav_namespaces`; the
core's admission checks refuse frames over the UAV's rate, over the point cap, with unknown class
ids or with stamps far from the fusion's clock (`atr_ros.core.fusion.admission`); a UAV's
detection topic with more than one publisher is contested and its frames are refused until one
is gone (DDS does not say which publisher a message came from); each UAV's targets count against
its own budget. Every refusal is counted per UAV in /diagnostics with a throttled warning. The
node reports the DDS security it runs with (`security_state`) at start and in /diagnostics.
"""
from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from rclpy.duration import Duration
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import CameraInfo, PointCloud2
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from atr_ros.core.camera import PinholeCamera, mount_transform
from atr_ros.core.footprint import FrameView
from atr_ros.core.fusion import PARAMETERS, FusionParams, Refused, class_infos, make_fuser, namespace_allowed
from atr_ros.core.models import load_targets
from atr_ros.core.pose_buffer import PoseBuffer
from atr_ros.core.records import DETECTION_DTYPE
from atr_ros.interfaces.convert import (camera_info_to_camera, make_header, pointcloud2_to_records,
                                   pose_to_camera_pose, records_to_pointcloud2, stamp_to_ns)
from atr_ros.nodes.diagnostics import PipelineHealth
from atr_ros.interfaces.markers import target_markers
from atr_ros.nodes.params import ParameterGuard, declare, parameters_help
from atr_ros.interfaces.qos import diagnostics_qos, overridable, reliable_qos, sensor_data_qos
from atr_ros.nodes.runner import run_node
from atr_ros.paths import config_path

DETECTIONS_SUFFIX = "/atr/detections"
POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
WARN_THROTTLE_S = 5.0
DIAGNOSTICS_PERIOD_S = 1.0
#: the topics the node subscribes to per UAV namespace
INPUT_SUFFIXES = (DETECTIONS_SUFFIX, "/pose", "/camera/camera_info")
#: RGB per class_id (cycled): the marker colour of a fused target's class
CLASS_COLOURS = [(0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16),
                 (0.58, 0.4, 0.74), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5),
                 (0.74, 0.74, 0.13), (0.09, 0.75, 0.81)]


# --- helpers shared with `atr fuse` ------------------------------------------------------------

def namespace_of(topic: str) -> str:
    """'/uav1/atr/detections' -> '/uav1' (the UAV's namespace; '' for '/atr/detections')."""
    if not topic.endswith(DETECTIONS_SUFFIX):
        raise ValueError(f"detection topic {topic!r} does not end in {DETECTIONS_SUFFIX}")
    return topic[: -len(DETECTIONS_SUFFIX)]


def load_classes(params: FusionParams):
    """(ClassInfo list, class names, (length, width, height) sizes) from the targets file."""
    path = params.targets_file or config_path("targets.yaml")
    models = load_targets(path)
    sizes = [tuple(float(x) for x in (m.mesh.bounds[1] - m.mesh.bounds[0])) for m in models]
    return class_infos(models), [m.name for m in models], sizes


def detections_from_message(msg: PointCloud2, world_frame: str) -> tuple[int, np.ndarray]:
    """(stamp_ns, DETECTION_DTYPE records) of a detections message; ValueError when it is not
    one (wrong fields, truncated data, another frame)."""
    frame = msg.header.frame_id.lstrip("/")
    if frame and frame != world_frame.lstrip("/"):
        raise ValueError(f"detections are in frame '{msg.header.frame_id}', expected '{world_frame}'")
    return stamp_to_ns(msg.header.stamp), pointcloud2_to_records(msg, DETECTION_DTYPE)


def fused_message(records: np.ndarray, stamp_ns: int, world_frame: str) -> PointCloud2:
    return records_to_pointcloud2(records, make_header(stamp_ns, world_frame))


def fused_markers(records: np.ndarray, header: Header, class_names: list[str],
                  sizes: list[tuple[float, float, float]]) -> MarkerArray:
    """The detector's target markers (DELETEALL first, a box of the class' size per target, a
    label), coloured by class (faint when not declared), the label also giving the number of
    UAVs that saw the target."""
    out = target_markers(records, header, class_names, sizes, ns="atr/fused")
    for m in out.markers:
        if m.action != Marker.ADD:
            continue
        i = m.id                 # target_markers gives record i's box and label the id i
        if m.type == Marker.TEXT_VIEW_FACING:
            n = int(records["n_uavs"][i])
            m.text += f" ({n} UAV{'s' if n != 1 else ''})"
        else:
            r, g, b = CLASS_COLOURS[int(records["class_id"][i]) % len(CLASS_COLOURS)]
            m.color = ColorRGBA(r=r, g=g, b=b, a=0.9 if records["declared"][i] else 0.3)
    return out


class UavView:
    """One UAV's poses (stamp-matched, interpolated) and camera, giving each frame's FrameView."""

    def __init__(self, world_frame: str, pose_capacity: int = 256, camera_mount=None):
        self.world_frame = world_frame
        self.poses = PoseBuffer(pose_capacity)
        self.camera: PinholeCamera | None = None
        # NS/pose may be the body pose: the detector's own body->optical mount (same parameter)
        self.mount = mount_transform(camera_mount) if camera_mount is not None else None

    def add_pose(self, msg: PoseStamped) -> None:
        """ValueError when the pose is unusable (another frame, NaN, not a rotation)."""
        frame = msg.header.frame_id.lstrip("/")
        if frame and frame != self.world_frame.lstrip("/"):
            raise ValueError(f"pose is in frame '{msg.header.frame_id}', expected '{self.world_frame}'")
        self.poses.add(stamp_to_ns(msg.header.stamp), pose_to_camera_pose(msg))

    def add_camera_info(self, msg: CameraInfo) -> None:
        self.camera = camera_info_to_camera(msg)

    def view_at(self, stamp_ns: int, params: FusionParams) -> tuple[FrameView | None, str]:
        """(FrameView, '') of the frame at `stamp_ns`, or (None, reason)."""
        if self.camera is None:
            return None, "no_camera_info"
        try:
            pose = self.poses.lookup(stamp_ns, params.max_pose_age)
        except LookupError:
            return None, "no_pose"
        if self.mount is not None:
            pose = pose.compose(*self.mount)
        return FrameView(self.camera, pose, params.ground_height, params.max_range), ""


def security_state(argv: list[str] | None = None, env=None) -> dict[str, str]:
    """The DDS security this process runs with, from rcl's environment and the --enclave
    argument: {'security': 'enforce' | 'permissive' | 'off', 'keystore': ..., 'enclave': ...}."""
    env = os.environ if env is None else env
    argv = sys.argv if argv is None else argv
    enclave = env.get("ROS_SECURITY_ENCLAVE_OVERRIDE", "")
    for i, a in enumerate(argv):
        if a in ("--enclave", "-e") and i + 1 < len(argv):
            enclave = enclave or argv[i + 1]
        elif a.startswith("--enclave="):
            enclave = enclave or a.split("=", 1)[1]
    if env.get("ROS_SECURITY_ENABLE", "").lower() != "true":
        return {"security": "off", "keystore": "", "enclave": enclave}
    strategy = env.get("ROS_SECURITY_STRATEGY", "").lower()
    return {"security": "enforce" if strategy == "enforce" else "permissive",
            "keystore": env.get("ROS_SECURITY_KEYSTORE", ""), "enclave": enclave or "/"}


# --- the node ------------------------------------------------------------------------------------

@dataclass
class UavState:
    ns: str
    topic: str
    view: UavView
    added: float                                   # monotonic time of subscribing
    last_rx: float | None = None
    messages: int = 0
    stale: bool = False
    deadline_missed: int = 0
    incompatible_qos: int = 0
    no_view: dict = field(default_factory=dict)
    rejected: dict = field(default_factory=dict)
    subscriptions: list = field(default_factory=list)
    publishers: int = 0                            # publishers on the detection topic, last seen
    contested_by: list = field(default_factory=list)   # their nodes, when more than one


class FusionNode(Node):
    def __init__(self, **kwargs):
        super().__init__("fusion", **kwargs)
        self._guard = ParameterGuard(self, PARAMETERS, on_change=self._on_parameters, cross_check=self._cross_check)
        self.params = FusionParams.from_ros(declare(self, PARAMETERS))
        self.classes, self.class_names, self.sizes = load_classes(self.params)
        self.fuser = make_fuser(self.params.method, self.params, self.classes)
        self._guard.active = True

        self.health = PipelineHealth.for_period(f"atr_ros fusion: {self.get_fully_qualified_name()}",
                                                DIAGNOSTICS_PERIOD_S, hardware_id=self.get_namespace(),
                                                input_name="detection message")
        self.health.set_value("method", self.params.method)
        self.pub_fused = self.create_publisher(PointCloud2, "atr/fused", reliable_qos(10),
                                               qos_overriding_options=overridable())
        self.pub_markers = self.create_publisher(MarkerArray, "atr/fused_markers", reliable_qos(2),
                                                 qos_overriding_options=overridable())
        self.pub_diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", diagnostics_qos(),
                                                     qos_overriding_options=overridable())
        self.uavs: dict[str, UavState] = {}
        self._ignored: set[str] = set()            # detection topics outside uav_namespaces
        self.security = security_state()
        self._last_frame = time.monotonic()
        for t in self.params.input_topics:
            self._subscribe(self.resolve_topic_name(t))
        if not self.params.input_topics:
            self._discover()
            self.create_timer(1.0, self._discover)
        self._publish_timer = self.create_timer(1.0 / self.params.publish_rate, self._publish)
        self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics)
        sec = self.security
        self.get_logger().info(
            f"DDS security: {sec['security']}" + (f" (keystore {sec['keystore']}, enclave {sec['enclave']})"
                                                  if sec["security"] != "off" else
                                                  ": any process on the domain can publish detections"))

    def started(self) -> None:
        """Called by run_node once the start-up checks passed."""
        self.get_logger().info(
            f"fusion ready: method {self.params.method}, classes {', '.join(self.class_names)}, "
            f"inputs {', '.join(self.params.input_topics) or 'discovered (' + ', '.join(self.params.uav_namespaces) + ')'}")

    def ignored_parameter(self, name: str) -> bool:
        """qos_overrides of the inputs of UAVs that have not joined yet: declared when it
        subscribes to them, so the start-up check lets them pass."""
        return name.startswith("qos_overrides.") and any(
            f"{suffix}.subscription" in name for suffix in INPUT_SUFFIXES)

    # --- parameters -------------------------------------------------------------------------------

    def _cross_check(self, values: dict) -> str | None:
        try:
            FusionParams.from_ros(values)
        except ValueError as e:
            return str(e)
        return None

    def _on_parameters(self, changes: dict) -> None:
        self.params = self.params.with_ros(changes)
        self.fuser.set_params(self.params)
        if "publish_rate" in changes:
            self.destroy_timer(self._publish_timer)
            self._publish_timer = self.create_timer(1.0 / self.params.publish_rate, self._publish)
        self.get_logger().info("parameters changed: " + ", ".join(f"{k}={v}" for k, v in changes.items()))

    # --- inputs -----------------------------------------------------------------------------------

    def _discover(self) -> None:
        for name, types in self.get_topic_names_and_types():
            if not name.endswith(DETECTIONS_SUFFIX) or POINTCLOUD2 not in types or namespace_of(name) in self.uavs:
                continue
            if namespace_allowed(namespace_of(name), self.params.uav_namespaces):
                self._subscribe(name)
            elif name not in self._ignored:
                self._ignored.add(name)
                self.get_logger().warning(f"not fusing {name}: its namespace is not in uav_namespaces "
                                          f"({', '.join(self.params.uav_namespaces)})")
                self.health.set_value("ignored_topics", len(self._ignored))

    def _subscribe(self, topic: str) -> None:
        ns = namespace_of(topic)
        if ns in self.uavs:
            return
        st = UavState(ns, topic, UavView(self.params.world_frame, camera_mount=self.params.camera_mount),
                      time.monotonic())
        self.uavs[ns] = st
        qos = sensor_data_qos(10)
        if self.params.input_deadline > 0:
            qos = QoSProfile(history=qos.history, depth=qos.depth, reliability=qos.reliability,
                             durability=qos.durability, deadline=Duration(seconds=self.params.input_deadline))
        events = SubscriptionEventCallbacks(deadline=lambda e, s=st: self._on_deadline(s, e),
                                            incompatible_qos=lambda e, s=st: self._on_incompatible(s, e))
        st.subscriptions = [
            self.create_subscription(PointCloud2, topic, lambda m, s=st: self._on_detections(s, m), qos,
                                     event_callbacks=events, qos_overriding_options=overridable()),
            self.create_subscription(PoseStamped, f"{ns}/pose", lambda m, s=st: self._on_pose(s, m),
                                     sensor_data_qos(50), qos_overriding_options=overridable()),
            self.create_subscription(CameraInfo, f"{ns}/camera/camera_info",
                                     lambda m, s=st: self._on_camera_info(s, m), sensor_data_qos(5),
                                     qos_overriding_options=overridable()),
        ]
        self.get_logger().info(f"fusing {topic} (UAV {ns or '/'})")

    def _reject(self, st: UavState, what: str, e: Exception, counted: bool = False) -> None:
        """Count (unless the core counted it already: `counted`) and say, throttled, why an input
        was not taken."""
        if not counted:
            st.rejected[what] = st.rejected.get(what, 0) + 1
        self.health.note_rejected(what)
        self.get_logger().warning(f"{st.ns}: rejected {what}: {e}", throttle_duration_sec=WARN_THROTTLE_S)

    def _on_pose(self, st: UavState, msg: PoseStamped) -> None:
        try:
            st.view.add_pose(msg)
        except ValueError as e:
            self._reject(st, "pose", e)

    def _on_camera_info(self, st: UavState, msg: CameraInfo) -> None:
        try:
            st.view.add_camera_info(msg)
        except ValueError as e:
            self._reject(st, "camera_info", e)

    def _on_detections(self, st: UavState, msg: PointCloud2) -> None:
        t0 = time.perf_counter()
        now = time.monotonic()
        if st.stale:
            self.get_logger().info(f"{st.ns}: detections again after being stale")
        st.last_rx, st.stale = now, False
        st.messages += 1
        self.health.note_received()
        if self._contested(st):
            self._reject(st, "contested", ValueError(
                f"{st.publishers} publishers on {st.topic} ({', '.join(st.contested_by)}); "
                "its frames are refused until only one is left"))
            return
        try:
            stamp, recs = detections_from_message(msg, self.params.world_frame)
            view, why = st.view.view_at(stamp, self.params)
            clock = self.get_clock().now().nanoseconds
            result = self.fuser.add_frame(st.ns, stamp, recs, view, clock_ns=clock if clock > 0 else None)
            if view is None and result in ("queued", "late"):
                st.no_view[why] = st.no_view.get(why, 0) + 1
        except Refused as e:        # counted per UAV by the core (SourceStats.refused)
            self._reject(st, e.reason, e, counted=True)
            return
        except ValueError as e:
            self._reject(st, "detections", e)
            return
        except Exception as e:  # a bug must not kill the node: count it, say it, go on
            self.health.note_skipped("fusion_error")
            self.get_logger().error(f"{st.ns}: frame failed: {type(e).__name__}: {e}",
                                    throttle_duration_sec=WARN_THROTTLE_S)
            return
        if result == "queued":
            self._last_frame = now       # a re-sent (duplicate) frame does not hold the queue back
        dt = time.perf_counter() - t0
        self.health.note_processed(dt, dt)

    def _contested(self, st: UavState) -> bool:
        """Whether more than one publisher sends on the UAV's detection topic (one of them is not
        its detector: its frames cannot be told apart, so none is fused). The count is a local
        graph query; the publishers' names are looked up only when it changes."""
        n = self.count_publishers(st.topic)
        if n != st.publishers:
            st.publishers = n
            infos = self.get_publishers_info_by_topic(st.topic) if n > 1 else []
            st.contested_by = sorted(f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos)
            if n > 1:
                self.get_logger().warning(f"{st.ns}: {n} publishers on {st.topic} ({', '.join(st.contested_by)}): "
                                          "its frames are refused until only one is left")
            elif st.rejected.get("contested"):
                self.get_logger().info(f"{st.ns}: one publisher on {st.topic} again; fusing it")
        return n > 1

    def _on_deadline(self, st: UavState, event) -> None:
        st.deadline_missed = int(event.total_count)
        self._mark_stale(st, f"missed its {self.params.input_deadline:.2f} s deadline")

    def _on_incompatible(self, st: UavState, event) -> None:
        st.incompatible_qos = int(event.total_count)
        self.get_logger().warning(f"{st.topic}: a publisher offers an incompatible QoS (policy "
                                  f"{event.last_policy_kind}); with input_deadline > 0 it must offer "
                                  "a deadline at least as short", throttle_duration_sec=WARN_THROTTLE_S)

    def _mark_stale(self, st: UavState, why: str) -> None:
        if not st.stale:
            st.stale = True
            self.get_logger().warning(f"{st.ns}: stale ({why}); its silence is not used as evidence")

    # --- outputs ----------------------------------------------------------------------------------

    def _publish(self) -> None:
        # A quiet input: fuse what waits in the reorder window instead of holding it forever.
        if self.fuser.pending and time.monotonic() - self._last_frame > max(self.params.reorder_window, 0.1):
            self.fuser.flush()
        recs = self.fuser.fused()
        stamp = self.fuser.time_ns if self.fuser.time_ns is not None else self.get_clock().now().nanoseconds
        header = make_header(stamp, self.params.world_frame)
        self.pub_fused.publish(records_to_pointcloud2(recs, header))
        self.pub_markers.publish(fused_markers(recs, header, self.class_names, self.sizes))

    def _uav_status(self, st: UavState, now: float) -> DiagnosticStatus:
        src = self.fuser.sources.get(st.ns)
        age = now - (st.last_rx if st.last_rx is not None else st.added)
        if age > self.params.stale_timeout:
            self._mark_stale(st, f"no detections for {age:.1f} s")
        if st.stale:
            level = DiagnosticStatus.STALE
            message = "stale: no detections received" if st.last_rx is None else f"stale: silent for {age:.1f} s"
        elif st.publishers > 1:
            level = DiagnosticStatus.ERROR
            message = f"contested: {st.publishers} publishers on {st.topic}, its frames are refused"
        elif st.incompatible_qos:
            level, message = DiagnosticStatus.WARN, "a publisher offers an incompatible QoS"
        else:
            level, message = DiagnosticStatus.OK, "receiving"
        values = {"topic": st.topic, "messages": st.messages, "stale": str(st.stale).lower(),
                  "seconds_since_last": f"{age:.2f}", "deadline_missed": st.deadline_missed,
                  "publishers": st.publishers}
        if st.contested_by:
            values["contested_by"] = ", ".join(st.contested_by)
        if src is not None:
            values.update(frames_fused=src.frames, detections=src.detections, late=src.late,
                          dropped_late=src.dropped_late,
                          duplicates=src.duplicates, no_world=src.no_world, invalid=src.invalid,
                          no_view=src.no_view,
                          last_stamp=f"{src.last_stamp_ns / 1e9:.3f}" if src.last_stamp_ns is not None else "none")
            values.update({f"refused.{k}": v for k, v in sorted(src.refused.items())})
        values.update({f"no_view.{k}": v for k, v in sorted(st.no_view.items())})
        values.update({f"rejected.{k}": v for k, v in sorted(st.rejected.items())})
        return DiagnosticStatus(level=level, name=f"atr_ros fusion: {st.ns or '/'}", message=message,
                                hardware_id=st.ns or "/",
                                values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])

    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        for k, v in self.fuser.stats().items():
            self.health.set_value(k, v)
        self.health.set_value("uavs", len(self.uavs))
        for k in ("security", "keystore", "enclave"):
            if self.security[k]:
                self.health.set_value(k, self.security[k])
        self.health.set_value("stale_uavs", sum(st.stale for st in self.uavs.values()))
        arr = DiagnosticArray(header=Header(stamp=self.get_clock().now().to_msg()))
        arr.status = [self.health.status()] + [self._uav_status(st, now) for _, st in sorted(self.uavs.items())]
        self.pub_diagnostics.publish(arr)


def help_text() -> str:
    return ("The fusion node (atr_ros): the atr/detections of several UAVs in, fused targets out.\n"
            "Topics: NS/atr/detections, NS/pose, NS/camera/camera_info in; atr/fused, atr/fused_markers,\n"
            "/diagnostics out. Parameters:\n"
            + parameters_help(PARAMETERS, [
                ("qos_overrides.<topic>.<publisher|subscription>.<history|depth|reliability> (fixed at start)",
                 "QoS of any of the node's topics (rclpy QoSOverridingOptions)")]))


def main(argv: list[str] | None = None) -> int:
    return run_node("fusion", FusionNode, argv, help_text)


if __name__ == "__main__":
    sys.exit(main())
