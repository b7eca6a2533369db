"""The thesis' correlation detector (chapter 3): single target (eq. 3.1) and an unknown number of
targets of several classes (eqs. 3.2-3.3, section 3.2), with soft scores for every candidate.

`detect` (unknown number of targets), for each class and polarity:

1. S1 (eq. 3.2): every window centre (i, q) whose best azimuth Omega (the template with the
   largest z1 there) has z1 >= t1, z1 = C(X, T(Omega)) / |T(Omega)| the normalised first metric
   (see `atr_ros.core.statistics`). Found by `atr_ros.core.search`: every pixel and template by
   FFT (mode 'exhaustive') or the region-of-interest pre-screen of section 3.3 (mode 'fast');
   both evaluate z1 with the same arithmetic, so they return the same S1.
2. Clustering (section 3.1.2): S1's points, placed at their footprint centres (window centre +
   template offset), are visited by decreasing z1 (ties: raster order of the window centre);
   each is kept unless a kept point lies closer than J + K (times `cluster_factor`; J x K the
   larger of the two points' templates). So no two kept candidates are closer than J + K, and
   each cluster keeps its maximum of the first metric, as the thesis says.
3. S2 (eq. 3.3): the second metric z2 = 1 - C(X-bar, T') / |T'| is evaluated only at the kept
   points; declared = z2 >= t2. Candidates that fail t2 stay in the output with declared = 0
   and their soft scores (z1, z2, score = a z1 + (1 - a) z2, raw Z1 = Z(X', T), Z2 = Z(X-bar, T')).

Several classes (section 3.2) each use their own thresholds. Classes compete where their
candidates overlap: over all classes (and both polarities), candidates are visited declared
first, then by decreasing score (or raw Z_d = a Z1 + (1 - a) Z2 with competition='raw'; ties:
lower class_id, bright before dark); one is dropped when a
kept candidate of another class or polarity lies closer than `class_overlap` times the smaller of
their two J + K (i.e. about half the smaller target's size by default). Same-class candidates
were already clustered and never compete here.

Polarity: the thesis assumes bright targets on dark ground ('bright'). 'dark' runs the same on
the inverted image 1 - X (the binarisation rule is applied to the inverted image), 'both' runs
both and merges them through the class competition; `polarity` in the output says which.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from atr_ros.core import contrast, search
from atr_ros.core.choices import COMPETITION_RULES, MODES, POLARITIES, STATISTICS
from atr_ros.core.detector_params import SPECS
from atr_ros.core.operators import as_image, check_weight
from atr_ros.core.statistics import binarization_threshold, check_binarization_rule, raw_first, raw_second
from atr_ros.core.types import CANDIDATE_DTYPE, ClassTemplates



def _unit(name, v, closed_top=True):
    ok = isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, bool) and math.isfinite(v) \
        and 0.0 <= float(v) and (float(v) <= 1.0 if closed_top else float(v) < 1.0)
    if not ok:
        raise ValueError(f"{name} must be a number in [0, 1{']' if closed_top else ')'}, got {v!r}")
    return float(v)


@dataclass(frozen=True)
class DetectorConfig:
    """Settings of `detect` / `detect_single` (validated on construction: ValueError).

    a                   weight of the first metric in the dual statistic (eq. 2.4, 3.1), [0, 1]
    binarize_threshold  T of X-bar(T) in the second metric: a number in [0, 1], 'otsu', or
                        'mean+<k>std' (per frame; see `atr_ros.core.statistics`)
    polarity            'bright' targets on dark ground (the thesis), 'dark' on bright, 'both'
    mode                'fast' (section 3.3 pre-screen) or 'exhaustive' (every pixel, azimuth, class)
    screen_offset       the fast screen's ground offset c as a fraction of the smallest t1, [0, 1)
                        (0: the plain bound C(X, U) >= t1 min|T|; results never depend on it,
                        only the speed does)
    screen_scale        block size s of the fast screen's block-summed image, integer >= 1
                        (speed only, like screen_offset; see `atr_ros.core.search`)
    cluster_factor      cluster distance = cluster_factor * (J + K) (thesis: 1), > 0
    class_overlap       cross-class competition radius = class_overlap * min(J + K) of the two
                        candidates, [0, 1] (0: classes never suppress each other)
    margin              border of zero pixels around each silhouette in the second metric's
                        window, as a fraction of the silhouette box's mean side (J + K) / 2,
                        rounded up, >= 0 (0: the template exactly as given). Template banks crop
                        silhouettes to their bounding box, where an axis-aligned box has no
                        outside pixel at all (|T'| = 0) and the second metric could never reject
                        anything; the margin gives T' the ring of background the thesis'
                        Fig. 3.4 shows. z1 does not change (zero pixels add nothing to C(X, T));
                        z2, Z2 and the window size J x K of the raw Z use the widened window;
                        the cluster distance uses the silhouette's own J + K.
    competition         how overlapping candidates of different classes are ranked, after
                        declared before undeclared: 'score' (default) by the normalised
                        a z1 + (1 - a) z2, which favours a small template that is all bright
                        inside; 'raw' by the raw dual statistic
                        Z_d = a Z(X', T) + (1 - a) Z(X-bar, T') of eqs. 2.5 / 3.1, the thesis'
                        own decision statistic, which grows with the window: of two declared
                        explanations of one bright object the larger template that still
                        passes both thresholds wins (a small box inside a tank's bright body
                        passes too, but explains only part of it). 'raw' is not the default
                        yet: on swarm3 it only pays with a lower tank t1, which was not
                        re-validated in time (see docs/detector.md).
    """

    a: float = SPECS["a"].default
    binarize_threshold: float | str = SPECS["binarize_threshold"].default
    polarity: str = SPECS["polarity"].default
    mode: str = SPECS["search_mode"].default
    screen_offset: float = 0.4
    screen_scale: int = 2
    cluster_factor: float = SPECS["cluster_factor"].default
    class_overlap: float = 0.5
    margin: float = SPECS["template_margin"].default
    competition: str = SPECS["competition"].default
    statistic: str = SPECS["statistic"].default
    min_surround_inside: float = SPECS["min_surround_inside"].default
    dark_t2_allowance: float = SPECS["dark_t2_allowance"].default
    false_alarm_budget: float = SPECS["false_alarm_budget"].default
    class_temperature: float = SPECS["class_temperature"].default
    dark_class_temperature: float = SPECS["dark_class_temperature"].default
    shading_weight: float = SPECS["shading_weight"].default
    cast_shadow_factor: float = SPECS["cast_shadow_factor"].default
    outline_search: bool = SPECS["outline_search"].default
    outline_t: float = SPECS["outline_t"].default
    rival_fits: bool = SPECS["rival_fits"].default

    def __post_init__(self):
        check_weight(self.a)
        check_binarization_rule(self.binarize_threshold)
        if self.polarity not in POLARITIES:
            raise ValueError(f"polarity must be one of {', '.join(POLARITIES)}, got {self.polarity!r}")
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        _unit("screen_offset", self.screen_offset, closed_top=False)
        if isinstance(self.screen_scale, bool) or not isinstance(self.screen_scale, (int, np.integer)) \
                or not 1 <= self.screen_scale <= 16:
            raise ValueError(f"screen_scale must be an integer in [1, 16], got {self.screen_scale!r}")
        f = self.cluster_factor
        if isinstance(f, bool) or not isinstance(f, (int, float)) or not math.isfinite(f) or f <= 0:
            raise ValueError(f"cluster_factor must be a positive number, got {f!r}")
        _unit("class_overlap", self.class_overlap)
        if self.statistic not in STATISTICS:
            raise ValueError(f"statistic must be one of {', '.join(STATISTICS)}, got {self.statistic!r}")
        _unit("min_surround_inside", self.min_surround_inside)
        _unit("dark_t2_allowance", self.dark_t2_allowance)
        b = self.false_alarm_budget
        if isinstance(b, bool) or not isinstance(b, (int, float)) or not math.isfinite(b) or b < 0:
            raise ValueError(f"false_alarm_budget must be a number >= 0, got {b!r}")
        _unit("class_temperature", self.class_temperature)
        _unit("dark_class_temperature", self.dark_class_temperature)
        _unit("cast_shadow_factor", self.cast_shadow_factor)
        if not isinstance(self.outline_search, (bool, np.bool_)):
            raise ValueError(f"outline_search must be true or false, got {self.outline_search!r}")
        _unit("outline_t", self.outline_t)
        if not isinstance(self.rival_fits, (bool, np.bool_)):
            raise ValueError(f"rival_fits must be true or false, got {self.rival_fits!r}")
        w = self.shading_weight
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not math.isfinite(w) or not 0 <= w <= 10:
            raise ValueError(f"shading_weight must be a number in [0, 10], got {w!r}")
        if self.competition not in COMPETITION_RULES:
            raise ValueError(f"competition must be one of {', '.join(COMPETITION_RULES)}, got {self.competition!r}")
        m = self.margin
        if isinstance(m, bool) or not isinstance(m, (int, float)) or not math.isfinite(m) or m < 0:
            raise ValueError(f"margin must be a number >= 0, got {m!r}")

    @property
    def polarity_codes(self) -> tuple[int, ...]:
        """0: bright targets (X as is), 1: dark targets (X inverted)."""
        return {"bright": (0,), "dark": (1,), "both": (0, 1)}[self.polarity]


def check_classes(classes, shape: tuple[int, int]) -> list[ClassTemplates]:
    """The classes to search, validated against an image of `shape`: ValueError naming the class
    and template for anything the detector cannot search. A class with no templates (the
    template bank refused every silhouette for this view) is skipped."""
    if isinstance(classes, ClassTemplates):
        raise ValueError("classes must be a sequence of ClassTemplates, got a single ClassTemplates")
    out = list(classes)
    for c in out:
        if not isinstance(c, ClassTemplates):
            raise ValueError(f"classes must hold ClassTemplates, got {type(c).__name__}")
        where = f"class {c.class_id} ({c.name})"
        _unit(f"{where}: t1", c.t1)
        _unit(f"{where}: t2", c.t2)
        if not c.templates:
            continue
        # a TemplateBank's (its layout key in meta): the renderer's frozen 0/1 masks, checked
        # once there rather than every frame here
        rendered = isinstance(c.meta, dict) and c.meta.get("layout_key") is not None and \
            all(isinstance(t.mask, np.ndarray) and not t.mask.flags.writeable for t in c.templates)
        for k, t in enumerate(c.templates):
            m = np.asarray(t.mask)
            tw = f"{where} template {k}"
            if m.shape[0] > shape[0] or m.shape[1] > shape[1]:
                raise ValueError(f"{tw}: template larger than image ({m.shape[0]}x{m.shape[1]} template, "
                                 f"{shape[0]}x{shape[1]} image)")
            if not all(math.isfinite(float(v)) for v in (*t.offset, t.azimuth)):
                raise ValueError(f"{tw}: offset and azimuth must be finite")
            if rendered:
                continue
            if m.dtype == object or m.dtype.kind not in "fbiu":
                raise ValueError(f"{tw}: mask must be a 0/1 array, got dtype {m.dtype}")
            if m.ndim != 2 or m.size == 0:
                raise ValueError(f"{tw}: mask must be a non-empty 2-D array, got shape {m.shape}")
            if not np.all((m == 0) | (m == 1)):
                raise ValueError(f"{tw}: mask must hold only 0 and 1 (NaN or other values found)")
            if not m.any():
                raise ValueError(f"{tw}: mask has no pixel inside the silhouette")
    return [c for c in out if c.templates]


def _image(image) -> np.ndarray:
    X = as_image(image, "image")
    lo, hi = float(X.min()), float(X.max())
    if lo < 0.0 or hi > 1.0:
        raise ValueError(f"image: pixel values must lie in [0, 1], found [{lo:.4g}, {hi:.4g}]")
    return np.ascontiguousarray(X, dtype=np.float32)


def cluster_maxima(rows, cols, values, radius, order_key=None) -> np.ndarray:
    """Indices of the points kept by the thesis' clustering (section 3.1.2): points visited by
    decreasing `values` (ties: increasing `order_key`, default the index), each kept unless a
    kept point lies closer than max(radius of the two). No two kept points are closer than that."""
    n = len(values)
    if n == 0:
        return np.zeros(0, np.int64)
    key = np.arange(n) if order_key is None else np.asarray(order_key)
    remaining = np.lexsort((key, -np.asarray(values, np.float64)))
    pos = np.stack([np.asarray(rows, np.float64), np.asarray(cols, np.float64)], axis=1)
    radius = np.asarray(radius, np.float64)
    kept = []
    while remaining.size:
        k = remaining[0]
        kept.append(k)
        d2 = ((pos[remaining] - pos[k]) ** 2).sum(axis=1)
        gate = np.maximum(radius[remaining], radius[k])
        remaining = remaining[d2 >= gate * gate]
    return np.array(kept, np.int64)


def competition_rank(cands: np.ndarray, a: float, rule: str = "score") -> np.ndarray:
    """The value the class competition ranks candidates by (larger wins; DetectorConfig's
    `competition`): 'raw' the raw dual statistic a Z1 + (1 - a) Z2 (eq. 3.1), 'score' the
    normalised score a z1 + (1 - a) z2."""
    if rule == "raw":
        return a * cands["Z1"].astype(np.float64) + (1 - a) * cands["Z2"].astype(np.float64)
    if rule == "score":
        return cands["score"].astype(np.float64)
    if rule == "fit":
        return cands["z1"].astype(np.float64)
    raise ValueError(f"competition must be one of {', '.join(COMPETITION_RULES)}, got {rule!r}")


def within_reach(cands: np.ndarray, gates: np.ndarray, overlap: float, i: int, others) -> np.ndarray:
    """Which of the candidates `others` (indices, or a mask or slice) lie within candidate i's
    competition radius, `overlap` times the smaller of the two gates J + K."""
    d2 = (cands["row"][others] - cands["row"][i]) ** 2 + (cands["col"][others] - cands["col"][i]) ** 2
    r = overlap * np.minimum(gates[others], gates[i])
    return d2 < r * r


def compete(cands: np.ndarray, gates: np.ndarray, overlap: float, rank: np.ndarray | None = None,
            declared_first: bool = True) -> np.ndarray:
    """Mask of candidates kept by the class competition (module docstring): visited declared
    first (unless `declared_first` is false), then by decreasing `rank` (default: the normalised
    score; `competition_rank`)."""
    n = len(cands)
    keep = np.ones(n, bool)
    if n < 2 or overlap <= 0:
        return keep
    rank = cands["score"].astype(np.float64) if rank is None else np.asarray(rank, np.float64)
    first = -cands["declared"].astype(np.int64) if declared_first else np.zeros(n, np.int64)
    order = np.lexsort((cands["polarity"], cands["class_id"], -rank, first))
    group = cands["class_id"].astype(np.int64) * 2 + cands["polarity"]
    kept: list[int] = []
    for i in order:
        if kept:
            k = np.array(kept)
            if np.any((group[k] != group[i]) & within_reach(cands, gates, overlap, i, k)):
                keep[i] = False
                continue
        kept.append(int(i))
    return keep


def rivals(cands: np.ndarray, gates: np.ndarray, overlap: float, i: int) -> dict[int, int]:
    """The classes competing for candidate i's place (candidates of another class and i's
    polarity within the competition radius, `compete`'s): class id -> its best-fitting candidate
    there (by z1)."""
    cls = cands["class_id"].astype(np.int64)
    near = within_reach(cands, gates, overlap, i, slice(None)) & (cls != cls[i]) & \
        (cands["polarity"] == cands["polarity"][i])
    out = {}
    for j in np.flatnonzero(near):
        c = int(cls[j])
        if c not in out or cands["z1"][j] > cands["z1"][out[c]]:
            out[c] = int(j)
    return out


class Rivals:
    """`rivals` of one set of candidates, each place looked up once (the evidence settling and
    the posterior ask for the same ones)."""

    def __init__(self, cands: np.ndarray, gates: np.ndarray, overlap: float):
        self.cands, self.gates, self.overlap = cands, gates, overlap
        self._of: dict[int, dict] = {}

    def __call__(self, i: int) -> dict[int, int]:
        i = int(i)
        if i not in self._of:
            self._of[i] = rivals(self.cands, self.gates, self.overlap, i)
        return self._of[i]


def class_fit(cands: np.ndarray) -> np.ndarray:
    """Each candidate's silhouette fit as evidence for its class: z1, and for a dark-polarity
    candidate of the contrast statistic its open-side fit (`contrast.sector_fits`): a dark
    target's cast shadow, joined to it on one side, favours a larger silhouette in z1."""
    return np.where(cands["polarity"] == 1, cands["z1_open"], cands["z1"]).astype(np.float64)


def fit_evidence(cands: np.ndarray, fit: np.ndarray | None = None):
    """The evidence for each class at a place (`class_posterior`, `settle_by_evidence`): its
    silhouette's fit (`fit`, per candidate; default `class_fit`, an outline candidate's is its
    outline match). Called as evidence(i, rivals) -> (candidate i's, {class: rival's})."""
    z1 = class_fit(cands) if fit is None else np.asarray(fit, np.float64)

    def evidence(i: int, rv: dict) -> tuple[float, dict]:
        return float(z1[i]), {c: float(z1[j]) for c, j in rv.items()}
    return evidence


#: How much of the gap in z1 between two classes at a place counts as evidence: min(1, this x (1 -
#: IoU)), IoU that of their silhouettes as placed. Where two silhouettes nearly coincide (a sphere
#: and an upright cylinder of one size seen obliquely: IoU 0.8-0.9) their z1 differ by what
#: their few differing pixels see, the target's own shadow or a lit cap over a shaded underside
#: as much as its outline, and the shading should decide. Chosen on the suite's tuning split and
#: the third renderer's first seed (docs/suite.md "Whose silhouettes nearly coincide").
SILHOUETTE_GAP_GAIN = 2.0

#: A walled class's evidence at a contested place (`shaded_evidence`) gains WALL_SIDE_GAIN x (its
#: side's contrast with the ground beside it, `contrast.side_contrast`, - WALL_SIDE_LEVEL), for
#: bright and dark candidates: a cylinder's silhouette laid over a saturated sphere's lit disk
#: has its side on the ground. The levels are a logistic fit's on the tuning seeds' contested
#: places, the gains a quarter of that fit's, chosen on the tuning seeds (docs/suite.md "The
#: cylinder's side").
WALL_SIDE_GAIN = (0.016, 0.021)
WALL_SIDE_LEVEL = (0.65, 1.08)


def shaded_evidence(cands: np.ndarray, shaded, weight: float, fit: np.ndarray | None = None):
    """The evidence z1 (or `fit`, as `fit_evidence`) + weight x shaded fit (`contrast.shaded_fit`,
    `shaded(i)` candidate i's):
    the silhouette's fit and how well the class's shaded surface explains the window. A sphere
    seen from above fits a window a little worse than the smaller cylinder top inside its dark
    limb (z1), but its shading explains the limb; the two err in opposite directions. Where a
    template at the place has no surface (made by hand), the place is judged by z1 alone. A
    sphere and an upright cylinder seen from above have one outline: for outline candidates the
    shading tells them apart. With `shaded.overlap(i, j)` (`ShadedFits`: the IoU of two
    candidates' silhouettes) a rival's evidence counts the gap in z1 only as far as the
    silhouettes differ (SILHOUETTE_GAP_GAIN). With `shaded.side(j)` (`ShadedFits`: a walled
    class's side contrast, NaN for others) each walled class's evidence moves by WALL_SIDE_GAIN x
    (side - WALL_SIDE_LEVEL)."""
    z1 = class_fit(cands) if fit is None else np.asarray(fit, np.float64)
    plain = fit_evidence(cands, z1)
    overlap = getattr(shaded, "overlap", None)
    side = getattr(shaded, "side", None)

    def wall(j: int) -> float:
        v = float("nan") if side is None else side(j)
        if not math.isfinite(v):
            return 0.0
        p = int(cands["polarity"][j] == 1)
        return WALL_SIDE_GAIN[p] * (v - WALL_SIDE_LEVEL[p])

    def evidence(i: int, rv: dict) -> tuple[float, dict]:
        fits = [shaded(i)] + [shaded(j) for j in rv.values()]
        if not np.all(np.isfinite(fits)):
            own, others = plain(i, rv)
        else:
            others = {}
            for (c, j), f in zip(rv.items(), fits[1:]):
                share = 1.0 if overlap is None else min(1.0, SILHOUETTE_GAP_GAIN * (1.0 - overlap(i, j)))
                others[c] = float(z1[i] + share * (z1[j] - z1[i]) + weight * f)
            own = float(z1[i] + weight * fits[0])
        return own + wall(i), {c: others[c] + wall(j) for c, j in rv.items()}
    return evidence


def contested(cands: np.ndarray, gates: np.ndarray, overlap: float, keep: np.ndarray, evidence=None,
              rivals_of: Rivals | None = None):
    """Each kept candidate whose place other classes compete for: (i, its rivals, its evidence,
    the rivals' evidence by class), `evidence` being `fit_evidence` (z1) unless given."""
    evidence = evidence or fit_evidence(cands)
    rivals_of = rivals_of or Rivals(cands, gates, overlap)
    for i in np.flatnonzero(keep):
        rv = rivals_of(i)
        if rv:
            own, others = evidence(int(i), rv)
            yield int(i), rv, own, others


def class_posterior(cands: np.ndarray, gates: np.ndarray, overlap: float, keep: np.ndarray,
                    temperature: float, evidence=None, rivals_of: Rivals | None = None,
                    dark_temperature: float | None = None) -> np.ndarray:
    """Per kept candidate, the probability that its class is the one in view among the classes
    that competed for the place (`rivals`): exp(e / tau) over the sum of it and each rival
    class's exp(e_c / tau), e the evidence (`fit_evidence`, z1, unless given), tau =
    `temperature` (`dark_temperature` for dark-polarity candidates, when given). 1 where no other
    class competed, and where tau is 0. Of two classes whose silhouettes fit a place equally well
    (a sphere and an upright cylinder of nearly one size, seen from above) the winner is a coin
    toss, and its score should say so rather than rank with the sure ones."""
    out = np.ones(len(cands))
    taus = (temperature, temperature if dark_temperature is None else dark_temperature)
    if max(taus) <= 0 or len(cands) < 2:
        return out[keep]
    for i, rv, own, others in contested(cands, gates, overlap, keep, evidence, rivals_of):
        tau = taus[1] if cands["polarity"][i] == 1 else taus[0]
        if tau > 0:
            out[i] = 1.0 / (1.0 + np.sum(np.exp((np.array([others[c] for c in sorted(others)]) - own) / tau)))
    return out[keep]


def settle_by_evidence(cands: np.ndarray, gates: np.ndarray, overlap: float, keep: np.ndarray,
                       evidence, rivals_of: Rivals | None = None) -> np.ndarray:
    """The competition's places judged again by `evidence` (`shaded_evidence`): where a rival
    class's evidence is the larger, its candidate is kept instead. Returns the new keep mask."""
    keep = keep.copy()
    for i, rv, own, others in contested(cands, gates, overlap, keep.copy(), evidence, rivals_of):
        lead = max(others, key=others.get)
        if others[lead] > own:
            keep[i] = False
            keep[rv[lead]] = True
    return keep


def settle_classes(cands: np.ndarray, gates: np.ndarray, config: "DetectorConfig", shaded=None) -> np.ndarray:
    """`settled`'s kept candidates."""
    return settled(cands, gates, config, shaded)[0]


def settled(cands: np.ndarray, gates: np.ndarray, config: "DetectorConfig", shaded=None):
    """(kept candidates, the mask of `cands` they are): the candidates the class competition keeps
    (`compete`, ranked by `config.competition`), with the contrast statistic's scores times their
    class posterior (`class_posterior`); the thesis statistic's scores stay its own. With `shaded`
    (candidate i's shaded fit) and config.shading_weight > 0, the contrast statistic's places go to
    the class of the larger evidence z1 + weight x shaded fit (`shaded_evidence`), which the
    posterior then weighs. Dark candidates beside a stronger bright one are then marked as its cast
    shadow (`mark_cast_shadows`)."""
    keep = compete(cands, gates, config.class_overlap, competition_rank(cands, config.a, config.competition),
                   declared_first=config.competition != "fit")
    if config.statistic != "contrast":
        return cands[keep], keep
    kept, keep = _class_decision(cands, gates, config, keep, shaded)
    mark_cast_shadows(kept, gates[keep], config.cast_shadow_factor)
    return kept, keep


def _class_decision(cands: np.ndarray, gates: np.ndarray, config: "DetectorConfig", keep: np.ndarray, shaded=None,
                    fit: np.ndarray | None = None):
    """The contrast statistic's class decision at the places the competition kept (`keep`): with
    `shaded` and config.shading_weight > 0 each place goes to the class of the larger evidence
    (`shaded_evidence`, else `fit_evidence`; `fit` per candidate, default `class_fit`), and the
    kept candidates' scores are multiplied by their class posterior. Returns (the kept
    candidates, their mask)."""
    rivals_of = Rivals(cands, gates, config.class_overlap)
    evidence = fit_evidence(cands, fit)
    if shaded is not None and config.shading_weight > 0:
        evidence = shaded_evidence(cands, shaded, config.shading_weight, fit)
        keep = settle_by_evidence(cands, gates, config.class_overlap, keep, evidence, rivals_of)
    kept = cands[keep]
    kept["score"] *= class_posterior(cands, gates, config.class_overlap, keep, config.class_temperature, evidence,
                                     rivals_of, config.dark_class_temperature)
    return kept, keep


def add_outline_candidates(kept: np.ndarray, kept_gates: np.ndarray, found: np.ndarray, found_gates: np.ndarray,
                           config: "DetectorConfig", shaded=None) -> np.ndarray:
    """The kept region candidates followed by the outline candidates (`contrast_search.outline_records`)
    of places they leave free: an outline candidate closer than cluster_factor x the larger
    gate J + K to a kept candidate of any class is the same target. The ones left compete across
    classes as region candidates do (`settled`), by their outline match plus their shaded fit
    (`shaded_evidence`; `shaded`: the `ShadedFits` of `found`), their scores times their class
    posterior; a dark one beside a brighter candidate at least as strong is its cast shadow
    (`mark_cast_shadows`' rule). The region candidates stay as they are."""
    if not len(found):
        return kept
    free = np.ones(len(found), bool)
    if len(kept):
        d2 = (found["row"][:, None] - kept["row"][None, :]).astype(np.float64) ** 2 + \
            (found["col"][:, None] - kept["col"][None, :]).astype(np.float64) ** 2
        reach = config.cluster_factor * np.maximum(found_gates[:, None], kept_gates[None, :])
        free = ~(d2 < reach * reach).any(axis=1)
    index = np.flatnonzero(free)
    found, found_gates = found[index], found_gates[index]
    if not len(found):
        return kept
    own = None if shaded is None else shaded.subset(index)
    found, keep = _class_decision(found, found_gates, config, compete(found, found_gates, config.class_overlap), own,
                                  found["outline"])
    found_gates = found_gates[keep]
    both = np.concatenate([kept, found])
    mark_cast_shadows(both, np.concatenate([kept_gates, found_gates]), config.cast_shadow_factor,
                      np.arange(len(both)) >= len(kept))
    return both


#: A dark candidate is a bright one's cast shadow within this share of their two gates J + K.
SHADOW_REACH = 0.5


def cast_shadows(cands: np.ndarray, gates: np.ndarray) -> np.ndarray:
    """Mask of the dark-polarity candidates that lie within SHADOW_REACH x (their gate + the
    other's) of a bright-polarity candidate scoring at least as high. A bright target casts its
    shadow on the ground beside it, and the dark polarity finds that shadow as a dark blob the
    size of the target; a dark target rarely stands next to a brighter one."""
    out = np.zeros(len(cands), bool)
    dark, bright = np.flatnonzero(cands["polarity"] == 1), np.flatnonzero(cands["polarity"] == 0)
    if not len(dark) or not len(bright):
        return out
    d2 = (cands["row"][dark, None] - cands["row"][None, bright]).astype(np.float64) ** 2 + \
        (cands["col"][dark, None] - cands["col"][None, bright]).astype(np.float64) ** 2
    reach = SHADOW_REACH * (gates[dark, None] + gates[None, bright])
    stronger = cands["score"][None, bright] >= cands["score"][dark, None]
    out[dark] = ((d2 < reach * reach) & stronger).any(axis=1)
    return out


def mark_cast_shadows(cands: np.ndarray, gates: np.ndarray, factor: float, markable: np.ndarray | None = None
                      ) -> None:
    """In place: the candidates `cast_shadows` names (among `markable`, a mask; default all) get
    their score times `factor` and are not declared (DetectorConfig.cast_shadow_factor; 1 leaves
    every candidate as it is)."""
    if factor >= 1 or len(cands) < 2:
        return
    shadow = cast_shadows(cands, gates)
    if markable is not None:
        shadow &= markable
    cands["score"][shadow] *= factor
    cands["declared"][shadow] = 0


class ShadedFits:
    """`settle_classes`' `shaded`: shaded(i) is candidate i's shaded fit (`contrast.shaded_fit`,
    the best within contrast.SHADED_REACH of its window centre) in image X with its template
    (`preps[i]`, the PreparedClass it was found with), computed once, NaN for a template without
    a surface (made by hand); overlap(i, j) the IoU of candidates i's and j's silhouettes where
    they were found (`shaded_evidence`). `index` maps the candidates asked for to those of
    `cands` (a subset's view)."""

    def __init__(self, X: np.ndarray, cands: np.ndarray, preps: list, index=None, memo=None, sides=None):
        self.X, self.cands, self.preps = X, cands, preps
        self.index = index
        self.memo: dict[int, float] = {} if memo is None else memo
        self.sides: dict[int, float] = {} if sides is None else sides

    def _at(self, i: int) -> int:
        return int(i) if self.index is None else int(self.index[i])

    def _template(self, i: int):
        """Candidate i's (of `cands`) class, template index, surface (None for one made by hand),
        window centre element, margin and window centre in the frame."""
        prep, a = self.preps[i], int(self.cands["template"][i])
        surface = prep.surfaces[a] if a < len(prep.surfaces) else None
        return (prep, a, surface, tuple(int(v) for v in prep.centres[a]), int(prep.margins[a]),
                int(self.cands["wrow"][i]), int(self.cands["wcol"][i]))

    def __call__(self, i: int) -> float:
        i = self._at(i)
        if i not in self.memo:
            prep, a, surface, anchor, margin, row, col = self._template(i)
            self.memo[i] = float("nan") if surface is None else contrast.shaded_fit_of(
                self.X, _shaded_model(prep, a, surface), anchor, margin, row, col, contrast.SHADED_REACH,
                contrast.SHADED_TRIM)
        return self.memo[i]

    def overlap(self, i: int, j: int) -> float:
        placed = [self._placed(self._at(k)) for k in (i, j)]
        return search.mask_iou(*placed)

    def side(self, i: int) -> float:
        """Candidate i's `contrast.side_contrast` where its class is walled (its template's
        surface says so) and its template has a top region; NaN elsewhere. Computed once."""
        i = self._at(i)
        if i not in self.sides:
            prep, a, surface, anchor, margin, row, col = self._template(i)
            tops = prep.layout.full.tops
            top = None if tops is None else tops[a]
            self.sides[i] = float("nan") if surface is None or not surface.walled or top is None else \
                contrast.side_contrast(self.X, prep.masks[a], top, anchor, margin, row, col)
        return self.sides[i]

    def _placed(self, i: int):
        prep, a, _, _, _, row, col = self._template(i)
        return prep.masks[a], prep.centres[a], (row, col)

    def subset(self, index) -> "ShadedFits":
        """The same fits for the candidates `index` of these (the memos shared)."""
        index = np.asarray(index) if self.index is None else np.asarray(self.index)[np.asarray(index)]
        return ShadedFits(self.X, self.cands, self.preps, index, self.memo, self.sides)


def shaded_fits(X: np.ndarray, cands: np.ndarray, preps: list) -> ShadedFits:
    """`ShadedFits` of the candidates in image X."""
    return ShadedFits(X, cands, preps)


def _shaded_model(prep, a: int, surface) -> contrast.ShadedModel:
    """Template a's contrast.ShadedModel, kept with the class's layout (one rendering: its
    masks and surfaces) for every frame that view recurs."""
    key = ("shaded", a, int(prep.margins[a]))
    hit = prep.layout.derived.get(key)
    if hit is None:
        hit = prep.layout.derived[key] = contrast.shaded_model(prep.masks[a], surface.normals, int(prep.margins[a]))
    return hit


def _records(img, prep, ct, polarity, flat, a_idx, z1, config) -> tuple[np.ndarray, np.ndarray]:
    """Candidate records (and their J + K gates) of one class's kept window centres."""
    N = img.X.shape[1]
    rows, cols = flat // N, flat % N
    z2 = search.evaluate_second(img, prep, rows, cols, a_idx)
    out = np.zeros(len(flat), CANDIDATE_DTYPE)
    J, K = prep.windows[a_idx, 0], prep.windows[a_idx, 1]     # the second metric's window
    inside = prep.inside[a_idx]
    out["wrow"], out["wcol"] = rows, cols
    out["row"] = rows + prep.offsets[a_idx, 0]
    out["col"] = cols + prep.offsets[a_idx, 1]
    out["class_id"] = ct.class_id
    out["template"] = a_idx
    out["azimuth"] = prep.azimuths[a_idx]
    out["z1"], out["z2"] = z1, z2
    out["score"] = config.a * z1 + (1 - config.a) * z2
    out["Z1"] = raw_first(z1, J, K, inside)
    out["Z2"] = raw_second(z2, J, K, inside)
    out["polarity"] = polarity
    out["declared"] = (z1 >= ct.t1) & (z2 >= ct.t2)
    return out, prep.shapes[a_idx].sum(axis=1).astype(np.float64)


def _search_images(X, preps, config, polarity):
    Xp = X if polarity == 0 else np.subtract(1.0, X, dtype=np.float32)
    return search.SearchImage.build(Xp, preps, binarization_threshold(Xp, config.binarize_threshold))


def detect(image, classes: Sequence[ClassTemplates], config: DetectorConfig | None = None,
           frame_pixels: int | None = None) -> np.ndarray:
    """Candidates (CANDIDATE_DTYPE, best score first) of an unknown number of targets of several
    classes in `image` (float H x W in [0, 1]): eqs. 3.2-3.3 per class and polarity, then the
    class competition (module docstring). Every kept cluster maximum that passed t1 is returned;
    declared = 1 for those that also pass t2. ValueError for invalid images, classes or config."""
    config = config or DetectorConfig()
    if not isinstance(config, DetectorConfig):
        raise ValueError(f"config must be a DetectorConfig, got {type(config).__name__}")
    X = _image(image)
    classes = check_classes(classes, X.shape)
    if not classes:
        return np.zeros(0, CANDIDATE_DTYPE)
    preps = [search.prepare(c, config.margin) for c in classes]
    outlined = None
    if config.statistic == "contrast":
        found, gates, outlined = _contrast_candidates(X, classes, preps, config, frame_pixels or X.size)
    else:
        found, gates = _thesis_candidates(X, classes, preps, config)
    cands = np.concatenate(found)
    gate = np.concatenate(gates)
    shaded = None
    if config.statistic == "contrast":
        by_class = {ct.class_id: prep for ct, prep in zip(classes, preps)}
        shaded = shaded_fits(X, cands, [by_class[int(c)] for c in cands["class_id"]])
    cands, keep = settled(cands, gate, config, shaded)
    if outlined is not None:
        recs, o_gates, o_preps = outlined
        cands = add_outline_candidates(cands, gate[keep], recs, o_gates, config, shaded_fits(X, recs, o_preps))
    order = np.lexsort((cands["col"], cands["row"], cands["class_id"], -cands["score"].astype(np.float64)))
    return cands[order]


def _thesis_candidates(X, classes, preps, config):
    """Per class and polarity, the records of the thesis' detector (eqs. 3.2-3.3) and their gates."""
    found, gates = [], []
    for polarity in config.polarity_codes:
        img = _search_images(X, preps, config, polarity)
        x_spec = None

        def x_spectrum():
            nonlocal x_spec
            if x_spec is None:
                x_spec = search.image_spectrum(img.X - np.float32(img.mean), img.fft_shape)
            return x_spec

        if config.mode == "fast":
            c = search.screen_level(min(ct.t1 for ct in classes), config.screen_offset)
            screen = search.Screen.build(img, preps, c, config.screen_scale)
        for ct, prep in zip(classes, preps):
            if config.mode == "fast":
                flats = search.fast_candidates(img, prep, ct.t1, screen, x_spectrum)
            else:
                flats = search.exhaustive_candidates(img, prep, ct.t1, x_spectrum())
            flat, a_idx, z1 = search.evaluate_first(img, prep, flats)
            s1 = z1 >= ct.t1
            flat, a_idx, z1 = flat[s1], a_idx[s1], z1[s1]
            N = X.shape[1]
            radius = config.cluster_factor * (prep.shapes[a_idx].sum(axis=1))
            keep = cluster_maxima(flat // N + prep.offsets[a_idx, 0], flat % N + prep.offsets[a_idx, 1],
                                  z1, radius, order_key=flat)
            recs, gate = _records(img, prep, ct, polarity, flat[keep], a_idx[keep], z1[keep], config)
            found.append(recs)
            gates.append(gate)
    return found, gates


def contrast_pad(preps) -> int:
    """Zero padding of the frame wide enough to gather any window of these classes."""
    return int(max(max(p.layout.full.extent) + int(p.margins.max()) for p in preps)) + 1


def outline_candidates(field, img, tiles, class_id: int, t1: float, config: "DetectorConfig"):
    """One class's outline candidates over its tiles (`contrast_search.outline_found`, clustered as
    S1 is, `contrast_search.outline_records`): (records, gates, the PreparedClass of each)."""
    from atr_ros.core import contrast_search as cs
    o = cs.outline_found(field, tiles)
    return cs.outline_records(img, tiles, o, cluster_s1(o, tiles, config.cluster_factor), class_id, t1, config,
                              config.polarity_codes)


def cluster_s1(s1, tiles, radius_factor: float) -> np.ndarray:
    """Indices of the S1 centres the thesis' clustering keeps (section 3.1.2), placed at their
    footprint centres, visited by decreasing z1 (ties: raster order)."""
    if not len(s1.rows):
        return np.zeros(0, np.int64)
    off = np.empty((len(s1.rows), 2), np.float64)
    size = np.empty(len(s1.rows), np.float64)
    for t in np.unique(s1.tile):
        at = np.flatnonzero(s1.tile == t)
        prep, a = tiles[int(t)].prep, s1.template[at]
        off[at] = prep.offsets[a]
        size[at] = prep.shapes[a].sum(axis=1)
    order_key = s1.rows * (1 << 20) + s1.cols
    # z1 to 1e-4: the FFT (exhaustive) and the gathered (fast) sums differ in their last float
    # digits, which must not decide between two neighbouring centres of one target
    return cluster_maxima(s1.rows + off[:, 0], s1.cols + off[:, 1], np.round(s1.z1, 4), radius_factor * size,
                          order_key=order_key)


def _contrast_candidates(X, classes, preps, config, frame_pixels):
    """Per class and polarity, the records of the contrast-invariant statistic over the whole
    image as one search tile (`atr_ros.core.contrast_search`; with config.rival_fits each class's
    `rival_records` after them), and with config.outline_search the outline candidates' records
    and gates (else None)."""
    from atr_ros.core import contrast_search as cs
    from atr_ros.core.outline import OutlineField
    img = cs.FrameImage(X, contrast_pad(preps))
    edges = OutlineField(X, cs.outline_reach(preps)) if config.outline_search else None
    found, gates, o_found, o_gates, o_preps = [], [], [], [], []
    share = config.false_alarm_budget / (len(classes) * len(config.polarity_codes))
    M, N = X.shape
    searched = []
    for ct, prep in zip(classes, preps):
        tiles = [cs.TileClass((0, M, 0, N), prep)]
        trials = len(prep.layout.group_indices) * frame_pixels / float(prep.shapes[0].prod())
        s1, background = cs.search_class(img, tiles, 0, ct.t1, config.polarity_codes, config.mode, trials)
        searched.append(cs.ClassFound(ct.class_id, ct.t2, tiles, [background], {}, {}))
        for polarity, s in s1.items():
            keep = cluster_s1(s, tiles, config.cluster_factor)
            expected = background.expected_false_alarms(s.rows[keep], s.cols[keep], s.delta[keep], polarity)
            recs, gate = cs.records(img, tiles, s, keep, ct.class_id, ct.t2, polarity, config, expected, share)
            searched[-1].records[polarity], searched[-1].gates[polarity] = recs, gate
            found.append(recs)
            gates.append(gate)
        if edges is not None:
            recs, gate, o_prep = outline_candidates(edges, img, tiles, ct.class_id, ct.t1, config)
            o_found.append(recs)
            o_gates.append(gate)
            o_preps.extend(o_prep)
    if config.rival_fits and len(searched) > 1:
        for c in range(len(searched)):
            recs, gate, _ = cs.rival_records(img, searched, c, config, share)
            found.append(recs)
            gates.append(gate)
    outlined = (np.concatenate(o_found), np.concatenate(o_gates), o_preps) if edges is not None else None
    return found, gates, outlined


def detect_single(image, classes: Sequence[ClassTemplates], config: DetectorConfig | None = None,
                  normalized: bool = False) -> np.ndarray:
    """The single-target detector (eq. 3.1): per class, the (i, q, Omega) maximising

        a Z(X', T(Omega)) + (1 - a) Z(X-bar, T'(Omega))

    over every window centre and template (raw Z of eq. 2.5, T' inside the configured margin;
    `normalized=True` maximises the normalised score a z1 + (1 - a) z2 instead, which does not
    favour larger windows). One candidate per class (CANDIDATE_DTYPE, best score first), the
    best of the configured polarities; declared says whether it passes the class's t1 and t2.
    Exhaustive by nature (two FFT correlations per template); the reference, not the fast path.
    """
    config = config or DetectorConfig()
    if not isinstance(config, DetectorConfig):
        raise ValueError(f"config must be a DetectorConfig, got {type(config).__name__}")
    X = _image(image)
    classes = check_classes(classes, X.shape)
    preps = [search.prepare(c, config.margin) for c in classes]
    a = config.a
    images = {p: _search_images(X, preps, config, p) for p in config.polarity_codes}
    rows = []
    for ct, prep in zip(classes, preps):
        best = None         # (value, polarity, flat, template)
        for polarity, img in images.items():
            binary = (img.X >= img.binarize).astype(np.float32)
            for k, mask in enumerate(prep.masks):
                m = int(prep.margins[k])
                J, K = prep.windows[k]
                inside, outside = prep.inside[k], prep.outside[k]
                bright_inside = search.correlate_anchored(img.X, mask, tuple(prep.centres[k]))    # C(X, T)
                widened = np.pad(mask, m)
                anchor = (int(prep.centres[k, 0]) + m, int(prep.centres[k, 1]) + m)
                bright_outside = search.correlate_anchored(binary, 1 - widened, anchor)         # C(X-bar, T')
                if normalized:
                    z2 = 1 - bright_outside / outside if outside else np.ones_like(img.X)
                    value = a * bright_inside / inside + (1 - a) * z2
                else:   # Z(X', T) = JK - |T| + C(X, T); Z(X-bar, T') = JK - C(X-bar, T')
                    value = a * (J * K - inside + bright_inside) + (1 - a) * (J * K - bright_outside)
                flat = int(np.argmax(value))
                v = float(value.ravel()[flat])
                if best is None or v > best[0]:
                    best = (v, polarity, flat, k)
        _, polarity, flat, k = best
        img = images[polarity]
        z1 = np.array([correlate_window(img, prep, flat, k)], np.float32)
        recs, _ = _records(img, prep, ct, polarity, np.array([flat]), np.array([k]), z1, config)
        rows.append(recs)
    out = np.concatenate(rows) if rows else np.zeros(0, CANDIDATE_DTYPE)
    return out[np.argsort(-out["score"], kind="stable")]


def correlate_window(img, prep, flat: int, k: int) -> float:
    """z1 of template k at window centre `flat`, from the mean-padded image (eq. 2.2)."""
    N = img.X.shape[1]
    i, q = divmod(int(flat), N)
    J, K = prep.shapes[k]
    cj, ck = prep.centres[k]
    up, _, left, _ = img.pad
    win = img.padded[i - cj + up:i - cj + up + J, q - ck + left:q - ck + left + K]
    return float((win * prep.masks[k]).sum(dtype=np.float64) / prep.inside[k])
