"""`relative`: the thesis' method 2 (section 5.2), geometry-independent labelling.

Assumptions (the thesis'): one UAV (each source is labelled on its own; several sources give
several independent label sets), flying straight at constant altitude and speed, so that the
objects keep their relative positions in the image and move along one image axis only. With
the camera moving left to right the row (the thesis' x, our v) stays and the column (y, our u)
changes; ``relative.match_axis`` names the coordinate that stays.

Per frame the candidates are labelled in the thesis' order (by the matching coordinate, then by
the other one). Each label of the previous set is matched to a candidate of the same class whose
matching coordinate is within ``tolerance_px``; the other coordinate must agree with the common
shift of the frame (the flight moves every object by the same number of pixels, estimated as the
median shift of the unambiguous matches, then kept as a velocity in pixels per second) within
``shift_tolerance_px``. Matched labels average their (z1, z2) pair; a label that the common shift
puts inside the image but that has no match failed the detector's threshold in that frame and
averages the stand-in pair (miss_z1, miss_z2); a label that moved out of the image is kept as it
is. Labels whose averaged pair fails (t1, t2) after ``min_frames`` frames are dropped, as the
thesis drops its object 3, and stay dropped: they are still matched (so the object does not come
back under a new label; counted as `suppressed`) but no longer published. The fused position is the mean of the candidates' world x, y where
the detector had them (NaN otherwise): the method itself never uses them.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linear_sum_assignment

from .common import Frame, Fuser, capped, circular_mean, yaw_phase

_INFEASIBLE = 1e12


class Label:
    """One labelled object of one source."""

    def __init__(self, track_id: int, number: int, class_id: int, source: str, fixed: float,
                 moving: float, stamp_ns: int):
        self.track_id, self.number, self.class_id, self.source = track_id, number, class_id, source
        self.fixed, self.moving, self.last_ns = fixed, moving, stamp_ns
        self.last_detected_ns = stamp_ns
        self.sums = [0.0, 0.0, 0.0]      # z1, z2, score
        self.frames = 0
        self.n_obs = 0
        self.xy = [0.0, 0.0, 0]           # sum x, sum y, count with world coordinates
        self.z = [0.0, 0]
        self.az = [0.0, 0.0]
        self.dropped = False

    def average(self) -> tuple[float, float, float]:
        n = max(self.frames, 1)
        return self.sums[0] / n, self.sums[1] / n, self.sums[2] / n

    def observe(self, det, fixed: float, moving: float, stamp_ns: int, period: float) -> None:
        self.sums[0] += float(det["z1"])
        self.sums[1] += float(det["z2"])
        self.sums[2] += float(det["score"])
        self.frames += 1
        self.n_obs += 1
        self.fixed, self.moving, self.last_ns, self.last_detected_ns = fixed, moving, stamp_ns, stamp_ns
        x, y, z = float(det["x"]), float(det["y"]), float(det["z"])
        if math.isfinite(x) and math.isfinite(y):
            self.xy[0] += x
            self.xy[1] += y
            self.xy[2] += 1
        if math.isfinite(z):
            self.z[0] += z
            self.z[1] += 1
        c, s = yaw_phase(float(det["azimuth"]), period)
        self.az[0] += c
        self.az[1] += s


class RelativeFuser(Fuser):
    method = "relative"

    def __init__(self, params=None, classes=None):
        super().__init__(params, classes)
        self.labels: dict[str, dict[int, Label]] = {}
        self.velocity: dict[str, float | None] = {}     # px/s along the flight, per source
        self._numbers: dict[str, int] = {}
        self.counters["suppressed"] = 0

    def _axes(self, dets) -> tuple[np.ndarray, np.ndarray]:
        u, v = dets["u"].astype(float), dets["v"].astype(float)
        return (v, u) if self.params.relative_match_axis == "v" else (u, v)

    def _passes(self, lab: Label) -> bool:
        if lab.dropped:
            return False
        z1, z2, _ = lab.average()
        return z1 >= self.params.relative_t1 and z2 >= self.params.relative_t2

    def _predicted(self, lab: Label, stamp_ns: int, velocity: float | None) -> float:
        if velocity is None:
            return lab.moving
        return lab.moving + velocity * (stamp_ns - lab.last_ns) * 1e-9

    def _update(self, frame: Frame) -> None:
        p = self.params
        dets = frame.detections
        ok = np.isfinite(dets["u"]) & np.isfinite(dets["v"])
        self._count_no_world(frame, int((~ok).sum()))     # no image position: cannot be labelled
        d = dets[ok]
        fixed, moving = self._axes(d)
        order = np.lexsort((moving, fixed))              # the thesis' labelling order: x, then y
        d, fixed, moving = d[order], fixed[order], moving[order]
        labels = self.labels.setdefault(frame.source, {})
        active = list(labels.values())
        vel = self.velocity.get(frame.source)
        dt = np.array([(frame.stamp_ns - lab.last_ns) * 1e-9 for lab in active])
        matches = self._match(active, d, fixed, moving, frame.stamp_ns, vel, dt)
        # The common shift of this frame, as a velocity, from the unambiguous matches.
        rates = [(moving[j] - active[i].moving) / dt[i] for i, j in matches if dt[i] > 0]
        if rates:
            vel = float(np.median(rates))
            self.velocity[frame.source] = vel
        touched = []
        for i, j in matches:
            lab = active[i]
            if lab.dropped:
                lab.fixed, lab.moving = float(fixed[j]), float(moving[j])
                lab.last_ns = lab.last_detected_ns = frame.stamp_ns
                self.counters["suppressed"] += 1
                continue
            lab.observe(d[j], float(fixed[j]), float(moving[j]), frame.stamp_ns,
                        self.class_info(lab.class_id).symmetry)
            touched.append(lab)
        matched_labels = {i for i, _ in matches}
        if frame.view is not None and vel is not None:
            cam = frame.view.camera
            for i, lab in enumerate(active):
                if i in matched_labels:
                    continue
                pred = self._predicted(lab, frame.stamp_ns, vel)
                pos = (pred, lab.fixed) if p.relative_match_axis == "v" else (lab.fixed, pred)
                m = p.edge_margin_px + 0.5 * p.relative_shift_tolerance_px
                if lab.dropped:
                    lab.moving, lab.last_ns = pred, frame.stamp_ns
                elif m <= pos[0] <= cam.width - 1 - m and m <= pos[1] <= cam.height - 1 - m:
                    lab.sums[0] += p.relative_miss_z1
                    lab.sums[1] += p.relative_miss_z2
                    lab.sums[2] += 0.5 * (p.relative_miss_z1 + p.relative_miss_z2)
                    lab.frames += 1
                    lab.moving, lab.last_ns = pred, frame.stamp_ns
                    touched.append(lab)
        used = {j for _, j in matches}
        for j in range(len(d)):
            if j in used:
                continue
            n = self._numbers.get(frame.source, 0) + 1
            self._numbers[frame.source] = n
            lab = Label(self._new_id(), n, int(d["class_id"][j]), frame.source, float(fixed[j]),
                        float(moving[j]), frame.stamp_ns)
            lab.observe(d[j], float(fixed[j]), float(moving[j]), frame.stamp_ns,
                        self.class_info(lab.class_id).symmetry)
            labels[lab.track_id] = lab
        for lab in touched:
            if not lab.dropped and not self._passes(lab) and lab.frames >= p.relative_min_frames:
                lab.dropped = True
                self.counters["dropped"] += 1

    def _match(self, active, d, fixed, moving, stamp_ns, vel, dt) -> list[tuple[int, int]]:
        """(label index, candidate index) pairs by the matching coordinate and the common shift."""
        p = self.params
        if not active or len(d) == 0:
            return []
        lf = np.array([lab.fixed for lab in active])
        lm = np.array([lab.moving for lab in active])
        lc = np.array([lab.class_id for lab in active])
        dfix = np.abs(fixed[None, :] - lf[:, None])
        feasible = (dfix <= p.relative_tolerance_px) & (lc[:, None] == d["class_id"][None, :].astype(int))
        if not feasible.any():
            return []
        if vel is None:
            # No velocity yet: the shift common to the unambiguous pairs stands in for it.
            one = feasible & (feasible.sum(axis=1, keepdims=True) == 1) & (feasible.sum(axis=0, keepdims=True) == 1)
            pairs = np.argwhere(one if one.any() else feasible)
            with np.errstate(divide="ignore", invalid="ignore"):
                r = [(moving[j] - lm[i]) / dt[i] for i, j in pairs if dt[i] > 0]
            vel = float(np.median(r)) if r else None
        if vel is not None:
            pred = lm + vel * dt
            dev = np.abs(moving[None, :] - pred[:, None])
            feasible &= dev <= p.relative_shift_tolerance_px
            cost = dfix / p.relative_tolerance_px + dev / p.relative_shift_tolerance_px
        else:
            cost = dfix / p.relative_tolerance_px
        cost = np.where(feasible, cost, _INFEASIBLE)
        r, c = linear_sum_assignment(cost)
        return [(int(a), int(b)) for a, b in zip(r, c) if cost[a, b] < _INFEASIBLE]

    def _all(self):
        for labels in self.labels.values():
            yield from labels.values()

    def _drop(self, lab: Label, why: str) -> None:
        if self.labels.get(lab.source, {}).pop(lab.track_id, None) is not None:
            self.counters[why] += 1

    def _prune_age(self, oldest_ns: int) -> None:
        for lab in [lab for lab in self._all() if lab.last_detected_ns < oldest_ns]:
            self._drop(lab, "pruned_age")

    def _cap(self) -> None:
        key = lambda lab: (not lab.dropped, lab.average()[2], lab.last_detected_ns)  # noqa: E731
        for lab, why in capped(list(self._all()), lambda lab: lab.source, key, self.params.max_tracks,
                               self.params.max_tracks_per_uav):
            self._drop(lab, why)

    def _records(self) -> np.ndarray:
        labs = [lab for lab in self._all() if not lab.dropped]
        out = self._empty_fused(len(labs))
        for rec, lab in zip(out, labs):
            n = lab.xy[2]
            rec["x"] = lab.xy[0] / n if n else np.nan
            rec["y"] = lab.xy[1] / n if n else np.nan
            rec["z"] = lab.z[0] / lab.z[1] if lab.z[1] else self.params.ground_height
            rec["score"] = lab.average()[2]
            rec["azimuth"] = circular_mean(lab.az[0], lab.az[1], self.class_info(lab.class_id).symmetry)
            rec["class_id"] = lab.class_id
            rec["track_id"] = lab.track_id
            rec["n_obs"] = lab.n_obs
            rec["n_uavs"] = 1
            rec["declared"] = 1 if self._passes(lab) else 0
        return out

    def _track_stats(self) -> dict:
        labs = [lab for lab in self._all() if not lab.dropped]
        return {"tracks": len(labs), "declared": sum(self._passes(lab) for lab in labs),
                "dropped_kept": sum(lab.dropped for lab in self._all())}
