"""Two correlation detectors to compare the dual statistic with, on the same frames, with the same
search tiles (range bands cut by view direction) and the same TemplateBank templates (with the
pipeline's surround margin) as the detector pipeline:

* ``single``: the thesis' first attempt, the single decision statistic
  S(X, T(Omega)) = C(X-hat, T-hat(Omega)) (section 2.2.2, Figs. 3.1-3.2), computed by the core's
  `operators.decision_statistic` and normalised to s = (S / JK + 1) / 2 in [0, 1]
  (S ranges over [-JK, +JK]);
* ``matchtemplate``: what a user would write first, OpenCV's `matchTemplate` with
  TM_CCOEFF_NORMED (the windowed correlation coefficient of image and 0/1 silhouette, in [-1, 1]).

Both pick peaks as the thesis' detector does (section 3.1.2): per class, the best template at
every window centre, then local maxima visited by decreasing value, each kept unless a kept one
lies closer than the pipeline's cluster distance cluster_factor * (J + K) (the core's
`cluster_maxima`; the thesis: J + K), and classes compete where their peaks
overlap as in the detector (`detect.compete`: of two classes' peaks closer than half the smaller
J + K, the better one stays). The best `per_class` peaks per tile and class are kept, so a sweep
over their score reaches far past one false alarm per frame.
Polarity follows the detector's params (dark targets: the inverted image; both: the larger).
"""
from __future__ import annotations


import cv2
import numpy as np
from scipy.ndimage import maximum_filter

from atr_ros.core.bands import search_tiles
from atr_ros.core.camera import CameraPose, PinholeCamera
from atr_ros.core.detect import cluster_maxima, compete
from atr_ros.core.operators import decision_statistic, window_centre
from atr_ros.core.pipeline import DetectorPipeline, search_by_tiles, with_surround
from atr_ros.core.types import CANDIDATE_DTYPE

METHODS = ("single", "matchtemplate")


def single_statistic(X: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """s = (S(X, T) / JK + 1) / 2 at every window centre, S = C(X-hat, T-hat) (mean-padded)."""
    J, K = mask.shape
    return (decision_statistic(X, mask.astype(np.float32)) / (J * K) + 1.0) * 0.5


def match_template(X: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """cv2.matchTemplate TM_CCOEFF_NORMED placed at window centres (the thesis' (i, q) for a J x K
    window); centres whose window leaves the image get -inf (OpenCV computes no value there)."""
    J, K = mask.shape
    out = np.full(X.shape, -np.inf, dtype=np.float32)
    r = cv2.matchTemplate(X.astype(np.float32), mask.astype(np.float32), cv2.TM_CCOEFF_NORMED)
    cj, ck = window_centre(J, K)
    out[cj:cj + r.shape[0], ck:ck + r.shape[1]] = np.nan_to_num(r, nan=-np.inf)
    return out


class CorrelationBaseline:
    """A frame in, DETECTION_DTYPE records out (best score first), like DetectorPipeline.process."""

    def __init__(self, pipeline: DetectorPipeline, method: str, per_class: int = 30):
        if method not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
        self.pipeline, self.method, self.per_class = pipeline, method, int(per_class)
        self.statistic = single_statistic if method == "single" else match_template

    def _value(self, X: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """The statistic for the configured polarity (S and r are odd in the image: S(1 - X) = -S(X))."""
        if mask.min() == mask.max():
            return np.full(X.shape, -np.inf, np.float32)     # no outside pixel: no contrast to measure
        pol = self.pipeline.params.polarity
        v = self.statistic(X if pol != "dark" else 1.0 - X, mask)
        if pol == "both":
            v = np.maximum(v, self.statistic(1.0 - X, mask))
        return v

    def classes(self, camera: PinholeCamera, pose: CameraPose, tile) -> list:
        """The templates the pipeline searches this tile with (bank + surround margin)."""
        margin = self.pipeline.params.template_margin
        return [c.with_templates([with_surround(t, margin) for t in c.templates])
                for c in self.pipeline.bank.for_view(camera, pose, tile.ground_point)]

    def process(self, gray: np.ndarray, camera: PinholeCamera, pose: CameraPose) -> np.ndarray:
        p = self.pipeline.params
        tiles = search_tiles(camera, pose, p.ground_height, p.max_range, p.band_tolerance,
                             p.view_tolerance_deg, p.min_band_rows, p.min_tile_px)
        # the pipeline's tile loop and clustering radius, cluster_factor * (J + K), within and
        # across tiles; the templates already carry the surround (margin 0 here)
        cands, gate, _, _ = search_by_tiles(gray, tiles, lambda tile: self.classes(camera, pose, tile),
                                            self._peaks, 0.0, p.cluster_factor)
        keep = compete(cands, gate, p.detector_config().class_overlap)
        # no thresholds of their own: nothing is declared
        return DetectorPipeline.register(cands[keep], camera, pose, p.ground_height)

    def _peaks(self, crop: np.ndarray, classes: list) -> np.ndarray:
        """Per class, the best `per_class` peaks of the statistic in the crop (candidate records
        in its pixels, the pipeline's clustering)."""
        out = []
        for c in classes:
            best = np.full(crop.shape, -np.inf, np.float32)
            arg = np.zeros(crop.shape, np.int32)
            for k, t in enumerate(c.templates):
                v = self._value(crop, t.mask)
                better = v > best
                best[better], arg[better] = v[better], k
            peak = (best == maximum_filter(best, size=3, mode="nearest")) & np.isfinite(best)
            rows, cols = np.nonzero(peak)
            if len(rows) == 0:
                continue
            vals = best[rows, cols]
            top_n = np.argsort(-vals, kind="stable")[: 50 * self.per_class]
            rows, cols, vals = rows[top_n], cols[top_n], vals[top_n]
            k = arg[rows, cols]
            off = np.array([c.templates[i].offset for i in k], dtype=float).reshape(-1, 2)
            size = np.array([sum(c.templates[i].mask.shape) for i in k], dtype=float)
            frow, fcol = rows + off[:, 0], cols + off[:, 1]
            kept = cluster_maxima(frow, fcol, vals, size * self.pipeline.params.cluster_factor,
                                  order_key=rows * crop.shape[1] + cols)[: self.per_class]
            rec = np.zeros(len(kept), CANDIDATE_DTYPE)
            rec["wrow"], rec["wcol"] = rows[kept], cols[kept]
            rec["row"], rec["col"] = frow[kept], fcol[kept]
            rec["class_id"] = c.class_id
            rec["template"] = k[kept]
            rec["azimuth"] = [c.templates[i].azimuth for i in k[kept]]
            rec["score"] = vals[kept]
            rec["z1"] = rec["z2"] = np.nan
            out.append(rec)
        return np.concatenate(out) if out else np.zeros(0, CANDIDATE_DTYPE)
