"""The ground plane's reflectance: procedural grass/soil/asphalt textures and runways.

Evaluated per pixel at the world point the pixel's ray meets the ground (`ground_points`), so
texture and stripes are in correct perspective. Runway markings follow the usual layout
(edge lines, a dashed centreline, threshold "piano keys"): bright stripes on dark asphalt,
the thesis' classic distractor (section 3.1.2, Fig. 3.7).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

from atr_ros.sim import materials as mat
from atr_ros.sim.noise import fractal_noise
from atr_ros.sim.photos import PhotoTexture, mean_level
from atr_ros.sim.scenario import GroundSpec, Layer, RunwaySpec
from atr_ros.sim.trajectory import bearing_vector

#: Width of the soft edge between grass and soil patches, in units of the patch noise's std.
PATCH_EDGE = 0.25


@dataclass(frozen=True)
class RunwayFrame:
    """A runway's local axes: a = along the runway from its centre, c = across it."""

    spec: RunwaySpec

    def local(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ax, ay = bearing_vector(self.spec.heading_deg)
        dx, dy = x - self.spec.center[0], y - self.spec.center[1]
        return dx * ax + dy * ay, dx * ay - dy * ax

    def distance_outside(self, x: float, y: float) -> float:
        """Distance from a point to the runway rectangle (0 inside)."""
        a, c = self.local(np.array([x]), np.array([y]))
        da = max(abs(float(a[0])) - self.spec.length / 2, 0.0)
        dc = max(abs(float(c[0])) - self.spec.width / 2, 0.0)
        return math.hypot(da, dc)

    def stripes(self, a: np.ndarray, c: np.ndarray) -> np.ndarray:
        """Boolean mask of the painted markings at local coordinates (a, c) inside the runway."""
        L, W = self.spec.length, self.spec.width
        half_l, half_w = L / 2, W / 2
        edge_w = min(0.9, W * 0.03)
        edge_in = half_w - 0.6 - edge_w
        marks = (np.abs(c) >= edge_in) & (np.abs(c) <= half_w - 0.6)
        # Threshold bars at both ends: keys (1.8 m by default) with equal gaps across the runway.
        kw = self.spec.key_width
        key_len = min(30.0, 0.15 * L)
        key_start = half_l - 6.0 - key_len
        key_band = (np.abs(a) >= key_start) & (np.abs(a) <= half_l - 6.0) & (np.abs(c) <= half_w - 3.0)
        marks |= key_band & (np.mod(c + half_w - 3.0, 2 * kw) < kw)
        # Dashed centreline between the thresholds: 30 m dashes, 20 m gaps (shorter on short runways).
        period = min(50.0, L / 4)
        dash = 0.6 * period
        centre = (np.abs(c) <= 0.45) & (np.abs(a) < key_start - 6.0) & (np.mod(a + half_l, period) < dash)
        return marks | centre


class Ground:
    """Reflectance (and RGB tint) of the ground plane at world points."""

    def __init__(self, spec: GroundSpec, runways: list[RunwaySpec], seed: int):
        self.spec = spec
        self.runways = [RunwayFrame(r) for r in runways]
        self.seed = int(seed)
        if spec.patches is not None and 0.0 < spec.coverage < 1.0:
            # The patch noise is about unit-normal: cover `coverage` of the ground.
            self.patch_threshold = NormalDist().inv_cdf(1.0 - spec.coverage)
        else:
            self.patch_threshold = None
        self.photo = None
        if spec.photo is not None:
            p = spec.photo
            self.photo = PhotoTexture(p.image, p.metres_per_pixel, p.rotation_deg)
            self.photo_mean = np.float32(mean_level(p.image))
            self.photo_albedo = np.float32(self.photo_mean if p.albedo is None else p.albedo)

    @property
    def mean_albedo(self) -> float:
        """The base material's mean reflectance (what the appearance's contrast is relative to)."""
        return float(self.photo_albedo) if self.photo is not None else self.spec.base.albedo

    @property
    def has_markings(self) -> bool:
        return any(r.spec.stripes for r in self.runways)

    def _layer(self, layer: Layer, x, y, footprint, seed):
        if layer.variation <= 0:
            return np.full(x.shape, layer.albedo, np.float32)
        # gain 0.6 (not 0.5): a little more fine grain, as grass and gravel have.
        n = fractal_noise(x, y, layer.scale_m, seed, octaves=5, gain=0.6, footprint=footprint)
        return np.float32(layer.albedo) + np.float32(layer.variation) * n

    def shade(self, x: np.ndarray, y: np.ndarray, footprint, with_tint: bool = False,
              markings: bool = True):
        """Albedo (N,) float32 in [0, 1] at world points (x, y), and an (N, 3) tint or None.

        `footprint` (metres per pixel, scalar or per point) filters texture finer than a pixel.
        With markings=False the runway stripes are left out (the renderer paints them at full
        resolution with `markings`, over a texture it evaluates at half resolution).
        """
        spec = self.spec
        if self.photo is not None:
            grey = self.photo.sample(x, y, footprint)
            albedo = self.photo_albedo + np.float32(spec.photo.contrast) * (grey - self.photo_mean)
        else:
            albedo = self._layer(spec.base, x, y, footprint, self.seed * 16 + 1)
        tint = None
        if with_tint:
            tint = np.empty(x.shape + (3,), np.float32)
            tint[:] = mat.PHOTO_TINT if self.photo is not None else mat.MATERIALS[spec.base.material].tint
        if spec.patches is not None and spec.coverage > 0:
            if spec.coverage >= 1.0:
                weight = np.ones(x.shape, np.float32)
            else:
                n = fractal_noise(x, y, spec.patch_scale_m, self.seed * 16 + 2, octaves=3,
                                  footprint=footprint)
                weight = np.clip((n - self.patch_threshold) / PATCH_EDGE + 0.5, 0.0, 1.0)
            patch = self._layer(spec.patches, x, y, footprint, self.seed * 16 + 3)
            albedo += weight * (patch - albedo)
            if with_tint:
                tint += weight[..., None] * (np.asarray(mat.MATERIALS[spec.patches.material].tint,
                                                        np.float32) - tint)
        asphalt = mat.MATERIALS["asphalt"]
        for k, rw in enumerate(self.runways):
            a, c = rw.local(x, y)
            inside = (np.abs(a) <= rw.spec.length / 2) & (np.abs(c) <= rw.spec.width / 2)
            if not inside.any():
                continue
            fp = footprint[inside] if np.ndim(footprint) else footprint
            albedo[inside] = np.float32(rw.spec.albedo) + np.float32(asphalt.variation) * fractal_noise(
                x[inside], y[inside], asphalt.scale_m, self.seed * 16 + 4 + k, octaves=3, footprint=fp)
            if with_tint:
                tint[inside] = asphalt.tint
        if markings:
            marks, value = self.markings(x, y)
            albedo[marks] = value[marks]
            if with_tint:
                tint[marks] = mat.STRIPE_TINT
        np.clip(albedo, 0.0, 1.0, out=albedo)
        return albedo, tint

    def markings(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mask of the painted runway markings at world points, and their albedo there."""
        marks = np.zeros(x.shape, bool)
        value = np.zeros(x.shape, np.float32)
        for rw in self.runways:
            if not rw.spec.stripes:
                continue
            a, c = rw.local(x, y)
            inside = (np.abs(a) <= rw.spec.length / 2) & (np.abs(c) <= rw.spec.width / 2)
            if not inside.any():
                continue
            m = np.zeros(x.shape, bool)
            m[inside] = rw.stripes(a[inside], c[inside])
            marks |= m
            value[m] = rw.spec.stripe_albedo
        return marks, value

    def distance_to_runways(self, x: float, y: float) -> float:
        if not self.runways:
            return math.inf
        return min(r.distance_outside(x, y) for r in self.runways)
