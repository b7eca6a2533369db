"""The camera's sensor: exposure gain, vignetting, optics blur, read noise, the response curve
(gamma) and 8-bit quantisation."""
from __future__ import annotations

import cv2
import numpy as np

from atr_ros.sim.scenario import SensorSpec


def expose(radiance: np.ndarray, tint: np.ndarray | None, spec: SensorSpec,
           rng: np.random.Generator) -> np.ndarray:
    """uint8 image (H x W for mono8, H x W x 3 for rgb8) of a radiance image in [0, 1].

    Vignetting and blur come before noise (the optics darken the corners and smear the scene,
    the sensor adds noise per pixel), the response curve x ** gamma after it; values are clipped
    to [0, 1] and rounded to the nearest grey level.
    """
    img = radiance.astype(np.float32) * np.float32(spec.gain)
    if spec.vignetting > 0:
        img = img * vignette(img.shape[0], img.shape[1], spec.vignetting)
    if spec.encoding == "rgb8":
        if tint is None:
            tint = np.ones(radiance.shape + (3,), np.float32)
        img = img[..., None] * tint
    if spec.blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), sigmaX=spec.blur_sigma_px, sigmaY=spec.blur_sigma_px,
                               borderType=cv2.BORDER_REFLECT)
    if spec.noise_std > 0:
        img = img + rng.standard_normal(img.shape, dtype=np.float32) * np.float32(spec.noise_std)
    if spec.gamma != 1.0:
        img = np.clip(img, 0.0, 1.0) ** np.float32(spec.gamma)
    return np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)


def vignette(height: int, width: int, strength: float) -> np.ndarray:
    """Relative exposure (H x W float32): 1 at the image centre, 1 - strength at the corners,
    quadratic in the distance from the centre."""
    r2 = ((np.arange(width, dtype=np.float32) - (width - 1) / 2.0) ** 2)[None, :] + \
         ((np.arange(height, dtype=np.float32) - (height - 1) / 2.0) ** 2)[:, None]
    corner = ((width - 1) / 2.0) ** 2 + ((height - 1) / 2.0) ** 2
    return (1.0 - np.float32(strength) * r2 / np.float32(max(corner, 1e-9))).astype(np.float32)
