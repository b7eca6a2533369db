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
#: targets smaller than this (pixels, longer side) are not used as positives; nor are those whose
#: crop is smaller than the cascade's window (it never scans a window that small)
MIN_TARGET_PX = 6.0
#: a window may be a target's only if its side is within this factor of the crop side expected
#: at its pixel (the cascade's runner and the miner apply the same rule)
SIZE_TOLERANCE = 1.4
#: pixels between the points of a frame's ground-scale grid
SCALE_GRID_PX = 16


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


class GroundScale:
    """f / depth of the ground point each pixel sees, on a coarse grid (NaN where a pixel sees no
    ground): a target's expected size there is its longer side times that (`expected_size_px`)."""

    def __init__(self, camera, pose, ground_height: float = 0.0, step: int = SCALE_GRID_PX):
        from atr_ros.core.camera import ground_points
        self.step = int(step)
        us = np.arange(0, camera.width + self.step, self.step, dtype=float)
        vs = np.arange(0, camera.height + self.step, self.step, dtype=float)
        uu, vv = np.meshgrid(us, vs)
        pts, ok = ground_points(camera, pose, np.stack([uu.ravel(), vv.ravel()], axis=1), ground_height)
        depth = np.full(len(ok), np.nan)
        depth[ok] = pose.world_to_camera(pts[ok])[:, 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            scale = 0.5 * (camera.fx + camera.fy) / depth
        self.grid = np.where(np.isfinite(scale) & (scale > 0), scale, np.nan).reshape(uu.shape)

    def at(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """f / depth at pixels (u, v), bilinear on the grid (NaN next to a pixel without ground)."""
        from scipy.ndimage import map_coordinates
        return map_coordinates(self.grid, [np.asarray(v, float) / self.step, np.asarray(u, float) / self.step],
                               order=1, mode="nearest")


@dataclass
class SampleSet:
    """Positives per class name and a pool of negatives, all uint8 (N, window, window)."""

    window: int
    positives: dict
    negatives: np.ndarray
    sizes: dict            # class name -> list of expected sizes (px) seen
    backgrounds: list      # (uint8 image, [(u, v, side, class_id) of its targets], GroundScale or None)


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
        #: (image, targets (u, v, side, class_id), GroundScale) of up to `keep_backgrounds` frames,
        #: for mining hard negatives
        self.backgrounds: list[tuple] = []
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
            if row["visible"] < self.min_visible or s < max(MIN_TARGET_PX, self.window / MARGIN) or not inside:
                continue
            self.sizes[m.name].append(s)
            for k in range(self.augment):
                angle = 0.0 if k == 0 else float(self.rng.uniform(0, 360))
                w = crop(image, row["u"], row["v"], side, self.window, angle, flip=bool(self.rng.integers(2)))
                if k:
                    gain, offset = self.rng.uniform(0.7, 1.3), self.rng.uniform(-20, 20)
                    w = np.clip(w.astype(np.float32) * gain + offset, 0, 255).astype(np.uint8)
                self.pos[m.name].append(w)
        self.add_background(image, blocked, GroundScale(camera, pose))

    def add_background(self, image: np.ndarray, blocked=(), scale: GroundScale | None = None) -> None:
        """Negative windows from `image`, none closer to a blocked (u, v, side, class_id) target
        than a crop; `scale` (the frame's geometry) lets the miner keep to plausible sizes."""
        self._keep_background(image, list(blocked), scale)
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

    def _keep_background(self, image, blocked, scale) -> None:
        """Reservoir sampling: every frame has the same chance to be kept."""
        self._seen_backgrounds += 1
        if len(self.backgrounds) < self.keep_backgrounds:
            self.backgrounds.append((image, blocked, scale))
        else:
            j = int(self.rng.integers(self._seen_backgrounds))
            if j < self.keep_backgrounds:
                self.backgrounds[j] = (image, blocked, scale)

    def result(self) -> SampleSet:
        shape = (0, self.window, self.window)
        pos = {k: (np.stack(v) if v else np.zeros(shape, np.uint8)) for k, v in self.pos.items()}
        neg = np.stack(self.neg) if self.neg else np.zeros(shape, np.uint8)
        return SampleSet(self.window, pos, neg, {k: list(v) for k, v in self.sizes.items()},
                         list(self.backgrounds))


class BackgroundMiner:
    """Hard negatives for the next stage (`train_cascade(miner=...)`): the windows the cascade
    trained so far accepts in background images, found by OpenCV's own detector
    (detectMultiScale3, no grouping) at the training crop sizes, away from the targets of class
    `class_id` (every target when None; another class's target is a negative for this class),
    cut and resized to the window: per image at most `max_per_image`, half of them the peaks the
    runner would keep (one per cluster of accepted windows, best last-stage sum first), half drawn
    from all accepted windows, so the negatives come from many frames. With the class's `longer_side` (metres) a window counts only
    where its side is within SIZE_TOLERANCE of the crop side expected at its pixel (the frame's
    GroundScale), as the cascade's runner requires. `last_rate` is how many distinct windows per
    image it accepted: accepted windows clustered as the runner picks its peaks (by last-stage
    sum, one per window side), i.e. the false alarms per frame the cascade would declare there."""

    def __init__(self, backgrounds: list, window: int, side_range: tuple[float, float],
                 max_per_image: int = 10, seed: int = 0, class_id: int | None = None,
                 longer_side: float | None = None):
        self.backgrounds, self.window = backgrounds, int(window)
        self.lo = max(int(window), int(side_range[0]))
        self.hi = max(self.lo, int(math.ceil(side_range[1])))
        self.max_per_image = int(max_per_image)
        self.rng = np.random.default_rng(seed)
        self.class_id = class_id
        self.longer_side = longer_side
        self.last_rate = float("nan")

    def _accepted(self, clf, image, blocked, scale=None, ranked: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Rectangles (x, y, w, h) the classifier accepts in `image` and their last-stage sums
        (zeros unless `ranked`): none overlapping a blocked target of this class, and (with a
        GroundScale and the class's size) only those of a plausible size where they are."""
        args = dict(scaleFactor=1.1, minNeighbors=0, minSize=(self.lo, self.lo), maxSize=(self.hi, self.hi))
        if ranked:
            rects, _, weights = clf.detectMultiScale3(image, outputRejectLevels=True, **args)
            weights = np.asarray(weights, float).reshape(-1)
        else:
            rects = clf.detectMultiScale(image, **args)
        rects = np.asarray(rects, dtype=int).reshape(-1, 4)
        if not ranked:
            weights = np.zeros(len(rects))
        if not len(rects):
            return rects, weights
        # OpenCV's worker threads report windows in any order; tied sums then pick other peaks
        order = np.lexsort((rects[:, 3], rects[:, 2], rects[:, 0], rects[:, 1]))
        rects, weights = rects[order], weights[order]
        cu, cv = rects[:, 0] + (rects[:, 2] - 1) / 2.0, rects[:, 1] + (rects[:, 3] - 1) / 2.0
        keep = np.ones(len(rects), bool)
        if scale is not None and self.longer_side is not None:
            want = MARGIN * self.longer_side * scale.at(cu, cv)
            with np.errstate(invalid="ignore"):
                ratio = rects[:, 2] / want
            keep &= (ratio >= 1 / SIZE_TOLERANCE) & (ratio <= SIZE_TOLERANCE)
        own = np.array([b[:3] for b in blocked if self.class_id is None or b[3] == self.class_id],
                       float).reshape(-1, 3)
        if len(own):
            d = np.hypot(cu[:, None] - own[None, :, 0], cv[:, None] - own[None, :, 1])
            keep &= ~np.any(d < (rects[:, 2:3] + own[None, :, 2]) / 2.0, axis=1)
        return rects[keep], weights[keep]

    @staticmethod
    def peaks(rects: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """Indices of the peaks the cascade's runner would keep of these windows, best first
        (`cluster_maxima` by last-stage sum, one per window side)."""
        from atr_ros.core.detect import cluster_maxima
        if not len(rects):
            return np.zeros(0, np.int64)
        u, v = rects[:, 0] + (rects[:, 2] - 1) / 2.0, rects[:, 1] + (rects[:, 3] - 1) / 2.0
        return cluster_maxima(v, u, weights, rects[:, 2].astype(float))

    @staticmethod
    def _ranked(cascade) -> bool:
        """OpenCV's detectMultiScale3 reports every window of a one-stage cascade, accepted or
        not; its sums rank the accepted windows of longer cascades only."""
        return len(cascade.stages) > 1

    @staticmethod
    def _classifier(cascade):
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "stage.xml")
            cascade.to_xml(path)
            return cv2.CascadeClassifier(path)

    def rate(self, cascade) -> float:
        """Distinct windows per background image the cascade accepts away from the class's
        targets, over every background image."""
        clf = self._classifier(cascade)
        counts = [len(self.peaks(*self._accepted(clf, img, blocked, scale, self._ranked(cascade))))
                  for img, blocked, scale in self.backgrounds if min(img.shape) > self.lo]
        return float(np.mean(counts)) if counts else float("nan")

    def __call__(self, cascade, n: int) -> np.ndarray:
        clf = self._classifier(cascade)
        out, accepted, images = [], 0, 0
        for i in self.rng.permutation(len(self.backgrounds)):
            image, blocked, scale = self.backgrounds[i]
            if min(image.shape) <= self.lo:
                continue
            images += 1
            keep, weights = self._accepted(clf, image, blocked, scale, self._ranked(cascade))
            peaks = self.peaks(keep, weights)
            accepted += len(peaks)
            # half the hardest distinct windows, half drawn from all accepted ones: a cluster of
            # accepted windows stays a false alarm until its neighbours are rejected too
            half = self.max_per_image // 2
            rest = np.setdiff1d(np.arange(len(keep)), peaks[:half])
            pick = np.concatenate([peaks[:half], self.rng.permutation(rest)[: self.max_per_image - min(half, len(peaks))]])
            for j in pick.astype(int):
                x, y, w, h = keep[j]
                out.append(cv2.resize(image[y:y + h, x:x + w], (self.window, self.window),
                                      interpolation=cv2.INTER_AREA))
            if len(out) >= n:
                break
        self.last_rate = accepted / images if images else float("nan")
        shape = (0, self.window, self.window)
        return np.stack(out[:n]) if out else np.zeros(shape, np.uint8)
