"""Synthetic templates and scenes for the detector tests (and tests of these helpers).

Templates are rasterised here (rotated rectangles, disks, a two-part "truck") instead of coming
from the TemplateBank, so the detector's tests do not depend on the renderer: they fix exactly
which silhouette a target has, and so what the metrics must be.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.ndimage import gaussian_filter

from atr_ros.core.detect import DetectorConfig
from atr_ros.core.operators import window_centre
from atr_ros.core.types import ClassTemplates, Template


def rectangle_mask(length: float, width: float, yaw: float, parts=((0.0, 0.0, 1.0, 1.0),)) -> np.ndarray:
    """0/1 silhouette (float32, cropped to its box) of the union of rectangles rotated by `yaw`.

    Each part is (cx, cy, l, w) in units of (length, width) around the footprint centre; the
    footprint centre is the middle of the crop (odd sizes), so Template.offset is (0, 0)."""
    reach = int(math.ceil(math.hypot(length, width) / 2 + 2))
    r = np.arange(-reach, reach + 1)
    yy, xx = np.meshgrid(r, r, indexing="ij")            # rows (down), cols (right)
    c, s = math.cos(yaw), math.sin(yaw)
    u = c * xx - s * yy                                   # along the target's length
    v = s * xx + c * yy
    m = np.zeros(xx.shape, bool)
    for cx, cy, pl, pw in parts:
        m |= (np.abs(u - cx * length) <= pl * length / 2) & (np.abs(v - cy * width) <= pw * width / 2)
    rows, cols = np.nonzero(m)
    # symmetric crop keeps the footprint centre on the window centre of an odd-sized mask
    hr = max(reach - rows.min(), rows.max() - reach)
    hc = max(reach - cols.min(), cols.max() - reach)
    return m[reach - hr:reach + hr + 1, reach - hc:reach + hc + 1].astype(np.float32)


def disk_mask(radius: float) -> np.ndarray:
    reach = int(math.ceil(radius))
    r = np.arange(-reach, reach + 1)
    yy, xx = np.meshgrid(r, r, indexing="ij")
    return (xx * xx + yy * yy <= radius * radius).astype(np.float32)


TRUCK_PARTS = ((-0.15, 0.0, 0.7, 1.0), (0.36, 0.0, 0.26, 0.9))   # cargo box and a narrower cab


def box_class(side: float = 9.0, step_deg: float = 10.0, class_id: int = 0, t1=0.8, t2=0.7) -> ClassTemplates:
    yaws = [math.radians(a) for a in np.arange(0, 90, step_deg)]
    return ClassTemplates(class_id, "box", [Template(rectangle_mask(side, side, y), y, (0.0, 0.0)) for y in yaws],
                          t1=t1, t2=t2)


def disk_class(radius: float = 4.5, class_id: int = 1, t1=0.8, t2=0.7) -> ClassTemplates:
    return ClassTemplates(class_id, "disk", [Template(disk_mask(radius), 0.0, (0.0, 0.0))], t1=t1, t2=t2)


def truck_class(length: float = 26.0, width: float = 9.0, step_deg: float = 10.0, class_id: int = 2,
                t1=0.8, t2=0.7) -> ClassTemplates:
    yaws = [math.radians(a) for a in np.arange(0, 360, step_deg)]
    return ClassTemplates(class_id, "truck",
                          [Template(rectangle_mask(length, width, y, TRUCK_PARTS), y, (0.0, 0.0)) for y in yaws],
                          t1=t1, t2=t2)


#: The thesis' detector (chapter 3) as the earlier defaults had it: its statistic, bright targets,
#: the equal-weight score, the thesis' cluster distance J + K and the competition by score.
THESIS = dict(statistic="thesis", a=0.5, polarity="bright", cluster_factor=1.0, competition="score",
              false_alarm_budget=0.0)


def thesis_config(**changes) -> DetectorConfig:
    """DetectorConfig of the thesis' detector, with `changes`."""
    return DetectorConfig(**{**THESIS, **changes})


def paste(image: np.ndarray, mask: np.ndarray, row: int, col: int, level: float) -> None:
    """Paint `mask` (footprint centre at its window centre) at footprint pixel (row, col),
    clipped at the image border."""
    J, K = mask.shape
    cj, ck = window_centre(J, K)
    r0, c0 = row - cj, col - ck
    rr0, cc0 = max(r0, 0), max(c0, 0)
    rr1, cc1 = min(r0 + J, image.shape[0]), min(c0 + K, image.shape[1])
    sub = mask[rr0 - r0:rr1 - r0, cc0 - c0:cc1 - c0] > 0
    image[rr0:rr1, cc0:cc1][sub] = level


def textured_ground(shape, rng, mean=0.2, std=0.06, noise=0.03, smooth=3.0) -> np.ndarray:
    g = gaussian_filter(rng.standard_normal(shape), smooth)
    g = mean + std * g / g.std()
    return g + noise * rng.standard_normal(shape)


def finish(image: np.ndarray, rng, blur: float = 0.5, noise: float = 0.02) -> np.ndarray:
    out = gaussian_filter(image, blur) if blur else image
    out = out + noise * rng.standard_normal(image.shape)
    return np.clip(out, 0.0, 1.0).astype(np.float32)


# --- tests of the helpers themselves ----------------------------------------------------------

def test_rectangle_mask_area_and_symmetry():
    # pixel centres with |u| <= L/2, |v| <= W/2: a 21 x 9 rectangle covers 189 px at any yaw (+-6%)
    for yaw in (0.0, 0.3, math.pi / 4, 1.2):
        m = rectangle_mask(21, 9, yaw)
        assert abs(m.sum() - 189) / 189 < 0.06
        assert m.shape[0] % 2 == 1 and m.shape[1] % 2 == 1
    assert np.array_equal(rectangle_mask(10, 10, 0.0), np.ones((11, 11), np.float32))


def test_disk_mask_area():
    m = disk_mask(6.0)
    assert abs(m.sum() - math.pi * 36) / (math.pi * 36) < 0.05
    assert m.shape == (13, 13)
