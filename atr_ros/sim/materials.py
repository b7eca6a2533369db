"""Default surface materials: mean albedo, albedo spread, texture feature size and colour tint.

Albedos are grey-level reflectances in [0, 1]. The thesis' scenes are light targets on dark
ground (section 2.1), so the natural ground materials default dark and the paved ones light.
A tint is an RGB factor with unit luma (ITU-R BT.601), so colour never changes the mono image.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_LUMA = np.array([0.299, 0.587, 0.114])


def unit_luma(rgb) -> tuple[float, float, float]:
    """Scale an RGB colour so its BT.601 luma is 1 (black becomes neutral grey)."""
    c = np.asarray(rgb, float)
    y = float(c @ _LUMA)
    if y <= 1e-9:
        return (1.0, 1.0, 1.0)
    return tuple(float(v) for v in c / y)


@dataclass(frozen=True)
class Material:
    albedo: float       # mean reflectance
    variation: float    # standard deviation of the reflectance over the texture
    scale_m: float      # feature size of the coarsest texture octave, metres
    tint: tuple[float, float, float]


MATERIALS: dict[str, Material] = {
    "grass": Material(0.18, 0.045, 3.0, unit_luma((0.35, 0.55, 0.22))),
    "soil": Material(0.28, 0.05, 5.0, unit_luma((0.55, 0.42, 0.30))),
    "asphalt": Material(0.14, 0.025, 0.8, unit_luma((0.40, 0.40, 0.43))),
    "concrete": Material(0.55, 0.04, 2.0, unit_luma((0.62, 0.61, 0.58))),
    "sand": Material(0.62, 0.045, 4.0, unit_luma((0.80, 0.70, 0.50))),
}

#: Tints of the scene's objects (RGB mode only).
TREE_TINT = unit_luma((0.20, 0.38, 0.15))
TRUNK_TINT = unit_luma((0.40, 0.30, 0.22))
BUILDING_TINT = unit_luma((0.78, 0.74, 0.68))
TARGET_TINT = unit_luma((0.70, 0.72, 0.66))
STRIPE_TINT = (1.0, 1.0, 1.0)
SKY_TINT = unit_luma((0.65, 0.75, 0.95))
PHOTO_TINT = (1.0, 1.0, 1.0)          # the ground photographs are grey

TREE_ALBEDO = 0.08
TRUNK_ALBEDO = 0.10
BUILDING_ALBEDO = 0.75
STRIPE_ALBEDO = 0.90
SKY_RADIANCE = 0.85
