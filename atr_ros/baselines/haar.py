"""The training-based comparator of the thesis' chapter 4: Haar-like features and a boosted cascade.

The thesis trained OpenCV's `haartraining` (Viola-Jones with Lienhart's extended feature set,
Fig. 4.1). That trainer is in no wheel; this module rebuilds it from well-kept libraries and
exports the result to OpenCV's cascade XML, so `cv2.CascadeClassifier.detectMultiScale` runs it:

* Features: scikit-image's Haar-like features (`haar_like_feature_coord` types 2-x, 2-y, 3-x,
  3-y, 4, with scikit-image's signs) plus the rest of Lienhart's extended set in Fig. 4.1: the
  1:2:1 line features x4, y4, the centre-surround feature, and the 45-degree tilted edge, line
  and centre-surround features (scikit-image has no tilted ones; they use OpenCV's tilted
  rectangles and integral, `tilted_integrals`). Each is at most three weighted rectangles, as
  OpenCV writes them.
* A feature's value is computed exactly as OpenCV's HaarEvaluator does: the weighted sum of its
  rectangle sums over raw 8-bit pixels, divided by sqrt(A * sum(x^2) - sum(x)^2) over the window
  less a one-pixel border (A its area), i.e. by A times the window's standard deviation.
* Each stage is discrete AdaBoost (SAMME with two classes, as haartraining's DAB) of decision
  stumps, each round's stump the one of least weighted error over every feature and threshold,
  found on features sorted once per stage (Viola and Jones' search, `StumpBooster`), grown one
  stump at a time until the stage, with its threshold set to keep `min_hit_rate` of the
  positives, passes at most `max_false_alarm` of the negatives; the next stage trains on the
  positives and the negatives the cascade so far still accepts (hard negatives mined from
  background images, topped up from a pool of random target-free windows), as haartraining does.
"""
from __future__ import annotations

import math
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import numpy as np

#: scikit-image's feature types and the extra types of Lienhart's extended set (Fig. 4.1).
SKIMAGE_TYPES = ("type-2-x", "type-2-y", "type-3-x", "type-3-y", "type-4")
EXTENDED_TYPES = ("line-4-x", "line-4-y", "center-surround")
TILTED_TYPES = ("tilted-2-x", "tilted-2-y", "tilted-3-x", "tilted-3-y", "tilted-4-x", "tilted-4-y",
                "tilted-center-surround")


@dataclass(frozen=True)
class HaarFeature:
    """Up to three weighted rectangles (x, y, w, h, weight) in window pixels (OpenCV's layout).
    A tilted feature's rectangles are turned 45 degrees: top corner (x, y), `w` pixels along the
    down-right diagonal and `h` along the down-left one (OpenCV's tilted rectangles)."""

    rects: tuple
    kind: str
    tilted: bool = False


# --- features ------------------------------------------------------------------------------------

def _bbox(rects):
    r0 = min(r[0][0] for r in rects)
    c0 = min(r[0][1] for r in rects)
    r1 = max(r[1][0] for r in rects)
    c1 = max(r[1][1] for r in rects)
    return c0, r0, c1 - c0 + 1, r1 - r0 + 1


def _rect(coord):
    (r0, c0), (r1, c1) = coord
    return c0, r0, c1 - c0 + 1, r1 - r0 + 1


def _from_skimage(kind: str, coord) -> HaarFeature:
    """scikit-image's value as weighted rectangles: 2-x/2-y = second - first = -whole + 2 second;
    3-x/3-y = middle - the two outer ones = -whole + 2 middle; 4 = (top right + bottom left) -
    (top left + bottom right) = whole - 2 top left - 2 bottom right."""
    x, y, w, h = _bbox(coord)
    if kind in ("type-2-x", "type-2-y", "type-3-x", "type-3-y"):
        rects = ((x, y, w, h, -1.0), (*_rect(coord[1]), 2.0))
    else:
        rects = ((x, y, w, h, 1.0), (*_rect(coord[0]), -2.0), (*_rect(coord[2]), -2.0))
    return HaarFeature(rects, kind)


