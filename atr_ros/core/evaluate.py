"""Scoring detections against ground truth: per-frame matching, threshold sweeps, ROC curves,
their areas, and the thesis' Table 3.1 (section 3.4).

Pure numpy: the bag reading, the detectors being compared and the plots live in the tools layer.

Matching (one frame)
    A ground-truth target is *present* when its visible fraction is at least 0.5; a partly hidden
    one (visible < 0.5) is "don't care": a detection on it is neither a hit nor a false alarm.
    A detection can match a target of its own class within a gate: on the ground, half the
    target's longer side plus 1 m (when the detection has world x, y); without world coordinates
    (NaN x), in the image, half the target's template size in pixels (u, v against the truth's
    u, v). Detections are taken greedily in decreasing score; each takes the nearest unmatched
    present target it can match (a hit); if it can match none, it is "don't care" when it lies in
    the gate of a don't-care target of its class, else a false alarm -- a second detection on an
    already matched target, and a detection of the wrong class, are false alarms.
    Class-agnostic matching (`prepare_frame(class_agnostic=True)`) drops the class condition: a
    detection of any class may take a target (within that target's gate), which measures
    localisation apart from classification; `confusion` counts, on such frames, which declared
    class took which true class.

Sweeps and ROC
    A sweep keeps, for each threshold t, the candidates whose swept statistic is >= t (and that
    pass the fixed threshold of the other metric, for the thesis' one-varied-one-fixed sweeps)
    and matches them again. Pd = hits / present targets; false alarms are counted per frame and,
    as in the thesis, normalised by the largest number of false alarms a frame can hold given
    the detector's minimum spacing J + K between detections (see `max_false_alarms`).
    The ROC's area is that of the highest Pd reachable with at most f false alarms,
    integrated over f in [0, f_max] and divided by f_max (1 = every target found at no false alarm).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from atr_ros.core.camera import CameraPose, PinholeCamera, ground_points
from atr_ros.core.models import TargetModel
from atr_ros.core.records import DETECTION_DTYPE, GROUND_TRUTH_DTYPE

#: A target counts as present (must be found) at this visible fraction or more.
PRESENT_MIN_VISIBLE = 0.5
#: The ground gate is half the target's longer side plus this margin (metres).
GROUND_GATE_MARGIN_M = 1.0
#: The minimum spacing is never taken below this many pixels (no detector resolves less).
MIN_SPACING_PX = 2.0

#: Outcomes of one detection in one frame.
NOT_KEPT, FALSE_ALARM, HIT, DONT_CARE = -1, 0, 1, 2


# --- gates ------------------------------------------------------------------------------------

def _class_lookup(class_ids: np.ndarray, values: Sequence[float], what: str) -> np.ndarray:
    class_ids = np.asarray(class_ids, dtype=int)
    if class_ids.size and (class_ids.min() < 0 or class_ids.max() >= len(values)):
        raise ValueError(f"{what}: class_id {int(class_ids.max())} is not in the targets file "
                         f"({len(values)} classes)")
    return np.asarray(values, dtype=float)[class_ids] if class_ids.size else np.zeros(0)


def ground_gates(class_ids: np.ndarray, models: Sequence[TargetModel]) -> np.ndarray:
    """Per target: the ground distance gate, half its longer side + 1 m (metres)."""
    half = [0.5 * m.longer_side + GROUND_GATE_MARGIN_M for m in models]
    return _class_lookup(class_ids, half, "ground truth")


def pixel_gates(truth: np.ndarray, models: Sequence[TargetModel], camera: PinholeCamera | None = None,
                pose: CameraPose | None = None, pixel_gate: float | None = None) -> np.ndarray:
    """Per target: the image gate, half its template size in pixels.

    With `pixel_gate` that value; else, from the frame's camera and pose, half the target's
    longer side times f / depth (its image size under the pinhole projection, depth along the
    optical axis); else NaN (detections without world coordinates cannot be matched).
    """
    n = len(truth)
    if pixel_gate is not None:
        return np.full(n, float(pixel_gate))
    if camera is None or pose is None or n == 0:
        return np.full(n, np.nan)
    sides = _class_lookup(truth["class_id"], [m.longer_side for m in models], "ground truth")
    pts = np.stack([truth["x"], truth["y"], truth["z"]], axis=1).astype(float)
    depth = pose.world_to_camera(pts)[:, 2]
    f = 0.5 * (camera.fx + camera.fy)
    with np.errstate(divide="ignore", invalid="ignore"):
        gate = 0.5 * sides * f / depth
    return np.where(np.isfinite(gate) & (depth > 0), gate, np.nan)


# --- the largest possible number of false alarms (thesis section 3.4) --------------------------

def max_false_alarms(camera: PinholeCamera | None, pose: CameraPose | None,
                     models: Sequence[TargetModel], spacing_px: float | None = None,
                     ground_height: float = 0.0, cell_px: int = 8) -> float:
    """The most detections a frame can hold, given the minimum spacing s = J + K between them.

    The detector keeps one maximum per cluster of radius J + K (thesis eq. 3.2 and the text after
    it), so at most one detection per s x s square: N_max = W * H / s^2 with a fixed spacing
    (`spacing_px`). Without it the spacing follows each pixel's ground depth d: the smallest
    template, J + K ~ min over classes of (length + width) * f / d, and
    N_max = sum over pixels that see the ground of 1 / s(pixel)^2 (evaluated on cells of
    `cell_px` pixels). NaN when neither a spacing nor the camera and pose are known.
    """
    if spacing_px is not None:
        if not spacing_px > 0:
            raise ValueError(f"spacing must be positive, got {spacing_px}")
        if camera is None:
            return float("nan")
        return camera.width * camera.height / max(float(spacing_px), MIN_SPACING_PX) ** 2
    if camera is None or pose is None or not models:
        return float("nan")
    size = min(sum(m.footprint) for m in models)
    us = np.arange(cell_px / 2.0, camera.width, cell_px)
    vs = np.arange(cell_px / 2.0, camera.height, cell_px)
    uu, vv = np.meshgrid(us, vs)
    pts, ok = ground_points(camera, pose, np.stack([uu.ravel(), vv.ravel()], axis=1), ground_height)
    if not ok.any():
        return 0.0
    depth = pose.world_to_camera(pts[ok])[:, 2]
    f = 0.5 * (camera.fx + camera.fy)
    s = np.maximum(size * f / depth, MIN_SPACING_PX)
    return float(np.sum(cell_px * cell_px / s ** 2))


# --- one frame -----------------------------------------------------------------------------------

@dataclass
class ScoredFrame:
    """One frame's truth and candidates, with which candidate may match which target.

    `candidates` has at least the fields class_id, x, y, u, v, score (DETECTION_DTYPE or a
    superset); `can_match[d, t]` says detection d is of target t's class and inside its gate,
    `distance[d, t]` is that distance (metres or pixels). `n_max_fa` is `max_false_alarms`.
    """

    source: str
    stamp_ns: int
    truth: np.ndarray
    candidates: np.ndarray
    present: np.ndarray
    can_match: np.ndarray
    distance: np.ndarray
    n_max_fa: float = float("nan")
    meta: dict = field(default_factory=dict)
    class_agnostic: bool = False
    #: per target, the image gate (pixels) `prepare_frame` was given (NaN: unknown); None when
    #: the frame was made otherwise
    pixel_gate: np.ndarray | None = None

    @property
    def n_present(self) -> int:
        return int(self.present.sum())


def prepare_frame(source: str, stamp_ns: int, truth: np.ndarray, candidates: np.ndarray,
                  ground_gate: np.ndarray, pixel_gate: np.ndarray, n_max_fa: float = float("nan"),
                  min_visible: float = PRESENT_MIN_VISIBLE, class_agnostic: bool = False) -> ScoredFrame:
    """Gate every candidate against every target of the frame (see the module's matching rule;
    with `class_agnostic` a candidate of any class may match any target).

    Raises ValueError when a candidate without world coordinates meets targets whose pixel gate
    is unknown (give a pixel gate, or a camera and pose for the frame).
    """
    truth = np.asarray(truth)
    cands = np.asarray(candidates)
    if truth.dtype.names is None or not {"x", "y", "u", "v", "class_id", "visible"} <= set(truth.dtype.names):
        raise ValueError("ground truth must be GROUND_TRUTH_DTYPE records")
    if cands.dtype.names is None or not {"x", "y", "u", "v", "class_id", "score"} <= set(cands.dtype.names):
        raise ValueError("candidates must be records with x, y, u, v, class_id and score")
    nd, nt = len(cands), len(truth)
    vis = truth["visible"].astype(float)
    if nt and not np.all(np.isfinite(vis)):
        raise ValueError(f"{source} @ {stamp_ns}: ground truth has a NaN visible fraction")
    if nd and not np.all(np.isfinite(cands["score"])):
        raise ValueError(f"{source} @ {stamp_ns}: a candidate has a NaN score")
    present = vis >= min_visible
    dist = np.full((nd, nt), np.inf)
    if nd and nt:
        world = np.isfinite(cands["x"]) & np.isfinite(cands["y"])
        gdist = np.hypot(cands["x"][:, None].astype(float) - truth["x"][None, :],
                         cands["y"][:, None].astype(float) - truth["y"][None, :])
        pdist = np.hypot(cands["u"][:, None].astype(float) - truth["u"][None, :],
                         cands["v"][:, None].astype(float) - truth["v"][None, :])
        same = cands["class_id"][:, None].astype(int) == truth["class_id"][None, :].astype(int)
        if class_agnostic:
            same = np.ones_like(same)
        if (~world).any():
            unknown = same[~world] & ~np.isfinite(np.asarray(pixel_gate, float))[None, :]
            if unknown.any():
                raise ValueError(f"{source} @ {stamp_ns}: detections without world coordinates need a "
                                 "pixel gate (--pixel-gate, or camera_info and pose in the truth bag)")
        with np.errstate(invalid="ignore"):
            inside = np.where(world[:, None], gdist <= np.asarray(ground_gate)[None, :],
                              pdist <= np.asarray(pixel_gate)[None, :])
        ok = same & inside
        dist = np.where(ok, np.where(world[:, None], gdist, pdist), np.inf)
    return ScoredFrame(source=source, stamp_ns=int(stamp_ns), truth=truth, candidates=cands,
                       present=present, can_match=np.isfinite(dist), distance=dist,
                       n_max_fa=float(n_max_fa), class_agnostic=bool(class_agnostic),
                       pixel_gate=np.broadcast_to(np.asarray(pixel_gate, float), (nt,)).copy())


def match(frame: ScoredFrame, keep: np.ndarray | None = None,
          order: np.ndarray | None = None) -> np.ndarray:
    """Outcome per candidate (HIT, FALSE_ALARM, DONT_CARE, or NOT_KEPT): greedy by `order`
    (default: the candidates' score), each kept candidate taking the nearest unmatched present
    target it may match."""
    return assign(frame, keep, order)[0]


def never_proposed(frame: ScoredFrame, in_image: bool = False) -> np.ndarray:
    """Indices of the frame's present targets that no candidate can match, whatever its score
    (on a class-agnostic frame: no candidate of any class inside the target's gate): targets the
    detector never proposed, which no threshold finds. With `in_image` also none within the
    frame's pixel gate of the target's pixel: a candidate on the target in the image that the
    frame's pose registers outside its ground gate was proposed."""
    unmatched = frame.present & ~frame.can_match.any(axis=0) if len(frame.candidates) else frame.present.copy()
    if in_image and len(frame.candidates):
        unmatched &= ~_in_image(frame)
    return np.flatnonzero(unmatched)


def registered_off(frame: ScoredFrame) -> np.ndarray:
    """Indices of the frame's present targets that a candidate lies on in the image (within the
    frame's pixel gate of the target's pixel) while none can match it: the frame's pose registers
    the candidates outside the target's ground gate (the pose's error, not the detector's)."""
    if not len(frame.candidates):
        return np.zeros(0, np.int64)
    return np.flatnonzero(frame.present & ~frame.can_match.any(axis=0) & _in_image(frame))


def _in_image(frame: ScoredFrame) -> np.ndarray:
    """Per target: some candidate (of the frame's class rule) lies within the frame's pixel gate
    of its pixel (none where the gate is unknown)."""
    c, t = frame.candidates, frame.truth
    gate = frame.pixel_gate if frame.pixel_gate is not None else np.full(len(t), np.nan)
    d = np.hypot(c["u"][:, None].astype(float) - t["u"][None, :], c["v"][:, None].astype(float) - t["v"][None, :])
    with np.errstate(invalid="ignore"):
        near = d <= gate[None, :]
    if not frame.class_agnostic:
        near &= c["class_id"][:, None].astype(int) == t["class_id"][None, :].astype(int)
    return near.any(axis=0)


def assign(frame: ScoredFrame, keep: np.ndarray | None = None,
           order: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """`match`'s outcome per candidate, and the index of the target each HIT took (-1 for the
    others)."""
    nd = len(frame.candidates)
    out = np.full(nd, NOT_KEPT, dtype=np.int8)
    took = np.full(nd, -1, dtype=np.int64)
    if nd == 0:
        return out, took
    keep = np.ones(nd, bool) if keep is None else np.asarray(keep, bool)
    key = frame.candidates["score"] if order is None else np.asarray(order)
    idx = np.flatnonzero(keep)
    idx = idx[np.argsort(-key[idx], kind="stable")]
    taken = ~frame.present.copy()          # don't-care targets can never be taken as hits
    dont_care = ~frame.present
    for d in idx:
        row = frame.distance[d]
        free = np.where(taken, np.inf, row)
        t = int(np.argmin(free)) if len(row) else -1
        if t >= 0 and np.isfinite(free[t]):
            taken[t] = True
            out[d] = HIT
            took[d] = t
        elif len(row) and np.any(np.isfinite(row) & dont_care):
            out[d] = DONT_CARE
        else:
            out[d] = FALSE_ALARM
    return out, took


# --- sweeps --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SweepPoint:
    """Totals over all frames at one threshold."""

    threshold: float
    hits: int
    present: int
    false_alarms: int
    frames: int
    max_false_alarms: float

    @property
    def pd(self) -> float:
        return self.hits / self.present if self.present else float("nan")

    @property
    def fa_per_frame(self) -> float:
        return self.false_alarms / self.frames if self.frames else float("nan")

    @property
    def fa_rate(self) -> float:
        """The thesis' normalised false-alarm rate: false alarms / the most a frame set can hold."""
        m = self.max_false_alarms
        return self.false_alarms / m if m > 0 else float("nan")


Statistic = Callable[[ScoredFrame], np.ndarray]


def field_of(name: str) -> Statistic:
    """A statistic: one field of the candidates (e.g. 'score', 'z1')."""
    return lambda fr: np.asarray(fr.candidates[name], dtype=float)


def fixed_threshold(name: str, per_class: Sequence[float]) -> Statistic:
    """A keep-mask: the candidate's `name` field passes its class's threshold (>=)."""
    def keep(fr: ScoredFrame) -> np.ndarray:
        th = _class_lookup(fr.candidates["class_id"], per_class, "candidates")
        return np.asarray(fr.candidates[name], dtype=float) >= th
    return keep


def threshold_grid(frames: Sequence[ScoredFrame], statistic: Statistic, steps: int = 101,
                   lo: float | None = None, hi: float | None = None) -> np.ndarray:
    """`steps` thresholds spread uniformly (as the thesis varies them) over [lo, hi], by default
    the range of the statistic's values, plus one above every value (the curve's (0, 0) end)."""
    vals = np.concatenate([statistic(f) for f in frames]) if frames else np.zeros(0)
    vals = vals[np.isfinite(vals)]
    lo = float(vals.min()) if lo is None and vals.size else (0.0 if lo is None else float(lo))
    hi = float(vals.max()) if hi is None and vals.size else (1.0 if hi is None else float(hi))
    if hi <= lo:
        hi = lo + 1.0
    top = max(hi, float(vals.max()) if vals.size else hi)
    grid = np.linspace(lo, hi, max(int(steps), 2))
    return np.append(grid, np.nextafter(top, np.inf) + 1e-9 * max(1.0, abs(top)))


def sweep(frames: Sequence[ScoredFrame], statistic: Statistic, thresholds: Sequence[float],
          base_keep: Statistic | None = None, order: Statistic | None = None) -> list[SweepPoint]:
    """Pd and false alarms at each threshold on `statistic` (candidates kept when >= t and when
    `base_keep` holds), matched greedily by `order` (default: score).

    When the swept statistic is the greedy order itself (the default sweep over the score), the
    candidates kept at t are a prefix of the greedy order, so one matching per frame serves every
    threshold; otherwise each threshold is matched again.
    """
    thresholds = np.asarray(thresholds, dtype=float)
    hits = np.zeros(len(thresholds), dtype=np.int64)
    fas = np.zeros(len(thresholds), dtype=np.int64)
    present = sum(f.n_present for f in frames)
    n_max = float(np.sum([f.n_max_fa for f in frames])) if frames else float("nan")
    for fr in frames:
        nd = len(fr.candidates)
        if nd == 0:
            continue
        vals = statistic(fr)
        base = np.ones(nd, bool) if base_keep is None else np.asarray(base_keep(fr), bool)
        key = fr.candidates["score"] if order is None else order(fr)
        if np.array_equal(vals, np.asarray(key, dtype=float)):
            out = match(fr, base, key)
            hv, fv = np.sort(vals[out == HIT]), np.sort(vals[out == FALSE_ALARM])
            hits += len(hv) - np.searchsorted(hv, thresholds, side="left")
            fas += len(fv) - np.searchsorted(fv, thresholds, side="left")
            continue
        for i, t in enumerate(thresholds):
            out = match(fr, base & (vals >= t), key)
            hits[i] += int(np.sum(out == HIT))
            fas[i] += int(np.sum(out == FALSE_ALARM))
    return [SweepPoint(float(t), int(h), int(present), int(f), len(frames), n_max)
            for t, h, f in zip(thresholds, hits, fas)]


def operating_point(frames: Sequence[ScoredFrame], flag: str = "declared") -> SweepPoint:
    """Pd and false alarms of the candidates whose `flag` field is set (the configured thresholds)."""
    hits = fas = 0
    for fr in frames:
        if len(fr.candidates):
            out = match(fr, fr.candidates[flag].astype(bool))
            hits += int(np.sum(out == HIT))
            fas += int(np.sum(out == FALSE_ALARM))
    n_max = float(np.sum([f.n_max_fa for f in frames])) if frames else float("nan")
    return SweepPoint(float("nan"), hits, sum(f.n_present for f in frames), fas, len(frames), n_max)


# --- class confusion -------------------------------------------------------------------------

@dataclass
class Confusion:
    """Which declared class took which true class, over class-agnostic frames.

    `matrix[t, d]`: present targets of true class t matched by a kept detection of class d;
    `missed[t]`: present targets of class t no kept detection matched; `false_alarms[d]`: kept
    detections of class d that matched no target and lie in no don't-care target's gate.
    """

    matrix: np.ndarray
    missed: np.ndarray
    false_alarms: np.ndarray
    frames: int

    @property
    def present(self) -> np.ndarray:
        return self.matrix.sum(axis=1) + self.missed

    @property
    def pd_class_correct(self) -> float:
        """Targets found by a detection of their own class / present (the diagonal's share)."""
        n = int(self.present.sum())
        return float(np.trace(self.matrix)) / n if n else float("nan")

    @property
    def pd_class_agnostic(self) -> float:
        """Targets found by a detection of any class / present."""
        n = int(self.present.sum())
        return float(self.matrix.sum()) / n if n else float("nan")

    @property
    def fa_per_frame(self) -> float:
        return float(self.false_alarms.sum()) / self.frames if self.frames else float("nan")


def confusion(frames: Sequence[ScoredFrame], n_classes: int,
              keep: Statistic | None = None) -> Confusion:
    """The confusion of the candidates `keep` selects (default: all) on class-agnostic frames
    (`prepare_frame(class_agnostic=True)`), matched greedily by score as `match` does.

    Note that the diagonal can differ from the class-aware Pd: there a target whose best-scoring
    detection has the wrong class can still be taken by a lower-scoring one of its own class,
    while here the better detection takes it (and the class error is counted)."""
    if n_classes < 1:
        raise ValueError(f"n_classes must be at least 1, got {n_classes}")
    matrix = np.zeros((n_classes, n_classes), np.int64)
    missed = np.zeros(n_classes, np.int64)
    fas = np.zeros(n_classes, np.int64)
    for fr in frames:
        if not fr.class_agnostic:
            raise ValueError(f"{fr.source} @ {fr.stamp_ns}: confusion needs class-agnostic frames "
                             "(prepare_frame(class_agnostic=True))")
        true_ids = np.asarray(fr.truth["class_id"], int)
        bad = [c for c in true_ids.tolist() + np.asarray(fr.candidates["class_id"], int).tolist()
               if not 0 <= c < n_classes]
        if bad:
            raise ValueError(f"{fr.source} @ {fr.stamp_ns}: class_id {bad[0]} is not one of the "
                             f"{n_classes} classes")
        k = None if keep is None or not len(fr.candidates) else np.asarray(keep(fr), bool)
        out, took = assign(fr, k)
        found = np.zeros(len(fr.truth), bool)
        for d in np.flatnonzero(out == HIT):
            matrix[true_ids[took[d]], int(fr.candidates["class_id"][d])] += 1
            found[took[d]] = True
        for t in np.flatnonzero(fr.present & ~found):
            missed[true_ids[t]] += 1
        for d in np.flatnonzero(out == FALSE_ALARM):
            fas[int(fr.candidates["class_id"][d])] += 1
    return Confusion(matrix, missed, fas, len(frames))


# --- ROC area ----------------------------------------------------------------------------------

def best_pd_at(fa: np.ndarray, pd: np.ndarray, f: np.ndarray) -> np.ndarray:
    """The highest Pd among operating points with at most f false alarms (0 where none)."""
    fa, pd = np.asarray(fa, float), np.asarray(pd, float)
    ok = np.isfinite(fa) & np.isfinite(pd)
    fa, pd = fa[ok], pd[ok]
    if fa.size == 0:
        return np.zeros(np.shape(f))
    o = np.argsort(fa, kind="stable")
    fa, run = fa[o], np.maximum.accumulate(pd[o])
    i = np.searchsorted(fa, np.asarray(f, float), side="right") - 1
    return np.where(i >= 0, run[np.clip(i, 0, None)], 0.0)


def roc_auc(fa: Sequence[float], pd: Sequence[float], fa_max: float) -> float:
    """Area under the ROC staircase (best Pd with at most f false alarms) for f in [0, fa_max],
    divided by fa_max: in [0, 1]. Beyond the last operating point the Pd stays at its best."""
    if not fa_max > 0:
        raise ValueError(f"fa_max must be positive, got {fa_max}")
    fa, pd = np.asarray(fa, float), np.asarray(pd, float)
    ok = np.isfinite(fa) & np.isfinite(pd)
    if not ok.any():
        return float("nan")
    knots = np.unique(np.concatenate([[0.0], np.clip(fa[ok], 0, fa_max), [fa_max]]))
    level = best_pd_at(fa, pd, knots[:-1])
    return float(np.sum(level * np.diff(knots)) / fa_max)


def points_auc(points: Sequence[SweepPoint], fa_max: float, normalised: bool = False) -> float:
    fa = [p.fa_rate if normalised else p.fa_per_frame for p in points]
    return roc_auc(fa, [p.pd for p in points], fa_max)


def pd_at(points: Sequence[SweepPoint], fa_per_frame: float) -> float:
    """The best Pd of a sweep with at most `fa_per_frame` false alarms per frame (0 if none)."""
    return float(best_pd_at([p.fa_per_frame for p in points], [p.pd for p in points], fa_per_frame))


def point_at(points: Sequence[SweepPoint], fa_per_frame: float) -> SweepPoint | None:
    """The sweep point of `pd_at`: the best Pd within the false-alarm budget, then the fewest
    false alarms, then the highest threshold; None when no point is within the budget."""
    ok = [p for p in points if p.fa_per_frame <= fa_per_frame and p.pd == p.pd]
    if not ok:
        return None
    return max(ok, key=lambda p: (p.pd, -p.false_alarms, p.threshold))


# --- Table 3.1 -----------------------------------------------------------------------------------

def threshold_range(frame: ScoredFrame, statistic: Statistic, base_keep: Statistic | None = None,
                    order: Statistic | None = None, lo: float = 0.0, hi: float = 1.0):
    """The thresholds on `statistic` (with `base_keep` fixed) that find every present target of
    the frame with no false alarm, as (t_min, t_max) within [lo, hi], or None when no threshold
    does (the table's N/A).

    Between two consecutive candidate values v_(k-1) < v_k every threshold t in (v_(k-1), v_k]
    keeps the same candidates (those >= v_k), so each such interval is tried once; the widest run
    of adjacent working intervals is returned (t_min exclusive, t_max inclusive).
    """
    nd = len(frame.candidates)
    vals = statistic(frame) if nd else np.zeros(0)
    base = np.ones(nd, bool) if base_keep is None or nd == 0 else np.asarray(base_keep(frame), bool)
    key = None if order is None or nd == 0 else order(frame)
    levels = np.unique(vals[base]) if nd else np.zeros(0)
    edges = np.concatenate([[-np.inf], levels, [np.inf]])   # interval k is (edges[k], edges[k+1]]
    runs: list[tuple[float, float]] = []
    for k in range(len(levels) + 1):
        a, b = max(edges[k], lo), min(edges[k + 1], hi)
        if b < a or (b == a and edges[k] >= lo):
            continue                                         # interval outside [lo, hi]
        keep = base & (vals >= edges[k + 1]) if nd else np.zeros(0, bool)
        out = match(frame, keep, key)
        good = int(np.sum(out == HIT)) == frame.n_present and not np.any(out == FALSE_ALARM)
        if good and runs and runs[-1][1] == a:
            runs[-1] = (runs[-1][0], float(b))
        elif good:
            runs.append((float(a), float(b)))
        else:
            runs.append((np.nan, np.nan))                    # breaks adjacency
    runs = [r for r in runs if np.isfinite(r[0])]
    return max(runs, key=lambda r: r[1] - r[0]) if runs else None


# --- fused output --------------------------------------------------------------------------------

@dataclass
class TruthTarget:
    """One true target of a scenario and when it was first seen (visible >= 0.5) by any UAV."""

    x: float
    y: float
    class_id: int
    first_seen_ns: int | None = None
    ever_partly_seen: bool = False


def truth_targets(frames_truth: Sequence[tuple[int, np.ndarray]], scenario: np.ndarray | None = None,
                  same_within_m: float = 0.5) -> list[TruthTarget]:
    """The scenario's targets (from `/scenario/targets` when given, else every distinct target of
    the per-frame ground truth) with the stamp of the first frame in which each was present."""
    targets: list[TruthTarget] = []
    if scenario is not None:
        targets = [TruthTarget(float(r["x"]), float(r["y"]), int(r["class_id"])) for r in scenario]

    def find(row) -> TruthTarget | None:
        best, bd = None, same_within_m
        for t in targets:
            d = float(np.hypot(t.x - row["x"], t.y - row["y"]))
            if t.class_id == int(row["class_id"]) and d <= bd:
                best, bd = t, d
        return best

    for stamp, gt in sorted(frames_truth, key=lambda p: p[0]):
        for row in gt:
            t = find(row)
            if t is None:
                if scenario is not None:
                    continue  # a frame's truth off the scenario list: trust the list
                t = TruthTarget(float(row["x"]), float(row["y"]), int(row["class_id"]))
                targets.append(t)
            t.ever_partly_seen = True
            if float(row["visible"]) >= PRESENT_MIN_VISIBLE and t.first_seen_ns is None:
                t.first_seen_ns = int(stamp)
    return targets


def fused_frame(stamp_ns: int, fused: np.ndarray, targets: Sequence[TruthTarget],
                models: Sequence[TargetModel]) -> ScoredFrame:
    """One fused map scored like a frame: targets seen (visible >= 0.5) by some UAV by `stamp_ns`
    are present, the others don't care; fused targets carry world x, y, so the ground gate applies."""
    truth = np.zeros(len(targets), dtype=GROUND_TRUTH_DTYPE)
    for i, t in enumerate(targets):
        seen = t.first_seen_ns is not None and t.first_seen_ns <= stamp_ns
        truth[i] = (t.x, t.y, 0.0, np.nan, np.nan, 0.0, t.class_id, 1.0 if seen else 0.0)
    cands = np.zeros(len(fused), dtype=DETECTION_DTYPE)
    for name in ("x", "y", "z", "score", "azimuth", "class_id", "declared"):
        cands[name] = fused[name]
    cands["u"] = cands["v"] = cands["z1"] = cands["z2"] = np.nan
    gate = ground_gates(truth["class_id"], models)
    return prepare_frame("fused", stamp_ns, truth, cands, gate, np.full(len(truth), np.nan))


__all__ = [
    "PRESENT_MIN_VISIBLE", "GROUND_GATE_MARGIN_M", "NOT_KEPT", "FALSE_ALARM", "HIT", "DONT_CARE",
    "ground_gates", "pixel_gates", "max_false_alarms", "ScoredFrame", "prepare_frame", "match", "assign",
    "Confusion", "confusion",
    "SweepPoint", "field_of", "fixed_threshold", "threshold_grid", "sweep", "operating_point",
    "best_pd_at", "roc_auc", "points_auc", "pd_at", "point_at", "threshold_range", "TruthTarget", "truth_targets",
    "fused_frame",
]
