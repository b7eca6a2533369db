"""Record layouts shared by every layer: detections, ground truth and fused targets.

Each is a packed little-endian numpy structured dtype whose field order and types are exactly
the PointCloud2 layouts of the public interface (README, "Detections layout" etc.), so an array
of records *is* a PointCloud2 payload: conversion is a byte copy, not a loop.
"""
from __future__ import annotations

import numpy as np

#: One candidate of one frame (topic ``atr/detections``).
DETECTION_DTYPE = np.dtype([
    ("x", "<f4"), ("y", "<f4"), ("z", "<f4"),      # world footprint centre on the ground (NaN: unknown)
    ("u", "<f4"), ("v", "<f4"),                    # image pixel (column, row) of that point
    ("score", "<f4"),                              # normalised dual statistic a*z1 + (1-a)*z2, [0, 1]
    ("z1", "<f4"),                                 # normalised first metric, 1 = best
    ("z2", "<f4"),                                 # normalised second metric, 1 = best
    ("azimuth", "<f4"),                            # target yaw in the world frame, radians
    ("class_id", "<u2"),
    ("declared", "u1"),                            # 1: passes both thresholds of its class
])

#: One target inside a simulated frame's field of view (topic ``ground_truth``).
GROUND_TRUTH_DTYPE = np.dtype([
    ("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
    ("u", "<f4"), ("v", "<f4"),
    ("azimuth", "<f4"),
    ("class_id", "<u2"),
    ("visible", "<f4"),                            # visible fraction of the target, 0..1
])

#: One fused target (topic ``atr/fused``).
FUSED_DTYPE = np.dtype([
    ("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
    ("score", "<f4"),                              # existence probability, [0, 1]
    ("azimuth", "<f4"),
    ("class_id", "<u2"),
    ("track_id", "<u4"),
    ("n_obs", "<u4"),
    ("n_uavs", "<u2"),
    ("declared", "u1"),
])


def empty(dtype: np.dtype, n: int = 0) -> np.ndarray:
    """An array of `n` records, float fields NaN and integer fields 0."""
    out = np.zeros(n, dtype=dtype)
    for name in dtype.names:
        if dtype[name].kind == "f":
            out[name] = np.nan
    return out
