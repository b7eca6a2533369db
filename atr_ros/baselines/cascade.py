"""Running the trained Haar cascades (a model folder from `atr train-baseline`) over frames with
OpenCV's own `cv2.CascadeClassifier.detectMultiScale3`, as the thesis ran OpenCV's detector.

The model folder holds one OpenCV cascade XML per class and `model.json` (classes, window,
crop margin, training time, sizes). For the ROC sweep each cascade is loaded a second time with
its last stage opened (`HaarCascade.to_xml(sweep=True)`): every window that passes the other
stages is reported with the last stage's sum, and the score of a detection is that sum minus
the trained last-stage threshold, divided by the last stage's total vote (the sum of its stumps'
weights, so that the classes' scores are comparable where they compete): score >= 0 is exactly
the trained cascade's decision (declared). The scale search is limited to the sizes the frame's geometry allows for the class
(longer side * f / depth over the ground in view, times the crop margin), and each window's
size must agree with the size expected at its own pixel within `size_tolerance`. Windows are
taken raw (no OpenCV grouping: with the last stage open its neighbour counts would no longer be
the trained cascade's) and peaks picked as for the correlation detectors: by decreasing score,
each kept unless a kept one of its class lies closer than its window side (the core's
`cluster_maxima`), then classes compete where they overlap (`detect.compete`).
"""
from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass

import cv2
import numpy as np

from atr_ros.baselines.haar import HaarCascade
from atr_ros.baselines.samples import MARGIN, SIZE_TOLERANCE, expected_size_px
from atr_ros.core.camera import CameraPose, PinholeCamera, ground_points
from atr_ros.core.detect import DetectorConfig, cluster_maxima, compete
from atr_ros.core.models import TargetModel
from atr_ros.core.records import DETECTION_DTYPE, empty
from atr_ros.core.types import CANDIDATE_DTYPE

MODEL_FORMAT = "atr_ros-haar-cascade-1"
#: raw windows (best last-stage sums first) kept per class and frame before peak picking
MAX_WINDOWS = 5000


@dataclass
class ClassCascade:
    class_id: int
    name: str
    classifier: cv2.CascadeClassifier
    last_threshold: float       # trained threshold of the last stage
    offset: float               # what the sweep XML adds to the last stage's sums
    window: int
    vote: float                 # the last stage's total vote (sum of its stumps' |alpha|)


def load_model(model_dir: str, models: list[TargetModel]) -> tuple[list[ClassCascade], dict]:
    """The cascades of a model folder for the classes of `models` (matched by name) and its
    model.json. ValueError naming the folder and the problem."""
    meta_path = os.path.join(model_dir, "model.json")
    try:
        with open(meta_path) as f:
            meta = json.load(f)
    except FileNotFoundError:
        raise ValueError(f"{model_dir}: not a Haar baseline model folder (no model.json)") from None
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{meta_path}: cannot read: {e}") from None
    if not isinstance(meta, dict) or meta.get("format") != MODEL_FORMAT or not isinstance(meta.get("classes"), dict):
        raise ValueError(f"{meta_path}: not an {MODEL_FORMAT} model description")
    names = {m.name: i for i, m in enumerate(models)}
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, info in meta["classes"].items():
            if name not in names:
                continue
            xml = os.path.join(model_dir, str(info.get("xml", "")))
            cascade = HaarCascade.from_xml(xml)
            sweep = os.path.join(tmp, f"{name}.sweep.xml")
            offset = cascade.to_xml(sweep, sweep=True)
            clf = cv2.CascadeClassifier(sweep)
            if clf.empty():
                raise ValueError(f"{xml}: OpenCV cannot load this cascade")
            last = cascade.stages[-1]
            vote = sum(max(abs(st.left), abs(st.right)) for st in last.stumps) or 1.0
            out.append(ClassCascade(names[name], name, clf, last.threshold, offset, cascade.width, vote))
    if not out:
        raise ValueError(f"{model_dir}: the model has no cascade for any class of the targets file "
                         f"(model: {', '.join(meta['classes'])}; targets: {', '.join(names)})")
    return out, meta


