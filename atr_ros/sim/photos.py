"""Real ground photographs as a ground material: scikit-image's bundled grey photographs
(`skimage.data.gravel`, `grass`, `brick`; shipped with the library, nothing is downloaded)
laid on the ground plane at a chosen size and sampled in perspective.

The photograph is mirrored into a 2 x 2 tile (image, flipped left-right, flipped up-down, both),
which repeats without seams. A pixel that sees more ground than one photo pixel must average
over it, or distant gravel aliases into salt-and-pepper: the tile is kept as a mipmap (each level
the 2 x 2 mean of the one below; the mirrored tile's sides are even, so every level stays
seamlessly periodic) and each ground point is sampled trilinearly at the level whose texel
matches its footprint.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

#: the photographs that may be named in a scenario (scikit-image's `data` module)
PHOTOS = ("gravel", "grass", "brick")


@lru_cache(maxsize=8)
def photo(name: str) -> np.ndarray:
    """The named photograph as float32 grey levels in [0, 1]."""
    if name not in PHOTOS:
        raise ValueError(f"unknown ground photograph {name!r} (known: {', '.join(PHOTOS)})")
    from skimage import data
    img = np.asarray(getattr(data, name)(), dtype=np.float32)
    if img.ndim == 3:
        img = img[..., :3] @ np.array([0.299, 0.587, 0.114], np.float32)
    return img / np.float32(255.0)


@lru_cache(maxsize=8)
def _pyramid(name: str) -> tuple[np.ndarray, ...]:
    img = photo(name)
    tile = np.block([[img, img[:, ::-1]], [img[::-1, :], img[::-1, ::-1]]]).astype(np.float32)
    levels = [tile]
    while min(levels[-1].shape) > 1 and levels[-1].shape[0] % 2 == 0 and levels[-1].shape[1] % 2 == 0:
        t = levels[-1]
        levels.append(np.float32(0.25) * (t[0::2, 0::2] + t[1::2, 0::2] + t[0::2, 1::2] + t[1::2, 1::2]))
    return tuple(levels)


def mean_level(name: str) -> float:
    """The photograph's mean grey level in [0, 1]."""
    return float(photo(name).mean(dtype=np.float64))


def _bilinear(level: np.ndarray, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """Periodic bilinear sample of `level` at texel coordinates (texel centres at integers)."""
    h, w = level.shape
    fx, fy = np.floor(px), np.floor(py)
    tx, ty = (px - fx).astype(np.float32), (py - fy).astype(np.float32)
    x0 = fx.astype(np.int64) % w
    y0 = fy.astype(np.int64) % h
    x1, y1 = (x0 + 1) % w, (y0 + 1) % h
    a, b = level[y0, x0], level[y0, x1]
    c, d = level[y1, x0], level[y1, x1]
    ab = a + (b - a) * tx
    cd = c + (d - c) * tx
    return ab + (cd - ab) * ty


class PhotoTexture:
    """Grey level in [0, 1] of a photograph lying on the ground: `metres_per_pixel` metres per
    photo pixel, turned by `rotation_deg` (counter-clockwise) about the world origin."""

    def __init__(self, name: str, metres_per_pixel: float, rotation_deg: float = 0.0):
        if not metres_per_pixel > 0:
            raise ValueError(f"metres_per_pixel must be positive, got {metres_per_pixel}")
        self.levels = _pyramid(name)
        self.mpp = float(metres_per_pixel)
        r = math.radians(rotation_deg)
        self.cos, self.sin = math.cos(r), math.sin(r)

    def sample(self, x: np.ndarray, y: np.ndarray, footprint=None) -> np.ndarray:
        """Grey levels (float32, shape of x) at world points; `footprint` (metres per image
        pixel, scalar or per point) picks the mipmap level, none: the full-resolution photo."""
        x = np.asarray(x, np.float64)
        y = np.asarray(y, np.float64)
        # world -> photo coordinates (photo rows grow along -y, as an image seen from above)
        u = (self.cos * x + self.sin * y) / self.mpp
        v = (self.sin * x - self.cos * y) / self.mpp
        top = len(self.levels) - 1
        if footprint is None:
            lod = np.zeros(x.shape)
        else:
            fp = np.broadcast_to(np.asarray(footprint, np.float64), x.shape)
            lod = np.clip(np.log2(np.maximum(fp / self.mpp, 1e-12)), 0.0, float(top))
        k0 = np.minimum(np.floor(lod).astype(np.int64), top)
        frac = (lod - k0).astype(np.float32)
        out = np.empty(x.shape, np.float32)
        for k in np.unique(k0):
            sel = k0 == k
            s = 2.0 ** -float(k)
            lo = _bilinear(self.levels[k], u[sel] * s - 0.5, v[sel] * s - 0.5)
            if k < top:
                s2 = s * 0.5
                hi = _bilinear(self.levels[k + 1], u[sel] * s2 - 0.5, v[sel] * s2 - 0.5)
                lo = lo + (hi - lo) * frac[sel]
            out[sel] = lo
        return out
