"""Ground-position tracks shared by the `geometric` and `evidence` methods.

Targets are stationary (the thesis' assumption), so a track's position is the information-
weighted mean of its detections' ground positions: with each detection's 2x2 covariance R_k
(from `FrameView.position_covariance`), P^-1 = sum R_k^-1 and x = P sum R_k^-1 z_k. A detection
is associated to a track of its class when the Mahalanobis distance with S = P + R is inside
the gate (and the Euclidean distance under a cap), one detection per track per frame, by a
globally optimal assignment (Hungarian algorithm).

Two targets of one class cannot stand closer than half the class size (they would overlap), so
a detection that the gate left unassigned but that lies that close to a track of its class is
that track's (or, when the track already has one this frame, a duplicate of it: absorbed), and
two tracks of one class that come that close are one target: merged into the older. A duplicate
track would otherwise steal the hits of the true one, and each would count the other's frames
as misses.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linear_sum_assignment

from atr_ros.core.footprint import FrameView

from .common import Frame, Fuser, capped, circular_mean, yaw_phase

_INFEASIBLE = 1e12


class GeoTrack:
    """A stationary target on the ground, of one class; `owner` is the source that started it
    (whose track budget it counts against)."""

    def __init__(self, track_id: int, class_id: int, stamp_ns: int, owner: str = ""):
        self.track_id = track_id
        self.class_id = class_id
        self.owner = owner
        self.info = np.zeros((2, 2))        # sum of R^-1
        self.info_vec = np.zeros(2)         # sum of R^-1 z
        self.z_sum = 0.0
        self.z_n = 0
        self.az_cos = 0.0
        self.az_sin = 0.0
        self.n_obs = 0
        self.detected_by: set[str] = set()
        self.first_ns = stamp_ns
        self.last_detected_ns = stamp_ns

    @property
    def xy(self) -> np.ndarray:
        return np.linalg.solve(self.info, self.info_vec)

    @property
    def cov(self) -> np.ndarray:
        return np.linalg.inv(self.info)

    def add_detection(self, det, cov: np.ndarray, source: str, stamp_ns: int, period: float) -> None:
        w = np.linalg.inv(cov)
        z = np.array([float(det["x"]), float(det["y"])])
        self.info += w
        self.info_vec += w @ z
        if math.isfinite(float(det["z"])):
            self.z_sum += float(det["z"])
            self.z_n += 1
        c, s = yaw_phase(float(det["azimuth"]), period)
        weight = max(float(det["score"]), 1e-3)
        self.az_cos += weight * c
        self.az_sin += weight * s
        self.n_obs += 1
        self.detected_by.add(source)
        self.last_detected_ns = max(self.last_detected_ns, stamp_ns)

    def height(self, ground_height: float) -> float:
        return self.z_sum / self.z_n if self.z_n else ground_height

    def absorb(self, other: "GeoTrack") -> None:
        """Take over the detections of `other` (the same target, tracked twice)."""
        self.info += other.info
        self.info_vec += other.info_vec
        self.z_sum += other.z_sum
        self.z_n += other.z_n
        self.az_cos += other.az_cos
        self.az_sin += other.az_sin
        self.n_obs += other.n_obs
        self.detected_by |= other.detected_by
        self.first_ns = min(self.first_ns, other.first_ns)
        self.last_detected_ns = max(self.last_detected_ns, other.last_detected_ns)


def angle_sigma(view: FrameView, pixel_sigma: float, attitude_sigma_deg: float) -> float:
    """Angular noise (radians) of a ray: pixel noise over the focal length, plus attitude noise."""
    f = 0.5 * (view.camera.fx + view.camera.fy)
    return math.hypot(pixel_sigma / f, math.radians(attitude_sigma_deg))


def associate(track_xy: np.ndarray, track_cov: np.ndarray, track_class: np.ndarray,
              det_xy: np.ndarray, det_cov: np.ndarray, det_class: np.ndarray,
              gate_sigma: float, max_distance: float) -> list[tuple[int, int]]:
    """(track index, detection index) pairs: same class, Mahalanobis distance <= gate_sigma with
    S = P_track + R_det, Euclidean distance <= max_distance; minimum total squared distance."""
    nt, nd = len(track_xy), len(det_xy)
    if nt == 0 or nd == 0:
        return []
    diff = det_xy[None, :, :] - track_xy[:, None, :]                     # (nt, nd, 2)
    near = (np.hypot(diff[..., 0], diff[..., 1]) <= max_distance) & (track_class[:, None] == det_class[None, :])
    if not near.any():
        return []
    cost = np.full((nt, nd), _INFEASIBLE)
    ti, di = np.nonzero(near)
    S = track_cov[ti] + det_cov[di]
    d = diff[ti, di]
    m2 = np.einsum("ni,nij,nj->n", d, np.linalg.inv(S), d)
    ok = m2 <= gate_sigma ** 2
    cost[ti[ok], di[ok]] = m2[ok]
    rows = np.nonzero((cost < _INFEASIBLE).any(axis=1))[0]
    cols = np.nonzero((cost < _INFEASIBLE).any(axis=0))[0]
    if len(rows) == 0:
        return []
    sub = cost[np.ix_(rows, cols)]
    r, c = linear_sum_assignment(sub)
    return [(int(rows[a]), int(cols[b])) for a, b in zip(r, c) if sub[a, b] < _INFEASIBLE]


class TrackerFuser(Fuser):
    """Frame update of the position-based methods: associate, update hits, start tracks, count
    misses inside the frame's view. Subclasses say what a hit, a birth and a miss mean."""

    def __init__(self, params=None, classes=None):
        super().__init__(params, classes)
        self.tracks: dict[int, GeoTrack] = {}

    # -- hooks ----------------------------------------------------------------------------------

    def _on_hit(self, track: GeoTrack, det, frame: Frame) -> None:
        raise NotImplementedError

    def _on_birth(self, det, frame: Frame) -> GeoTrack | None:
        raise NotImplementedError

    def _on_miss(self, track: GeoTrack, frame: Frame) -> None:
        raise NotImplementedError

    def _settle(self, touched: list[GeoTrack], frame: Frame) -> None:
        """After a frame: decide on the tracks it touched (drop, declare)."""

    def _strength(self, track: GeoTrack) -> float:
        raise NotImplementedError

    def _on_merge(self, keep: GeoTrack, gone: GeoTrack) -> None:
        """Combine the method's state of `gone` into `keep` (the positions are combined already)."""
        raise NotImplementedError

    def exclusion_radius(self, class_id: int) -> float:
        """Two targets of this class cannot stand closer than this (half the class size)."""
        return min(0.5 * self.class_info(class_id).size, self.params.max_gate_distance)

    # -- the frame update -----------------------------------------------------------------------

    def measurement_covariances(self, xy: np.ndarray, view: FrameView | None) -> np.ndarray:
        p = self.params
        if view is None:
            return np.broadcast_to(np.eye(2) * p.default_position_sigma ** 2, (len(xy), 2, 2)).copy()
        return view.position_covariance(xy, angle_sigma(view, p.pixel_sigma, p.attitude_sigma_deg),
                                        p.min_position_sigma)

    def in_view(self, tracks: list[GeoTrack], view: FrameView) -> np.ndarray:
        """Which tracks this frame could have detected: inside the image by half the target's image
        size, plus the image size of the position uncertainty (min_position_sigma: a target that
        may be just outside is not counted as missed), plus edge_margin_px; within max_range."""
        if not tracks:
            return np.zeros(0, dtype=bool)
        xy = np.array([t.xy for t in tracks])
        half = np.array([0.5 * self.class_info(t.class_id).size for t in tracks])
        margin = view.pixel_extent(xy, half + self.params.min_position_sigma) + self.params.edge_margin_px
        return view.contains(xy, margin)

    def _update(self, frame: Frame) -> None:
        dets = frame.detections
        world = np.isfinite(dets["x"]) & np.isfinite(dets["y"])
        self._count_no_world(frame, int((~world).sum()))
        d = dets[world]
        xy = np.column_stack([d["x"], d["y"]]).astype(float) if len(d) else np.zeros((0, 2))
        cov = self.measurement_covariances(xy, frame.view)
        tracks = list(self.tracks.values())
        pairs = []
        if tracks and len(d):
            pairs = associate(np.array([t.xy for t in tracks]), np.array([t.cov for t in tracks]),
                              np.array([t.class_id for t in tracks]), xy, cov,
                              d["class_id"].astype(int), self.params.gate_sigma, self.params.max_gate_distance)
        touched: list[GeoTrack] = []
        hit = set()
        used = {di for _, di in pairs}
        pairs = list(pairs)
        # detections the gate left out but that overlap a track of their class: that track's
        if tracks:
            txy = np.array([t.xy for t in tracks])
            tcls = np.array([t.class_id for t in tracks])
            taken = {ti for ti, _ in pairs}
            for di in sorted(set(range(len(d))) - used, key=lambda i: -float(d["score"][i])):
                c = int(d["class_id"][di])
                dist = np.where(tcls == c, np.hypot(*(txy - xy[di]).T), np.inf)
                ti = int(np.argmin(dist))
                if dist[ti] > self.exclusion_radius(c):
                    continue
                used.add(di)
                if ti in taken:
                    self.counters["absorbed"] += 1      # a second candidate on one target in one frame
                else:
                    taken.add(ti)
                    pairs.append((ti, di))
        for ti, di in pairs:
            t = tracks[ti]
            t.add_detection(d[di], cov[di], frame.source, frame.stamp_ns,
                            self.class_info(t.class_id).symmetry)
            self._on_hit(t, d[di], frame)
            hit.add(ti)
            touched.append(t)
        if frame.view is not None and tracks:
            seen = self.in_view(tracks, frame.view)
            for ti in np.nonzero(seen)[0]:
                if int(ti) not in hit:
                    self._on_miss(tracks[ti], frame)
                    touched.append(tracks[ti])
        for di in range(len(d)):
            if di in used:
                continue
            t = self._on_birth(d[di], frame)
            if t is None:
                continue
            t.add_detection(d[di], cov[di], frame.source, frame.stamp_ns, self.class_info(t.class_id).symmetry)
            self.tracks[t.track_id] = t
            touched.append(t)
        touched = self._merge_overlapping(touched)
        self._settle(touched, frame)

    def _merge_overlapping(self, touched: list[GeoTrack]) -> list[GeoTrack]:
        """Merge every touched track with any track of its class closer than the exclusion
        radius (into the older one, whose track_id stays); returns the touched tracks left."""
        if not touched or len(self.tracks) < 2:
            return touched
        all_tracks = list(self.tracks.values())
        pos = np.array([t.xy for t in all_tracks])
        cls = np.array([t.class_id for t in all_tracks])
        index = {t.track_id: i for i, t in enumerate(all_tracks)}
        alive = np.ones(len(all_tracks), dtype=bool)
        kept: list[GeoTrack] = []
        for t in touched:
            i = index.get(t.track_id)
            if i is None or not alive[i]:
                continue
            near = alive & (cls == t.class_id) & (np.hypot(*(pos - pos[i]).T) < self.exclusion_radius(t.class_id))
            near[i] = False
            for j in np.flatnonzero(near):
                a, b = all_tracks[i], all_tracks[j]
                keep, gone = (a, b) if a.track_id < b.track_id else (b, a)
                keep.absorb(gone)
                self._on_merge(keep, gone)
                self._drop(gone, "merged")
                k, g = index[keep.track_id], index[gone.track_id]
                alive[g] = False
                pos[k] = keep.xy
                kept.append(keep)
                i = k
        out = []
        for t in touched + kept:
            if t.track_id in self.tracks and t not in out:
                out.append(t)
        return out

    def _drop(self, track: GeoTrack, why: str = "dropped") -> None:
        if self.tracks.pop(track.track_id, None) is not None:
            self.counters[why] += 1

    def _prune_age(self, oldest_ns: int) -> None:
        for t in [t for t in self.tracks.values() if t.last_detected_ns < oldest_ns]:
            self._drop(t, "pruned_age")

    def _cap(self) -> None:
        for t, why in capped(list(self.tracks.values()), lambda t: t.owner,
                             lambda t: (self._strength(t), t.last_detected_ns), self.params.max_tracks,
                             self.params.max_tracks_per_uav):
            self._drop(t, why)

    def _base_record(self, t: GeoTrack, rec) -> None:
        x, y = t.xy
        rec["x"], rec["y"] = x, y
        rec["z"] = t.height(self.params.ground_height)
        rec["azimuth"] = circular_mean(t.az_cos, t.az_sin, self.class_info(t.class_id).symmetry)
        rec["class_id"] = t.class_id
        rec["track_id"] = t.track_id
        rec["n_obs"] = t.n_obs
        rec["n_uavs"] = len(t.detected_by)
