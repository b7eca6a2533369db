"""The camera's sensor: exposure gain, optics blur, read noise and 8-bit quantisation."""
from __future__ import annotations

import cv2
import numpy as np

from atr_ros.sim.scenario import SensorSpec


def expose(radiance: np.ndarray, tint: np.ndarray | None, spec: SensorSpec,
           rng: np.random.Generator) -> np.ndarray:
    """uint8 image (H x W for mono8, H x W x 3 for rgb8) of a radiance image in [0, 1].

    Blur comes before noise (the optics smear the scene, the sensor adds noise per pixel);
    values are clipped to [0, 1] and rounded to the nearest grey level.
    """
    img = radiance.astype(np.float32) * np.float32(spec.gain)
    if spec.encoding == "rgb8":
        if tint is None:
            tint = np.ones(radiance.shape + (3,), np.float32)
        img = img[..., None] * tint
    if spec.blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), sigmaX=spec.blur_sigma_px, sigmaY=spec.blur_sigma_px,
                               borderType=cv2.BORDER_REFLECT)
    if spec.noise_std > 0:
        img = img + rng.standard_normal(img.shape, dtype=np.float32) * np.float32(spec.noise_std)
    return np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)
