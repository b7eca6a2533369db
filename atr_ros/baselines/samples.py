"""Training samples for the Haar cascade, cut from simulated frames (thesis section 4.1).

OpenCV's `createsamples` made positives by pasting one object image, arbitrarily rotated and
with varied contrast, on backgrounds. Here the simulator has rendered the 3-D models into real
scenes already, so a positive is a square crop centred on a ground-truth target's footprint
pixel, `MARGIN` times its expected size (longer side * f / depth), rotated by a random angle,
contrast-varied and sometimes mirrored, resized to the cascade's window. Negatives are squares
of the same range of sizes at random places at least one crop away from every target (visible
or not), from frames with or without targets.
"""
from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass

import cv2
import numpy as np

from atr_ros.core.models import TargetModel

#: crop side = MARGIN * the target's expected size (its longer side in pixels)
MARGIN = 1.25
#: targets smaller than this (pixels, longer side) are not used as positives
MIN_TARGET_PX = 6.0


def expected_size_px(model: TargetModel, camera, pose, point) -> float:
    """The target's longer side in pixels at a world point (f / depth, pinhole)."""
    depth = float(pose.world_to_camera(np.asarray(point, float).reshape(1, 3))[0, 2])
    if not depth > 0:
        return float("nan")
    return model.longer_side * 0.5 * (camera.fx + camera.fy) / depth


def crop(image: np.ndarray, u: float, v: float, side: float, window: int, angle_deg: float = 0.0,
         flip: bool = False) -> np.ndarray:
    """The `side` x `side` square centred on pixel (u, v), turned by `angle_deg`, as a uint8
    `window` x `window` image (borders reflected)."""
    scale = window / side
    M = cv2.getRotationMatrix2D((float(u), float(v)), float(angle_deg), scale)
    M[:, 2] += (window - 1) / 2.0 - np.array([u, v])
    out = cv2.warpAffine(image, M, (window, window), flags=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REFLECT)
    return out[:, ::-1].copy() if flip else out


@dataclass
class SampleSet:
    """Positives per class name and a pool of negatives, all uint8 (N, window, window)."""

    window: int
    positives: dict
    negatives: np.ndarray
    sizes: dict            # class name -> list of expected sizes (px) seen
    backgrounds: list      # (uint8 image, [(u, v, side, class_id) of its targets]) for hard-negative mining


class SampleCollector:
    """Collects samples frame by frame (`add(frame, image)`), then `result()`."""

    def __init__(self, models: list[TargetModel], window: int = 20, augment: int = 8,
                 negatives_per_frame: int = 60, min_visible: float = 0.9, seed: int = 0,
                 keep_backgrounds: int = 400):
        if window < 8:
            raise ValueError(f"window must be at least 8 pixels, got {window}")
        self.models, self.window, self.augment = models, int(window), int(augment)
        self.neg_per_frame, self.min_visible = int(negatives_per_frame), float(min_visible)
        self.rng = np.random.default_rng(seed)
        self.pos: dict[str, list[np.ndarray]] = {m.name: [] for m in models}
        self.sizes: dict[str, list[float]] = {m.name: [] for m in models}
        self.neg: list[np.ndarray] = []
        #: (image, targets (u, v, side, class_id)) of up to `keep_backgrounds` frames, for mining hard negatives
        self.backgrounds: list[tuple[np.ndarray, list]] = []
        self.keep_backgrounds, self._seen_backgrounds = int(keep_backgrounds), 0

    def add(self, truth: np.ndarray, camera, pose, image: np.ndarray) -> None:
        """One frame: `image` uint8 H x W, `truth` GROUND_TRUTH_DTYPE, its camera and pose."""
        if image.dtype != np.uint8 or image.ndim != 2:
            raise ValueError(f"training images must be mono8 (uint8 H x W), got {image.dtype} {image.shape}")
        if camera is None or pose is None:
            return
        H, W = image.shape
        blocked = []                                   # (u, v, side, class_id) no negative may touch
        for row in truth:
            cid = int(row["class_id"])
            if not 0 <= cid < len(self.models) or not np.isfinite(row["u"]):
                continue
            m = self.models[cid]
            s = expected_size_px(m, camera, pose, (row["x"], row["y"], row["z"]))
            if not np.isfinite(s):
                continue
            side = MARGIN * s
            blocked.append((float(row["u"]), float(row["v"]), side, cid))
            inside = side / 2 <= row["u"] <= W - 1 - side / 2 and side / 2 <= row["v"] <= H - 1 - side / 2
            if row["visible"] < self.min_visible or s < MIN_TARGET_PX or not inside:
                continue
            self.sizes[m.name].append(s)
            for k in range(self.augment):
                angle = 0.0 if k == 0 else float(self.rng.uniform(0, 360))
                w = crop(image, row["u"], row["v"], side, self.window, angle, flip=bool(self.rng.integers(2)))
                if k:
                    gain, offset = self.rng.uniform(0.7, 1.3), self.rng.uniform(-20, 20)
                    w = np.clip(w.astype(np.float32) * gain + offset, 0, 255).astype(np.uint8)
                self.pos[m.name].append(w)
        self.add_background(image, blocked)

    def add_background(self, image: np.ndarray, blocked=()) -> None:
        """Negative windows from `image`, none closer to a blocked (u, v, side, class_id) target
        than a crop."""
        self._keep_background(image, list(blocked))
        H, W = image.shape
        seen = [s for v in self.sizes.values() for s in v]
        lo, hi = (min(seen), max(seen)) if seen else (self.window, 3 * self.window)
        lo, hi = MARGIN * max(lo, MIN_TARGET_PX) * 0.8, MARGIN * hi * 1.25
        taken = 0
        for _ in range(self.neg_per_frame * 3):
            if taken >= self.neg_per_frame:
                break
            side = float(np.exp(self.rng.uniform(math.log(lo), math.log(max(hi, lo * 1.01)))))
            if side >= min(H, W):
                continue
            u = float(self.rng.uniform(side / 2, W - 1 - side / 2))
            v = float(self.rng.uniform(side / 2, H - 1 - side / 2))
            if any(math.hypot(u - bu, v - bv) < (side + bs) / 2 for bu, bv, bs, _ in blocked):
                continue
            self.neg.append(crop(image, u, v, side, self.window))
            taken += 1

    def _keep_background(self, image, blocked) -> None:
        """Reservoir sampling: every frame has the same chance to be kept."""
        self._seen_backgrounds += 1
        if len(self.backgrounds) < self.keep_backgrounds:
            self.backgrounds.append((image, blocked))
        else:
            j = int(self.rng.integers(self._seen_backgrounds))
            if j < self.keep_backgrounds:
                self.backgrounds[j] = (image, blocked)

    def result(self) -> SampleSet:
        shape = (0, self.window, self.window)
        pos = {k: (np.stack(v) if v else np.zeros(shape, np.uint8)) for k, v in self.pos.items()}
        neg = np.stack(self.neg) if self.neg else np.zeros(shape, np.uint8)
        return SampleSet(self.window, pos, neg, {k: list(v) for k, v in self.sizes.items()},
                         list(self.backgrounds))