def _extended(width: int, height: int) -> list[tuple]:
    """Lienhart's upright extras (balanced weights, as OpenCV's traincascade generates them),
    as (kind, rects, tilted) tuples."""
    out = []
    for x in range(width):
        for y in range(height):
            for dx in range(1, width + 1):
                for dy in range(1, height + 1):
                    if x + 4 * dx <= width and y + dy <= height:
                        out.append(("line-4-x", ((x, y, 4 * dx, dy, -1.0), (x + dx, y, 2 * dx, dy, 2.0)), False))
                    if x + dx <= width and y + 4 * dy <= height:
                        out.append(("line-4-y", ((x, y, dx, 4 * dy, -1.0), (x, y + dy, dx, 2 * dy, 2.0)), False))
                    if x + 3 * dx <= width and y + 3 * dy <= height:
                        out.append(("center-surround", ((x, y, 3 * dx, 3 * dy, -1.0), (x + dx, y + dy, dx, dy, 9.0)),
                                    False))
    return out


def _tilted(width: int, height: int) -> list[tuple]:
    """The 45-degree features of Lienhart's set: edge, line and centre-surround, balanced (a
    tilted w x h rectangle covers 2wh pixels). Moving k along a rectangle's w side is (k, k),
    along its h side (-k, k); a rectangle fits the window when x - h >= 0, x + w <= width and
    y + w + h <= height."""
    out = []

    def fits(x, y, w, h):
        return x - h >= 0 and x + w <= width and y + w + h <= height

    def add(kind, *rects):
        if all(fits(*r[:4]) for r in rects):
            out.append((kind, tuple(rects), True))

    for x in range(width):
        for y in range(height):
            for dx in range(1, width + 1):
                if y + dx + 1 > height or x + dx > width:
                    break
                for dy in range(1, height + 1):
                    if y + dx + dy > height or x - dy < 0:
                        break
                    add("tilted-2-x", (x, y, 2 * dx, dy, -1.0), (x, y, dx, dy, 2.0))
                    add("tilted-2-y", (x, y, dx, 2 * dy, -1.0), (x, y, dx, dy, 2.0))
                    add("tilted-3-x", (x, y, 3 * dx, dy, -1.0), (x + dx, y + dx, dx, dy, 3.0))
                    add("tilted-3-y", (x, y, dx, 3 * dy, -1.0), (x - dy, y + dy, dx, dy, 3.0))
                    add("tilted-4-x", (x, y, 4 * dx, dy, -1.0), (x + dx, y + dx, 2 * dx, dy, 2.0))
                    add("tilted-4-y", (x, y, dx, 4 * dy, -1.0), (x - dy, y + dy, dx, 2 * dy, 2.0))
                    add("tilted-center-surround", (x, y, 3 * dx, 3 * dy, -1.0),
                        (x + dx - dy, y + dx + dy, dx, dy, 9.0))
    return out


def haar_features(width: int, height: int, count: int | None = None,
                  rng: np.random.Generator | None = None, tilted: bool = True) -> list[HaarFeature]:
    """The feature set of a width x height window (all of it, or `count` drawn at random):
    scikit-image's types, Lienhart's upright extensions and (with `tilted`) his 45-degree ones."""
    from skimage.feature import haar_like_feature_coord

    if width < 4 or height < 4:
        raise ValueError(f"window must be at least 4x4 pixels, got {width}x{height}")
    # geometry first, converted to features only once drawn (the full set is ~10^5 features)
    specs: list[tuple] = []
    for kind in SKIMAGE_TYPES:
        coords, _ = haar_like_feature_coord(width, height, kind)
        specs.extend((kind, c, None) for c in coords)
    specs.extend(_extended(width, height))
    if tilted:
        specs.extend(_tilted(width, height))
    pick = range(len(specs))
    if count is not None and count < len(specs):
        rng = rng or np.random.default_rng(0)
        pick = np.sort(rng.choice(len(specs), size=int(count), replace=False))
    feats = []
    for i in pick:
        kind, geometry, is_tilted = specs[i]
        feats.append(_from_skimage(kind, geometry) if is_tilted is None else
                     HaarFeature(geometry, kind, tilted=is_tilted))
    return feats


