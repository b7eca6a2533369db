"""`evidence` (the default; beyond the thesis): a log-odds existence score per target.

Each frame that bears on a target adds a log-likelihood ratio (LLR) of "a target of this class
stands here" against "it does not":

- a *miss* (the frame's view covers the target, with room for its image size, but no candidate
  of its class is there) adds ``max(log(1 - p_d(a)), -max_llr)``; a frame without a known view,
  and a UAV that is silent, add nothing: absence of data is not evidence of absence. p_d(a) is
  the probability that this frame yields a candidate on the target, given the target's apparent
  size a = f * longer_side / slant range (pixels across, `FrameView.pixel_extent`; the thesis'
  range r of Omega = {theta, phi, r}): ``p_detect / (1 + (resolution_px / a) ** resolution_slope)``,
  a logistic in log a that is p_detect/2 at a = resolution_px and tends to p_detect for a target
  well resolved. A frame that could not have resolved the target (a far below resolution_px)
  saw nothing of it, so its miss weighs (almost) nothing; resolution_px = 0 gives one p_detect
  at every range (`detection_probability`);
- a *hit* (a candidate associated to the target) adds ``slope * (s - s0)``, clipped to
  [miss LLR, max_llr], with s = w z1 + (1 - w) z2 the dual statistic (eq. 2.4, normalised) with
  the fusion's weight w (``z1_weight``): the pair mapped to an LLR by a logistic calibration, s0
  being the score at which a candidate is as likely a target as clutter (config/fusion.yaml says
  how the shipped values were fitted). The floor keeps the evidence monotone: a
  weak candidate (it passed T1) never counts against a target more than no candidate at all.

Frames of one UAV are not independent (the same tree fools every frame of the same pass), so
the n frames a source contributes to a target count as n_eff = n / (1 + (n - 1) rho) independent
ones (the effective sample size of n equicorrelated samples): that source's evidence is n_eff
times its mean LLR. With rho = 0.5 one UAV can at most double the evidence of one frame, while
three UAVs that agree add theirs independently. The total, L = prior + sum over sources, decides
like a sequential probability ratio test: declared at L >= confirm_log_odds, pruned at
L <= drop_log_odds; the published score is the existence probability 1 / (1 + exp(-L)).
"""
from __future__ import annotations

import math

import numpy as np

from .common import Frame
from .tracking import GeoTrack, TrackerFuser


def effective_count(n: int, rho: float) -> float:
    """n equicorrelated samples (pairwise correlation rho) are worth this many independent ones."""
    return n / (1.0 + (n - 1) * rho) if n > 0 else 0.0


def hit_llr(score: float, offset: float, slope: float, max_llr: float, floor: float | None = None) -> float:
    """Log-likelihood ratio of one candidate with dual score `score` (logistic calibration),
    clipped to [floor (default -max_llr), max_llr]."""
    lo = -max_llr if floor is None else max(floor, -max_llr)
    return float(np.clip(slope * (score - offset), lo, max_llr))


def calibrated_score(det, z1_weight: float) -> float:
    """The dual statistic of eq. 2.4 with the fusion's own weight: w z1 + (1 - w) z2 (w = 0.5 is the
    detector's default a). Fitted with the offset and slope (`calibrate.fit_pair_llr`): the pair
    keeps apart what one sum mixes (a box the sphere templates fit has a high z1 and a failing z2).
    Falls back to the published score when z1 or z2 is not finite."""
    s = z1_weight * float(det["z1"]) + (1.0 - z1_weight) * float(det["z2"])
    return s if math.isfinite(s) else float(det["score"])


def miss_llr(p_detect: float, max_llr: float) -> float:
    """Log-likelihood ratio of a frame that saw the place and found nothing there."""
    return max(math.log1p(-p_detect), -max_llr)


def detection_probability(apparent_px: float, p_detect: float, resolution_px: float,
                          resolution_slope: float) -> float:
    """P(a candidate | a target `apparent_px` pixels across in view):
    p_detect / (1 + (resolution_px / a) ** resolution_slope), i.e. p_detect times a logistic in
    log a (half of p_detect at a = resolution_px; log a because resolution is a ratio of sizes).
    resolution_px = 0: p_detect at every size. A non-finite or non-positive size: 0 (the frame
    cannot have seen it). Fitted by `calibrate.fit_detection_curve` (config/fusion.yaml says what
    the shipped values rest on)."""
    if resolution_px <= 0:
        return p_detect
    if not (math.isfinite(apparent_px) and apparent_px > 0):
        return 0.0
    ratio_log = resolution_slope * math.log(resolution_px / apparent_px)
    return p_detect * logistic(-ratio_log)


