"""Types that pass between the core's stages: templates (from the TemplateBank) into the
detector, candidates (from the detector) into the pipeline that geo-registers them.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np


@dataclass(frozen=True)
class Template:
    """One projected silhouette T(Omega): 1 inside the target, 0 outside (thesis section 2.1).

    `mask` is J x K (rows x columns), cropped to the silhouette's bounding box (plus any margin the
    bank adds). The thesis' window centre of a J x K template is the 0-based element
    (ceil(J/2) - 1, ceil(K/2) - 1); `offset` = (d_row, d_col) is the vector from that window centre
    to the pixel where the target's footprint centre projects, so a correlation peak at window
    centre (i, q) means the target stands at pixel (i + d_row, q + d_col).
    """

    mask: np.ndarray              # float32 J x K of 0/1
    azimuth: float                # target yaw in the world frame, radians
    offset: tuple[float, float]   # (d_row, d_col), pixels
    #: the part of the silhouette where the target's upward-facing surfaces show (a box's or a
    #: cylinder's top, a sphere's cap), bool on the mask's grid; None when none shows
    top: np.ndarray | None = None
    #: where the silhouette was rendered from (atr_ros.core.silhouette.Surface): its surface
    #: normals per pixel, computed when first asked; None for templates made by hand
    surface: object | None = field(default=None, compare=False, repr=False)

    @property
    def shape(self) -> tuple[int, int]:
        return self.mask.shape

    @property
    def count(self) -> float:
        """|T|: number of pixels inside the silhouette (the normaliser of the first metric)."""
        return float(self.mask.sum())

    def with_azimuth(self, azimuth: float) -> "Template":
        """This template labelled with another azimuth (the image turned about the optical axis):
        `dataclasses.replace`'s result at half its cost (a turning view relabels every
        template of every tile each frame)."""
        return Template(self.mask, azimuth, self.offset, self.top, self.surface)


@dataclass
class ClassTemplates:
    """All templates of one target class for one view geometry, with that class's thresholds
    on the normalised metrics (t1 on z1, t2 on z2; both in [0, 1])."""

    class_id: int
    name: str
    templates: list[Template]
    t1: float = 0.8
    t2: float = 0.7
    meta: dict = field(default_factory=dict)

    def with_templates(self, templates: list[Template]) -> "ClassTemplates":
        """This class with other templates (a subset, or masks changed): the bank's layout key
        and slot no longer name them, so they are dropped."""
        return replace(self, templates=list(templates),
                       meta={k: v for k, v in self.meta.items() if k not in ("layout_key", "layout_slot")})


#: What the detector returns for each kept candidate (one row per cluster maximum).
CANDIDATE_DTYPE = np.dtype([
    ("row", "<f4"), ("col", "<f4"),          # footprint-centre pixel (window centre + template offset)
    ("wrow", "<i4"), ("wcol", "<i4"),        # window centre (i, q), 0-based
    ("class_id", "<u2"),
    ("template", "<i4"),                     # index into that class's template list
    ("azimuth", "<f4"),                      # that template's azimuth, radians
    ("z1", "<f4"), ("z2", "<f4"),            # normalised metrics, [0, 1], 1 = best
    ("score", "<f4"),                        # a*z1 + (1-a)*z2
    ("Z1", "<f4"), ("Z2", "<f4"),            # the thesis' raw Z(X', T) and Z(Xbar, T'), in [0, JK]
    ("z1_open", "<f4"),                      # contrast statistic: z1 with the surround's least contrasting side left out
    ("outline", "<f4"),                      # outline search: the silhouette's outline match (0: a region candidate)
    ("polarity", "u1"),                      # 0 bright target on dark ground, 1 dark on bright
    ("declared", "u1"),                      # passes both thresholds of its class
])
