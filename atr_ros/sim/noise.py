"""Deterministic procedural noise for the simulator's textures (numpy + cv2).

Value noise: pseudo-random values on an integer lattice, blended between lattice points with
a quintic fade (C2-continuous, so the ground shows no lattice creases). The lattice is a
256 x 256 tile drawn from numpy's PCG64 generator for a given seed (the same bytes on every
machine), wrapped at the tile border; successive octaves use their own tile and a rotated,
scaled coordinate frame, so the period never shows.

Fractal noise sums octaves; octaves finer than the pixel footprint on the ground fade to their
mean, which keeps distant ground from aliasing into salt-and-pepper.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

TILE = 256
_MASK = TILE - 1
# Each octave is rotated by this angle (about 36.9 degrees) so the lattices of successive
# octaves do not line up.
_ROT_C, _ROT_S = 0.8, 0.6
#: Standard deviation of a single octave of value noise (quintic blend of uniform values).
OCTAVE_STD = 0.227


@lru_cache(maxsize=64)
def _tile(seed: int) -> np.ndarray:
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, 0x5EED]).random((TILE, TILE), dtype=np.float32)


def _sample(tile: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Lattice values of the wrapped tile at coordinates (x, y) of any shape, blended with the
    quintic fade 6t^5 - 15t^4 + 10t^3 (C2-continuous; exact float arithmetic, so even a
    lattice cell hundreds of pixels wide shows no interpolation steps)."""
    x = np.asarray(x, dtype=np.float32)
    y = np.asarray(y, dtype=np.float32)
    fx, fy = np.floor(x), np.floor(y)
    tx, ty = x - fx, y - fy
    # int64 first: float coordinates beyond int32 would wrap unpredictably.
    ix = (fx.astype(np.int64) & _MASK).astype(np.intp)
    iy = (fy.astype(np.int64) & _MASK).astype(np.intp)
    ix1 = (ix + 1) & _MASK
    row0 = iy * TILE
    row1 = ((iy + 1) & _MASK) * TILE
    tx = tx * tx * tx * (tx * (tx * 6.0 - 15.0) + 10.0)
    ty = ty * ty * ty * (ty * (ty * 6.0 - 15.0) + 10.0)
    flat = tile.reshape(-1)
    a, b = flat[row0 + ix], flat[row0 + ix1]
    c, d = flat[row1 + ix], flat[row1 + ix1]
    ab = a + (b - a) * tx
    cd = c + (d - c) * tx
    return ab + (cd - ab) * ty


def fractal_noise(x, y, scale: float, seed: int, octaves: int = 4, gain: float = 0.5,
                  footprint=None) -> np.ndarray:
    """Zero-mean fractal (fBm) value noise with unit standard deviation, at world coordinates
    in metres.

    `scale` is the feature size of the coarsest octave in metres; each further octave halves
    it and scales its amplitude by `gain`. With `footprint` (metres per pixel on the ground,
    scalar or per point), an octave whose feature size is below two footprints fades to zero:
    a pixel cannot show detail finer than itself.
    """
    if not scale > 0:
        raise ValueError(f"noise scale must be positive, got {scale}")
    x = np.asarray(x, dtype=np.float32)
    y = np.asarray(y, dtype=np.float32)
    x, y = np.broadcast_arrays(x, y)
    total = np.zeros(x.shape, dtype=np.float32)
    # Normalised by all octaves, drawn or faded, so the contrast never depends on the range.
    power = sum(gain ** (2 * k) for k in range(int(octaves)))
    amp = 1.0
    size = float(scale)
    px, py = x, y
    for k in range(int(octaves)):
        w = None
        if footprint is not None:
            w = np.clip((size / np.maximum(footprint, 1e-9) - 2.0) / 2.0, 0.0, 1.0).astype(np.float32)
            if not np.any(w > 0):
                break                   # this octave and all finer ones are below a pixel
        inv = np.float32(1.0 / size)
        n = _sample(_tile(seed * 131 + k), px * inv, py * inv) - np.float32(0.5)
        if w is not None:
            n = n * w
        total += np.float32(amp) * n
        amp *= gain
        size *= 0.5
        px, py = (np.float32(_ROT_C) * px - np.float32(_ROT_S) * py + np.float32(17.3),
                  np.float32(_ROT_S) * px + np.float32(_ROT_C) * py - np.float32(5.1))
    return total / np.float32(OCTAVE_STD * np.sqrt(power))