class HaarBaseline:
    """Frames in, DETECTION_DTYPE records out (best score first); see the module docstring."""

    def __init__(self, model_dir: str, models: list[TargetModel], scale_factor: float = 1.1,
                 size_tolerance: float = SIZE_TOLERANCE, ground_height: float = 0.0,
                 class_overlap: float = DetectorConfig().class_overlap):
        self.models = models
        self.cascades, self.meta = load_model(model_dir, models)
        self.margin = float(self.meta.get("margin", MARGIN))
        self.scale_factor, self.class_overlap = float(scale_factor), float(class_overlap)
        self.size_tolerance, self.ground_height = float(size_tolerance), float(ground_height)

    def _size_range(self, model, camera, pose) -> tuple[float, float] | None:
        """Smallest and largest expected crop side (px) over the ground the image sees."""
        us = np.linspace(0, camera.width - 1, 9)
        vs = np.linspace(0, camera.height - 1, 9)
        uu, vv = np.meshgrid(us, vs)
        pts, ok = ground_points(camera, pose, np.stack([uu.ravel(), vv.ravel()], axis=1), self.ground_height)
        if not ok.any():
            return None
        sizes = np.array([expected_size_px(model, camera, pose, p) for p in pts[ok]])
        sizes = sizes[np.isfinite(sizes)]
        return (self.margin * sizes.min(), self.margin * sizes.max()) if sizes.size else None

    def process(self, image: np.ndarray, camera: PinholeCamera, pose: CameraPose) -> np.ndarray:
        """`image`: uint8 mono H x W (or float in [0, 1], converted)."""
        if image.dtype != np.uint8:
            image = np.clip(np.asarray(image, np.float32) * 255.0 + 0.5, 0, 255).astype(np.uint8)
        found = []
        for cc in self.cascades:
            model = self.models[cc.class_id]
            rng = self._size_range(model, camera, pose)
            if rng is None:
                continue
            lo = max(cc.window, int(rng[0] / self.size_tolerance))
            hi = int(np.ceil(rng[1] * self.size_tolerance))
            if hi < lo:
                continue
            rects, _, weights = cc.classifier.detectMultiScale3(
                image, scaleFactor=self.scale_factor, minNeighbors=0, minSize=(lo, lo), maxSize=(hi, hi),
                outputRejectLevels=True)
            if len(rects) == 0:
                continue
            rects = np.asarray(rects, float).reshape(-1, 4)
            score = (np.asarray(weights, float).ravel() - cc.offset - cc.last_threshold) / cc.vote
            best = np.argsort(-score, kind="stable")[:MAX_WINDOWS]
            rects, score = rects[best], score[best]
            u = rects[:, 0] + (rects[:, 2] - 1) / 2.0
            v = rects[:, 1] + (rects[:, 3] - 1) / 2.0
            pts, ok = ground_points(camera, pose, np.stack([u, v], axis=1), self.ground_height)
            want = np.array([self.margin * expected_size_px(model, camera, pose, p) if k else np.nan
                             for p, k in zip(pts, ok)])
            with np.errstate(invalid="ignore", divide="ignore"):
                ratio = rects[:, 2] / want
            fits = ok & (ratio >= 1 / self.size_tolerance) & (ratio <= self.size_tolerance)
            idx = np.flatnonzero(fits)              # the wrong size for a target standing there: dropped
            keep = idx[cluster_maxima(v[idx], u[idx], score[idx], rects[idx, 2])]
            for k in keep:
                found.append((pts[k], u[k], v[k], score[k], cc.class_id, rects[k, 2]))
        # classes compete where they overlap, as in the detector (a window's J + K: twice its side)
        peaks = np.zeros(len(found), CANDIDATE_DTYPE)
        for i, (_, u, v, s, cid, side) in enumerate(found):
            peaks[i]["row"], peaks[i]["col"], peaks[i]["score"] = v, u, s
            peaks[i]["class_id"], peaks[i]["declared"] = cid, int(s >= 0)
        keep = compete(peaks, np.array([2.0 * f[5] for f in found]), self.class_overlap)
        found = [f for f, k in zip(found, keep) if k]
        out = empty(DETECTION_DTYPE, len(found))
        for i, (p, u, v, s, cid, _) in enumerate(found):
            out[i]["x"], out[i]["y"], out[i]["z"] = p
            out[i]["u"], out[i]["v"], out[i]["score"] = u, v, s
            out[i]["class_id"], out[i]["declared"] = cid, int(s >= 0)
        return out[np.argsort(-out["score"], kind="stable")]
