"""Fusion of detections across frames and UAVs (thesis chapter 5, and beyond). Pure: no ROS.

    fuser = make_fuser("evidence", params, classes)       # or "geometric", "relative"
    fuser.add_frame("/uav1", stamp_ns, detections, view, clock_ns)  # DETECTION_DTYPE, FrameView or None;
                                                            # Refused when the admission checks say no
    targets = fuser.fused(now_ns)                          # FUSED_DTYPE

The node (`atr_ros.nodes.fusion`) and `atr fuse` (`atr_ros.tools.fuse`) both drive this API.
"""
from __future__ import annotations

from .admission import Refused, namespace_allowed
from .common import ClassInfo, Frame, Fuser, SourceStats, class_infos
from .evidence import EvidenceFuser, detection_probability, effective_count, hit_llr, miss_llr
from .geometric import GeometricFuser
from .params import METHODS, PARAMETERS, SPECS, FusionParams, ParamSpec
from .relative import RelativeFuser

FUSERS = {"evidence": EvidenceFuser, "geometric": GeometricFuser, "relative": RelativeFuser}


def make_fuser(method: str | None = None, params: FusionParams | None = None,
               classes: list[ClassInfo] | None = None) -> Fuser:
    """A fuser of `method` (default: params.method). `classes` (index = class_id) gives names,
    sizes and symmetries; build it from the targets file with `class_infos(load_targets(path))`."""
    params = params if params is not None else FusionParams()
    method = method or params.method
    if method not in FUSERS:
        raise ValueError(f"unknown fusion method {method!r} (one of {', '.join(METHODS)})")
    if params.method != method:
        params = params.with_ros({"method": method})
    return FUSERS[method](params, classes)


__all__ = ["ClassInfo", "EvidenceFuser", "FUSERS", "Frame", "Fuser", "FusionParams", "GeometricFuser",
           "METHODS", "PARAMETERS", "ParamSpec", "Refused", "RelativeFuser", "SPECS", "SourceStats", "class_infos",
           "detection_probability", "effective_count", "hit_llr", "make_fuser", "miss_llr", "namespace_allowed"]
