"""PoseBuffer: match an image to a pose by stamp (our message_filters + tf2 lookup).

Poses arrive at their own rate, possibly late and out of order. An image stamped t gets the pose
interpolated between the two buffered poses that bracket t (position linearly, rotation by slerp),
provided both are within `max_age_s` of t; otherwise the nearest pose within `max_age_s`; otherwise
the frame is skipped with the reason in a LookupError.
"""
from __future__ import annotations

import bisect

import numpy as np

from atr_ros.core.camera import CameraPose, matrix_to_quaternion, quaternion_to_matrix


def slerp(q0: np.ndarray, q1: np.ndarray, s: float) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions (x, y, z, w), shortest arc."""
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    d = float(np.dot(q0, q1))
    if d < 0.0:
        q1, d = -q1, -d
    if d > 0.9995:  # nearly parallel: lerp is exact enough and avoids dividing by sin(~0)
        q = q0 + s * (q1 - q0)
        return q / np.linalg.norm(q)
    th = np.arccos(d)
    return (np.sin((1 - s) * th) * q0 + np.sin(s * th) * q1) / np.sin(th)


class PoseBuffer:
    """A bounded, stamp-ordered buffer of CameraPoses (oldest dropped beyond `capacity`)."""

    def __init__(self, capacity: int = 256):
        if capacity < 2:
            raise ValueError("PoseBuffer capacity must be at least 2")
        self.capacity = int(capacity)
        self._stamps: list[int] = []
        self._poses: list[CameraPose] = []

    def __len__(self) -> int:
        return len(self._stamps)

    @property
    def latest_ns(self) -> int | None:
        return self._stamps[-1] if self._stamps else None

    def add(self, stamp_ns: int, pose: CameraPose) -> None:
        stamp_ns = int(stamp_ns)
        i = bisect.bisect_left(self._stamps, stamp_ns)
        if i < len(self._stamps) and self._stamps[i] == stamp_ns:
            self._poses[i] = pose       # same stamp: the newer message replaces the older
            return
        self._stamps.insert(i, stamp_ns)
        self._poses.insert(i, pose)
        if len(self._stamps) > self.capacity:
            del self._stamps[0], self._poses[0]

    def clear(self) -> None:
        self._stamps.clear()
        self._poses.clear()

    def lookup(self, stamp_ns: int, max_age_s: float) -> CameraPose:
        """The pose at `stamp_ns`; LookupError (with the reason) when none is close enough."""
        if not self._stamps:
            raise LookupError("no pose received yet")
        t = int(stamp_ns)
        max_ns = int(max_age_s * 1e9)
        i = bisect.bisect_left(self._stamps, t)
        if i < len(self._stamps) and self._stamps[i] == t:
            return self._poses[i]
        before = i - 1 if i > 0 else None
        after = i if i < len(self._stamps) else None
        if before is not None and after is not None:
            t0, t1 = self._stamps[before], self._stamps[after]
            if t - t0 <= max_ns and t1 - t <= max_ns:
                return self._interpolate(before, after, (t - t0) / (t1 - t0))
        cands = [j for j in (before, after) if j is not None]
        j = min(cands, key=lambda k: abs(self._stamps[k] - t))
        gap = abs(self._stamps[j] - t)
        if gap <= max_ns:
            return self._poses[j]
        raise LookupError(f"no pose within {max_age_s:.3f} s of the image (nearest is {gap / 1e9:.3f} s away)")

    def _interpolate(self, i0: int, i1: int, s: float) -> CameraPose:
        p0, p1 = self._poses[i0], self._poses[i1]
        q = slerp(matrix_to_quaternion(p0.R), matrix_to_quaternion(p1.R), s)
        return CameraPose(quaternion_to_matrix(q), (1 - s) * p0.t + s * p1.t)