class BackgroundMiner:
    """Hard negatives for the next stage (`train_cascade(miner=...)`): the windows the cascade
    trained so far accepts in background images, found by OpenCV's own detector
    (detectMultiScale, no grouping) at the training crop sizes, away from the targets of class
    `class_id` (every target when None; another class's target is a negative for this class),
    cut and resized to the window. `last_rate` is how many windows per image it accepted."""

    def __init__(self, backgrounds: list, window: int, side_range: tuple[float, float],
                 max_per_image: int = 40, seed: int = 0, class_id: int | None = None):
        self.backgrounds, self.window = backgrounds, int(window)
        self.lo = max(int(window), int(side_range[0]))
        self.hi = max(self.lo, int(math.ceil(side_range[1])))
        self.max_per_image = int(max_per_image)
        self.rng = np.random.default_rng(seed)
        self.class_id = class_id
        self.last_rate = float("nan")

    def _accepted(self, clf, image, blocked) -> np.ndarray:
        """Rectangles (x, y, w, h) the classifier accepts in `image`, none overlapping a
        blocked target of this class."""
        rects = clf.detectMultiScale(image, scaleFactor=1.1, minNeighbors=0,
                                     minSize=(self.lo, self.lo), maxSize=(self.hi, self.hi))
        rects = np.asarray(rects, dtype=int).reshape(-1, 4)
        own = np.array([b[:3] for b in blocked if self.class_id is None or b[3] == self.class_id],
                       float).reshape(-1, 3)
        if not len(rects) or not len(own):
            return rects
        cu, cv = rects[:, 0] + rects[:, 2] / 2.0, rects[:, 1] + rects[:, 3] / 2.0
        d = np.hypot(cu[:, None] - own[None, :, 0], cv[:, None] - own[None, :, 1])
        return rects[~np.any(d < (rects[:, 2:3] + own[None, :, 2]) / 2.0, axis=1)]

    @staticmethod
    def _classifier(cascade):
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "stage.xml")
            cascade.to_xml(path)
            return cv2.CascadeClassifier(path)

    def rate(self, cascade) -> float:
        """Windows per background image the cascade accepts away from the class's targets, over
        every background image."""
        clf = self._classifier(cascade)
        counts = [len(self._accepted(clf, img, blocked)) for img, blocked in self.backgrounds
                  if min(img.shape) > self.lo]
        return float(np.mean(counts)) if counts else float("nan")

    def __call__(self, cascade, n: int) -> np.ndarray:
        clf = self._classifier(cascade)
        out, accepted, images = [], 0, 0
        for i in self.rng.permutation(len(self.backgrounds)):
            image, blocked = self.backgrounds[i]
            if min(image.shape) <= self.lo:
                continue
            images += 1
            keep = self._accepted(clf, image, blocked)
            accepted += len(keep)
            for j in self.rng.permutation(len(keep))[: self.max_per_image]:
                x, y, w, h = keep[j]
                out.append(cv2.resize(image[y:y + h, x:x + w], (self.window, self.window),
                                      interpolation=cv2.INTER_AREA))
            if len(out) >= n:
                break
        self.last_rate = accepted / images if images else float("nan")
        shape = (0, self.window, self.window)
        return np.stack(out[:n]) if out else np.zeros(shape, np.uint8)
