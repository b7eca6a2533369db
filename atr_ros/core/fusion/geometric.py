"""`geometric`: the thesis' method 1 (section 5.1), generalised with pose.

The thesis correlates the next image only at the points that correspond to the objects kept so
far, averages each object's scores over the images and keeps an object while the averaged pair
(Z(X', T), Z(X-bar, T')) passes a threshold pair ((210, 265) raw; here normalised z1, z2, see
`atr_ros.core.detect`). "Correspond" needs geometry: the thesis shifts by the known displacement
D of a constant-velocity flight; here every detection carries its ground position (the
detector's geo-registration) and is associated to the tracks by a distance gate whose size
comes from the detection's ground sampling distance (`FrameView.position_covariance`).

What the detector cannot give us is the score of a target in a frame where it fell below T1:
no candidate is published. When the frame's view covers the target, the frame still counts,
with the stand-in pair (miss_z1, miss_z2): z1 below the detector's T1, z2 by default at the
threshold t2 (no candidate says nothing of z2); without a view the frame says nothing about the
target. A target failing the averaged pair is dropped once it has been
averaged over `min_frames` frames (the thesis drops the box after its third image), and stays
dropped: as in the thesis, where later images are correlated only in their new region and at the
kept objects, later candidates at a dropped target's place are absorbed by it (counted as
`suppressed`) instead of starting a new target, until it has not been detected for max_age.
"""
from __future__ import annotations

import numpy as np

from .common import Frame
from .tracking import GeoTrack, TrackerFuser


class GeometricFuser(TrackerFuser):
    method = "geometric"

    def __init__(self, params=None, classes=None):
        super().__init__(params, classes)
        self._avg: dict[int, list[float]] = {}    # track_id -> [sum z1, sum z2, sum score, frames]
        self._dropped: set[int] = set()           # dropped tracks kept to absorb later candidates
        self.counters["suppressed"] = 0

    def _on_birth(self, det, frame: Frame) -> GeoTrack:
        t = GeoTrack(self._new_id(), int(det["class_id"]), frame.stamp_ns, frame.source)
        self._avg[t.track_id] = [float(det["z1"]), float(det["z2"]), float(det["score"]), 1]
        return t

    def _on_hit(self, track: GeoTrack, det, frame: Frame) -> None:
        if track.track_id in self._dropped:
            self.counters["suppressed"] += 1
            return
        a = self._avg[track.track_id]
        a[0] += float(det["z1"])
        a[1] += float(det["z2"])
        a[2] += float(det["score"])
        a[3] += 1

    def _on_miss(self, track: GeoTrack, frame: Frame) -> None:
        if track.track_id in self._dropped:
            return
        p, a = self.params, self._avg[track.track_id]
        a[0] += p.geometric_miss_z1
        a[1] += p.geometric_miss_z2
        a[2] += 0.5 * (p.geometric_miss_z1 + p.geometric_miss_z2)
        a[3] += 1

    def averaged(self, track: GeoTrack) -> tuple[float, float, float, int]:
        """(mean z1, mean z2, mean dual score, frames averaged) of a track."""
        s1, s2, ss, n = self._avg[track.track_id]
        return s1 / n, s2 / n, ss / n, int(n)

    def _passes(self, track: GeoTrack) -> bool:
        if track.track_id in self._dropped:
            return False
        z1, z2, _, _ = self.averaged(track)
        return z1 >= self.params.geometric_t1 and z2 >= self.params.geometric_t2

    def _settle(self, touched: list[GeoTrack], frame: Frame) -> None:
        for t in touched:
            if t.track_id not in self._dropped and not self._passes(t) \
                    and self.averaged(t)[3] >= self.params.geometric_min_frames:
                self._dropped.add(t.track_id)
                self.counters["dropped"] += 1

    def _drop(self, track: GeoTrack, why: str = "dropped") -> None:
        super()._drop(track, why)
        self._avg.pop(track.track_id, None)
        self._dropped.discard(track.track_id)

    def _on_merge(self, keep: GeoTrack, gone: GeoTrack) -> None:
        # a dropped label stays dropped (thesis); two live ones pool their frames
        if keep.track_id not in self._dropped and gone.track_id not in self._dropped:
            a, b = self._avg[keep.track_id], self._avg[gone.track_id]
            for k in range(4):
                a[k] += b[k]

    def _strength(self, track: GeoTrack) -> float:
        return -1.0 if track.track_id in self._dropped else self.averaged(track)[2]

    def _live(self) -> list[GeoTrack]:
        return [t for t in self.tracks.values() if t.track_id not in self._dropped]

    def _records(self) -> np.ndarray:
        live = self._live()
        out = self._empty_fused(len(live))
        for rec, t in zip(out, live):
            self._base_record(t, rec)
            rec["score"] = self.averaged(t)[2]
            rec["declared"] = 1 if self._passes(t) else 0
        return out

    def _track_stats(self) -> dict:
        live = self._live()
        return {"tracks": len(live), "declared": sum(self._passes(t) for t in live),
                "dropped_kept": len(self._dropped)}