def logistic(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-x)) if x >= 0 else math.exp(x) / (1.0 + math.exp(x))


class EvidenceFuser(TrackerFuser):
    method = "evidence"

    def __init__(self, params=None, classes=None):
        super().__init__(params, classes)
        self._evidence: dict[int, dict[str, list[float]]] = {}   # track_id -> source -> [frames, sum LLR]

    # -- evidence bookkeeping ----------------------------------------------------------------------

    def _add(self, track: GeoTrack, source: str, llr: float) -> None:
        e = self._evidence.setdefault(track.track_id, {}).setdefault(source, [0, 0.0])
        e[0] += 1
        e[1] += llr

    def log_odds(self, track: GeoTrack) -> float:
        p = self.params
        total = p.evidence_prior_log_odds
        for n, s in self._evidence.get(track.track_id, {}).values():
            total += effective_count(int(n), p.evidence_source_correlation) * (s / n)
        return total

    def _miss(self, class_id: int, xy, view) -> float:
        """The miss LLR of a target of `class_id` at ground point `xy` in `view` (None: the
        size is unknown, p_detect as for a well-resolved target)."""
        p = self.params
        pd = p.evidence_p_detect
        if view is not None and p.evidence_resolution_px > 0:
            a = float(view.pixel_extent(np.asarray(xy, float).reshape(1, 2), self.class_info(class_id).size)[0])
            pd = detection_probability(a, pd, p.evidence_resolution_px, p.evidence_resolution_slope)
        return miss_llr(pd, p.evidence_max_llr)

    def _hit(self, det, frame: Frame) -> float:
        p = self.params
        floor = self._miss(int(det["class_id"]), (float(det["x"]), float(det["y"])), frame.view)
        value = float(det["score"]) if p.evidence_statistic == "score" else calibrated_score(det, p.evidence_z1_weight)
        return hit_llr(value, p.evidence_score_offset, p.evidence_score_slope, p.evidence_max_llr, floor=floor)

    # -- hooks ----------------------------------------------------------------------------------------

    def _on_birth(self, det, frame: Frame) -> GeoTrack | None:
        llr = self._hit(det, frame)
        if self.params.evidence_prior_log_odds + llr <= self.params.evidence_drop_log_odds:
            return None      # a candidate that could only be pruned at once starts no target
        t = GeoTrack(self._new_id(), int(det["class_id"]), frame.stamp_ns, frame.source)
        self._add(t, frame.source, llr)
        return t

    def _on_hit(self, track: GeoTrack, det, frame: Frame) -> None:
        self._add(track, frame.source, self._hit(det, frame))

    def _on_miss(self, track: GeoTrack, frame: Frame) -> None:
        self._add(track, frame.source, self._miss(track.class_id, track.xy, frame.view))

    def _settle(self, touched: list[GeoTrack], frame: Frame) -> None:
        for t in touched:
            if t.track_id in self.tracks and self.log_odds(t) <= self.params.evidence_drop_log_odds:
                self._drop(t)

    def _drop(self, track: GeoTrack, why: str = "dropped") -> None:
        super()._drop(track, why)
        self._evidence.pop(track.track_id, None)

    def _on_merge(self, keep: GeoTrack, gone: GeoTrack) -> None:
        into = self._evidence.setdefault(keep.track_id, {})
        for source, (n, total) in self._evidence.get(gone.track_id, {}).items():
            e = into.setdefault(source, [0, 0.0])
            e[0] += n
            e[1] += total

    def _strength(self, track: GeoTrack) -> float:
        return self.log_odds(track)

    def _records(self) -> np.ndarray:
        out = self._empty_fused(len(self.tracks))
        confirm = self.params.evidence_confirm_log_odds
        for rec, t in zip(out, self.tracks.values()):
            self._base_record(t, rec)
            L = self.log_odds(t)
            rec["score"] = logistic(L)
            rec["declared"] = 1 if L >= confirm else 0
        return out

    def _track_stats(self) -> dict:
        confirm = self.params.evidence_confirm_log_odds
        return {"tracks": len(self.tracks),
                "declared": sum(self.log_odds(t) >= confirm for t in self.tracks.values())}
