"""QoS profiles of the package's topics (REP-2003).

Inputs are sensor data: best effort, volatile, shallow. A best-effort volatile reader matches
both reliable and best-effort writers (a camera driver, `atr play` with a bag's offered QoS), and
a depth of 1 on images means a slow detector never queues stale frames. Outputs are reliable so
a recorder or the fusion node gets every detection message.

Every publisher and subscription of the nodes takes `overridable()` options: rclpy then declares
read-only parameters `qos_overrides.<topic>.<publisher|subscription>.<history|depth|reliability>`
that a params file (or `-p`) sets, as image_pipeline's nodes do with QoSOverridingOptions.
"""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.qos_overriding_options import QoSOverridingOptions


def sensor_data_qos(depth: int = 1) -> QoSProfile:
    """Best effort, volatile, keep last `depth` (the image input uses depth 1)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth),
                      reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE)


def reliable_qos(depth: int = 10) -> QoSProfile:
    """Reliable, volatile, keep last `depth`: detections, markers, annotated images."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth),
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def latched_qos() -> QoSProfile:
    """Reliable, transient local, keep last 1: a value a late-joining subscriber still receives
    (the scenario's full ground truth, the class list)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def camera_qos() -> QoSProfile:
    """What a camera driver offers on its image and camera_info topics: image_transport's
    default publisher profile (rmw_qos_profile_default: reliable, volatile, keep last 10). A
    reliable offer serves both a reliable subscriber (RViz's image view by default) and a
    best-effort one (the detector)."""
    return reliable_qos(depth=10)


def overridable() -> QoSOverridingOptions:
    """The qos_overrides parameters of one publisher or subscription (history, depth,
    reliability: rclpy's default policies)."""
    return QoSOverridingOptions.with_default_policies()


def diagnostics_qos() -> QoSProfile:
    """What diagnostic_aggregator and ros2 topic echo expect on /diagnostics."""
    return reliable_qos(depth=10)