class FeatureTable:
    """Features as index arrays into flattened integral images, for fast vectorised values."""

    def __init__(self, features: list[HaarFeature], width: int, height: int):
        self.features, self.width, self.height = list(features), int(width), int(height)
        n, stride = len(self.features), self.width + 1
        self.corners = np.zeros((n, 3, 4), dtype=np.int64)
        self.weights = np.zeros((n, 3), dtype=np.float64)
        self.tilted = np.array([f.tilted for f in self.features], dtype=bool)
        for i, f in enumerate(self.features):
            for k, (x, y, w, h, wt) in enumerate(f.rects):
                if f.tilted:   # OpenCV's tilted offsets: (x, y), (x - h, y + h), (x + w, y + w), (x + w - h, y + w + h)
                    self.corners[i, k] = (y * stride + x, (y + h) * stride + x - h,
                                          (y + w) * stride + x + w, (y + w + h) * stride + x + w - h)
                else:
                    self.corners[i, k] = (y * stride + x, y * stride + x + w,
                                          (y + h) * stride + x, (y + h) * stride + x + w)
                self.weights[i, k] = wt

    def values(self, windows: np.ndarray, chunk: int = 2048) -> np.ndarray:
        """(N, F) float32 feature values of uint8 windows (N, height, width), OpenCV-normalised."""
        ii, tilt, norm = integrals(windows, tilted=bool(self.tilted.any()))
        flats = (ii.reshape(len(ii), -1), None if tilt is None else tilt.reshape(len(tilt), -1))
        out = np.empty((len(ii), len(self.features)), dtype=np.float32)
        for s in range(0, len(self.features), chunk):
            c, w, t = self.corners[s:s + chunk], self.weights[s:s + chunk], self.tilted[s:s + chunk]
            acc = np.zeros((len(ii), len(c)))
            for which, flat in ((False, flats[0]), (True, flats[1])):
                cols = np.flatnonzero(t == which)
                if flat is None or len(cols) == 0:
                    continue
                for k in range(3):
                    if not np.any(w[cols, k]):
                        continue
                    a, b, cc, d = (flat[:, c[cols, k, j]] for j in range(4))
                    # upright: A - B - C + D; tilted (OpenCV): p0 - p1 - p2 + p3, same shape
                    acc[:, cols] += w[None, cols, k] * (a - b - cc + d)
            out[:, s:s + chunk] = acc / norm[:, None]
        return out


def tilted_integrals(x: np.ndarray) -> np.ndarray:
    """OpenCV's 45-degree integral (the third output of cv2.integral3) of windows (N, h, w):
    T[Y, X] = sum of the pixels (x, y) with y < Y and |x - (X - 1)| <= Y - 1 - y, the triangle
    whose apex is pixel (X - 1, Y - 1). Built from per-row prefix sums, all windows at once."""
    n, h, w = x.shape
    prefix = np.zeros((n, h, w + 1))
    prefix[:, :, 1:] = np.cumsum(x, axis=2)
    T = np.zeros((n, h + 1, w + 1))
    X = np.arange(w + 1)
    for Y in range(1, h + 1):
        for y in range(Y):
            d = Y - 1 - y
            hi, lo = np.clip(X + d, 0, w), np.clip(X - 1 - d, 0, w)
            T[:, Y] += prefix[:, y, hi] - prefix[:, y, lo]
    return T


def integrals(windows: np.ndarray, tilted: bool = False):
    """Integral images (N, h+1, w+1) of uint8 windows, their 45-degree integrals
    (`tilted_integrals`; None unless `tilted`) and OpenCV's variance normaliser per window:
    sqrt(A * sum(x^2) - sum(x)^2) over the window less a one-pixel border (1 when flat)."""
    w = np.asarray(windows)
    if w.ndim != 3 or w.dtype != np.uint8:
        raise ValueError(f"windows must be a uint8 array (N, h, w), got {w.dtype} {w.shape}")
    x = w.astype(np.float64)
    ii = np.zeros((len(w), w.shape[1] + 1, w.shape[2] + 1))
    ii[:, 1:, 1:] = x.cumsum(1).cumsum(2)
    tilt = tilted_integrals(x) if tilted else None
    inner = x[:, 1:-1, 1:-1]
    area = inner.shape[1] * inner.shape[2]
    nf = area * (inner ** 2).sum(axis=(1, 2)) - inner.sum(axis=(1, 2)) ** 2
    return ii, tilt, np.where(nf > 0, np.sqrt(np.maximum(nf, 0)), 1.0)


# --- the cascade -----------------------------------------------------------------------------------

@dataclass
class Stump:
    feature: int          # index into the cascade's features
    threshold: float      # value < threshold -> left
    left: float
    right: float


@dataclass
class Stage:
    stumps: list[Stump]
    threshold: float      # the stage passes a window when the sum of its stumps is >= threshold
    stats: dict = field(default_factory=dict)

    def sums(self, values: np.ndarray, column: dict | None = None) -> np.ndarray:
        """Stage sums of windows given their feature values (N, F); `column` maps a feature
        index to its column in `values` when only some features were computed."""
        s = np.zeros(len(values))
        for st in self.stumps:
            c = st.feature if column is None else column[st.feature]
            s += np.where(values[:, c] < st.threshold, st.left, st.right)
        return s

    @property
    def lowest_sum(self) -> float:
        return float(sum(min(s.left, s.right) for s in self.stumps))


@dataclass
class HaarCascade:
    width: int
    height: int
    features: list[HaarFeature]
    stages: list[Stage]
    meta: dict = field(default_factory=dict)

    def evaluate(self, windows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(stages passed, last evaluated stage's sum) per uint8 window, as OpenCV's predictor:
        a window is a detection when it passes every stage."""
        used = sorted({s.feature for st in self.stages for s in st.stumps})
        values = FeatureTable([self.features[i] for i in used], self.width, self.height).values(windows)
        col = {f: i for i, f in enumerate(used)}
        passed = np.zeros(len(values), dtype=int)
        last = np.zeros(len(values))
        alive = np.ones(len(values), bool)
        for st in self.stages:
            s = st.sums(values[alive], col)
            last[alive] = s
            ok = s >= st.threshold
            idx = np.flatnonzero(alive)
            passed[idx[ok]] += 1
            alive[idx[~ok]] = False
        return passed, last

    def accepts(self, windows: np.ndarray) -> np.ndarray:
        return self.evaluate(windows)[0] == len(self.stages)

    # --- OpenCV's cascade XML (the format opencv_traincascade writes) -----------------------

    def to_xml(self, path: str, sweep: bool = False) -> float:
        """Write the cascade for cv2.CascadeClassifier. With `sweep` the last stage accepts every
        window and its leaves are shifted to make every sum positive (OpenCV's rectangle grouping
        starts a group's weight at DBL_MIN, so negative sums would be lost): detectMultiScale3's
        levelWeights minus the returned offset is then the last stage's true sum, to be swept.
        Returns that offset (0 without `sweep`)."""
        used = sorted({s.feature for st in self.stages for s in st.stumps})
        remap = {f: i for i, f in enumerate(used)}
        root = ET.Element("opencv_storage")
        cas = ET.SubElement(root, "cascade")
        for tag, val in (("stageType", "BOOST"), ("featureType", "HAAR"), ("height", self.height),
                         ("width", self.width)):
            ET.SubElement(cas, tag).text = str(val)
        sp = ET.SubElement(cas, "stageParams")
        for tag, val in (("boostType", "DAB"), ("minHitRate", self.meta.get("min_hit_rate", 0.995)),
                         ("maxFalseAlarm", self.meta.get("max_false_alarm", 0.5)),
                         ("weightTrimRate", 1.0), ("maxDepth", 1),
                         ("maxWeakCount", max((len(s.stumps) for s in self.stages), default=1))):
            ET.SubElement(sp, tag).text = str(val)
        fp = ET.SubElement(cas, "featureParams")
        mode = "ALL" if any(self.features[f].tilted for f in used) else "CORE"
        for tag, val in (("maxCatCount", 0), ("featSize", 1), ("mode", mode)):
            ET.SubElement(fp, tag).text = str(val)
        ET.SubElement(cas, "stageNum").text = str(len(self.stages))
        stages = ET.SubElement(cas, "stages")
        offset = 0.0
        for si, st in enumerate(self.stages):
            last = sweep and si == len(self.stages) - 1
            shift = 0.0
            if last:
                offset = max(0.0, -st.lowest_sum) + 1.0
                shift = offset / len(st.stumps)
            e = ET.SubElement(stages, "_")
            ET.SubElement(e, "maxWeakCount").text = str(len(st.stumps))
            thr = (st.lowest_sum + offset - 1.0) if last else st.threshold
            ET.SubElement(e, "stageThreshold").text = repr(float(thr))
            weak = ET.SubElement(e, "weakClassifiers")
            for s in st.stumps:
                w = ET.SubElement(weak, "_")
                ET.SubElement(w, "internalNodes").text = f"0 -1 {remap[s.feature]} {float(s.threshold)!r}"
                ET.SubElement(w, "leafValues").text = f"{float(s.left + shift)!r} {float(s.right + shift)!r}"
        feats = ET.SubElement(cas, "features")
        for f in used:
            fe = ET.SubElement(feats, "_")
            rects = ET.SubElement(fe, "rects")
            for x, y, w, h, wt in self.features[f].rects:
                ET.SubElement(rects, "_").text = f"{x} {y} {w} {h} {float(wt)!r}"
            ET.SubElement(fe, "tilted").text = "1" if self.features[f].tilted else "0"
        ET.indent(root)
        with open(path, "wb") as fh:
            fh.write(b'<?xml version="1.0"?>\n')
            fh.write(ET.tostring(root))
        return offset

    @classmethod
    def from_xml(cls, path: str) -> "HaarCascade":
        """Read a cascade this module wrote (stump weak classifiers)."""
        try:
            root = ET.parse(path).getroot()
        except (ET.ParseError, OSError) as e:
            raise ValueError(f"{path}: not a readable cascade XML: {e}") from None
        cas = root.find("cascade")
        try:
            width, height = int(cas.findtext("width")), int(cas.findtext("height"))
            feats = []
            for fe in cas.find("features"):
                rects = tuple(tuple(int(v) for v in r.text.split()[:4]) + (float(r.text.split()[4]),)
                              for r in fe.find("rects"))
                feats.append(HaarFeature(rects, "xml", tilted=fe.findtext("tilted", "0").strip() == "1"))
            stages = []
            for e in cas.find("stages"):
                stumps = []
                for w in e.find("weakClassifiers"):
                    nodes = w.findtext("internalNodes").split()
                    leaves = w.findtext("leafValues").split()
                    if len(nodes) != 4 or len(leaves) != 2:
                        raise ValueError("only stump weak classifiers are supported")
                    stumps.append(Stump(int(nodes[2]), float(nodes[3]), float(leaves[0]), float(leaves[1])))
                stages.append(Stage(stumps, float(e.findtext("stageThreshold"))))
        except (AttributeError, TypeError, ValueError, IndexError) as e:
            raise ValueError(f"{path}: not a stump cascade XML ({e})") from None
        return cls(width, height, feats, stages)


# --- training --------------------------------------------------------------------------------------

class StumpBooster:
    """Discrete AdaBoost (SAMME, two classes) of decision stumps, one round at a time.

    Samples start with equal weights; a round picks the stump (feature, threshold, which side
    votes positive) of least weighted error, found from cumulative weight sums along each
    feature's values sorted once (every threshold between two distinct values is tried),
    gives it alpha = log((1 - err) / err), multiplies the weights of the samples it gets wrong
    by exp(alpha) and renormalises. The stump votes +alpha on its positive side and -alpha on
    the other, and sends a value to its left leaf when value < threshold (OpenCV's rule) with
    the threshold a float32 between the two values it separates. `round()` returns None once no
    stump beats chance (err >= 0.5); a perfect stump (err = 0) gets alpha of err = 1e-10 and ends
    the boosting.
    """

    def __init__(self, X: np.ndarray, y: np.ndarray, chunk: int = 512):
        self.X = np.asarray(X, np.float32)
        self.y = np.asarray(y).astype(bool)
        n = len(self.y)
        if self.X.ndim != 2 or len(self.X) != n or n < 2:
            raise ValueError(f"need (N, F) feature values for N >= 2 labelled samples, got {self.X.shape}")
        # one row per feature (contiguous along the samples): its sample order, sorted values,
        # the +1 / -1 label of each sorted sample, and where a threshold fits between neighbours
        xt = np.ascontiguousarray(self.X.T)
        self.order = np.argsort(xt, axis=1, kind="stable")
        self.sorted = np.take_along_axis(xt, self.order, axis=1)
        self.sign = np.where(self.y[self.order], 1.0, -1.0)
        self.split = self.sorted[:, 1:] > self.sorted[:, :-1]
        self.w = np.full(n, 1.0 / n)
        self.chunk = int(chunk)
        self.finished = False
        self.errors: list[float] = []

    def best(self) -> tuple[float, int, int, bool]:
        """(weighted error, feature, sorted index i, positive side left?) of the best stump: the
        threshold lies between sorted values i and i + 1 of that feature."""
        best = (np.inf, -1, -1, False)
        total_pos = float(self.w[self.y].sum())
        total_neg = float(self.w[~self.y].sum())
        for f0 in range(0, self.X.shape[1], self.chunk):
            sl = slice(f0, f0 + self.chunk)
            # d = (positive - negative) weight at or left of sorted index i; the error of voting
            # - on the left and + on the right is (positives left) + (negatives right) = total_neg + d,
            # of the opposite stump total_pos - d
            d = np.cumsum(self.w[self.order[sl]] * self.sign[sl], axis=1)[:, :-1]
            right_pos = total_neg + d
            left_pos = total_pos - d
            err = np.where(self.split[sl], np.minimum(right_pos, left_pos), np.inf)
            f, i = np.unravel_index(int(np.argmin(err)), err.shape)
            if err[f, i] < best[0]:
                best = (float(err[f, i]), f0 + int(f), int(i), bool(left_pos[f, i] < right_pos[f, i]))
        return best

    def round(self) -> Stump | None:
        if self.finished:
            return None
        err, f, i, left_positive = self.best()
        if f < 0 or err >= 0.5:
            self.finished = True
            return None
        lo, hi = self.sorted[f, i], self.sorted[f, i + 1]
        thr = np.float32((float(lo) + float(hi)) / 2.0)
        if not lo < thr <= hi:
            thr = hi
        e = max(err, 1e-10)
        alpha = math.log((1.0 - e) / e)
        stump = Stump(int(f), float(thr), alpha if left_positive else -alpha, -alpha if left_positive else alpha)
        said_positive = np.where(self.X[:, f] < thr, stump.left, stump.right) > 0
        wrong = said_positive != self.y
        self.w = self.w * np.exp(alpha * wrong)
        self.w /= self.w.sum()
        self.errors.append(err)
        if err <= 0:
            self.finished = True
        return stump


def _stage_threshold(pos_sums: np.ndarray, min_hit_rate: float) -> float:
    """The largest threshold that keeps at least `min_hit_rate` of the positives (sum >= thr)."""
    s = np.sort(pos_sums)
    k = int(math.floor((1.0 - min_hit_rate) * len(s)))
    return float(s[min(k, len(s) - 1)] - 1e-6)


def train_cascade(positives: np.ndarray, negative_pool: np.ndarray, n_stages: int = 10,
                  min_hit_rate: float = 0.995, max_false_alarm: float = 0.5, max_weak: int = 50,
                  n_features: int = 4000, n_negatives: int | None = None, seed: int = 0,
                  progress=None, miner=None, max_false_alarms_per_frame: float | None = None) -> HaarCascade:
    """Train a cascade on uint8 windows: `positives` (P, h, w) and a pool of target-free windows.

    Stage k is trained on the positives that stages 0..k-1 accept and on up to `n_negatives`
    (default: as many as the positives, at least 100) negatives those stages still accept: for
    k >= 1 first from `miner(cascade, n)` when given (hard negatives found by running the cascade
    so far over background images, as haartraining does), then from the pool's survivors. A stage stops
    growing at `max_weak` stumps. Training ends after `n_stages` or when fewer than 10 negatives
    survive (the cascade then rejects everything it was shown), or, with `max_false_alarms_per_frame`
    and a miner, once the cascade so far declares at most that many false alarms per background
    image (`miner.last_rate`); with a miner, `meta["false_alarms_per_frame"]` is the finished
    cascade's rate over all the miner's images (`miner.rate`). `progress(stage, stats)` is called
    per stage.
    """
    pos = np.asarray(positives)
    pool = np.asarray(negative_pool)
    if pos.ndim != 3 or pos.dtype != np.uint8 or len(pos) < 4:
        raise ValueError(f"need at least 4 uint8 positive windows (P, h, w), got {pos.dtype} {pos.shape}")
    if pool.ndim != 3 or pool.dtype != np.uint8 or pool.shape[1:] != pos.shape[1:] or len(pool) < 4:
        raise ValueError(f"negative pool must be uint8 windows of the positives' size, got {pool.dtype} {pool.shape}")
    if not (0 < min_hit_rate <= 1 and 0 < max_false_alarm < 1):
        raise ValueError("min_hit_rate must be in (0, 1] and max_false_alarm in (0, 1)")
    rng = np.random.default_rng(seed)
    height, width = pos.shape[1:]
    features = haar_features(width, height, n_features, rng)
    table = FeatureTable(features, width, height)
    n_neg = int(n_negatives or max(100, len(pos)))
    cascade = HaarCascade(width, height, features, [], meta={
        "min_hit_rate": min_hit_rate, "max_false_alarm": max_false_alarm, "max_weak": max_weak,
        "n_features": len(features), "positives": int(len(pos)), "negative_pool": int(len(pool))})
    pos_vals = table.values(pos)
    pos_alive = np.ones(len(pos), bool)
    pool_alive = np.ones(len(pool), bool)
    t_start = time.perf_counter()
    for k in range(int(n_stages)):
        t0 = time.perf_counter()
        survivors = np.flatnonzero(pool_alive)
        negs = np.zeros((0, height, width), np.uint8)
        if miner is not None and k > 0:
            negs = miner(cascade, n_neg)
            if max_false_alarms_per_frame is not None and miner.last_rate <= max_false_alarms_per_frame:
                cascade.meta["stopped"] = (f"after {k} stages: {miner.last_rate:.2f} false alarms per training "
                                           f"frame (at most {max_false_alarms_per_frame:g} wanted)")
                break
        if len(negs) < n_neg and len(survivors):      # topped up from the pool's survivors
            take = rng.choice(survivors, size=min(n_neg - len(negs), len(survivors)), replace=False)
            negs = np.concatenate([negs, pool[take]])
        if len(negs) < 10:
            cascade.meta["stopped"] = f"after {k} stages: only {len(negs)} negatives pass the cascade"
            break
        neg_vals = table.values(negs)
        Xp = pos_vals[pos_alive]
        X = np.vstack([Xp, neg_vals])
        y = np.concatenate([np.ones(len(Xp), int), np.zeros(len(neg_vals), int)])
        # grow the stage one stump at a time until its false-alarm rate is low enough
        booster = StumpBooster(X, y)
        all_stumps = []
        ps, ns = np.zeros(len(Xp)), np.zeros(len(neg_vals))
        thr, fa = 0.0, 1.0
        while len(all_stumps) < max_weak:
            st = booster.round()
            if st is None:
                break                      # no stump beats chance: the stage stays as it is
            all_stumps.append(st)
            ps += np.where(Xp[:, st.feature] < st.threshold, st.left, st.right)
            ns += np.where(neg_vals[:, st.feature] < st.threshold, st.left, st.right)
            thr = _stage_threshold(ps, min_hit_rate)
            fa = float(np.mean(ns >= thr))
            if fa <= max_false_alarm:
                break
        if not all_stumps:
            cascade.meta["stopped"] = f"after {k} stages: boosting found no useful stump"
            break
        m = len(all_stumps)
        stage = Stage(all_stumps, thr)
        stage.stats = {"weak": m, "hit_rate": float(np.mean(ps >= thr)), "false_alarm": fa,
                       "negatives": int(len(neg_vals)), "seconds": time.perf_counter() - t0}
        if miner is not None and k > 0 and hasattr(miner, "last_rate"):
            stage.stats["false_alarms_per_frame"] = float(miner.last_rate)   # what stages 0..k-1 let through
        cascade.stages.append(stage)
        # survivors of the new stage (only the features it uses are evaluated on the pool)
        pos_alive[np.flatnonzero(pos_alive)[stage.sums(Xp) < thr]] = False
        idx = np.flatnonzero(pool_alive)
        for s in range(0, len(idx), 4096):
            part = idx[s:s + 4096]
            pool_alive[part[_stage_sums(table, stage, pool[part]) < thr]] = False
        stage.stats["pool_pass"] = float(pool_alive.mean())
        if progress is not None:
            progress(k, stage.stats)
    if miner is not None and cascade.stages and hasattr(miner, "rate"):
        cascade.meta["false_alarms_per_frame"] = miner.rate(cascade)
    cascade.meta["train_seconds"] = time.perf_counter() - t_start
    cascade.meta["pool_false_alarm"] = float(pool_alive.mean())
    cascade.meta["hit_rate"] = float(pos_alive.mean())
    return cascade


def _stage_sums(table: FeatureTable, stage: Stage, windows: np.ndarray) -> np.ndarray:
    """One stage's sums on windows, computing only the features its stumps use."""
    used = sorted({s.feature for s in stage.stumps})
    sub = FeatureTable([table.features[i] for i in used], table.width, table.height)
    return stage.sums(sub.values(windows), {f: i for i, f in enumerate(used)})
