"""What one frame saw: the ground footprint of a camera image (for the fusion's negative evidence).

A fused target that lies inside a frame's field of view but got no detection there is evidence
against it (chapter 5 merges frames; a frame that *could* have seen a target and did not is the
other half of that information). `FrameView` answers "could this frame have seen a target at
(x, y)?" and "how well does this frame locate a detection at (x, y)?" for the plane
z = ground_height of the thesis' flat-terrain assumption (section 2.1).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from atr_ros.core.camera import CameraPose, PinholeCamera, ground_points, project_world


@dataclass(frozen=True)
class FrameView:
    """The view of one frame: camera intrinsics, optical-frame pose, ground plane, range limit.

    `max_range` is the slant range (metres) beyond which the detector does not search, so a
    target farther away is *not* in view even if it projects into the image.
    """

    camera: PinholeCamera
    pose: CameraPose
    ground_height: float = 0.0
    max_range: float = np.inf

    def __post_init__(self):
        if not np.isfinite(self.ground_height):
            raise ValueError(f"ground_height must be finite, got {self.ground_height}")
        if not self.max_range > 0:
            raise ValueError(f"max_range must be positive, got {self.max_range}")

    @property
    def height_above_ground(self) -> float:
        return float(self.pose.t[2] - self.ground_height)

    def _ground(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        return np.column_stack([xy, np.full(len(xy), float(self.ground_height))])

    def slant_range(self, xy: np.ndarray) -> np.ndarray:
        """Distance (m) from the camera to ground points (N, 2)."""
        return np.linalg.norm(self._ground(xy) - self.pose.t, axis=1)

    def pixels(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) [u, v] of ground points (N, 2) and a mask of those in front of the camera."""
        uv, _, front = project_world(self.camera, self.pose, self._ground(xy))
        return uv, front

    def contains(self, xy: np.ndarray, margin_px=0.0) -> np.ndarray:
        """Mask (N,) of ground points (N, 2) this frame could have detected a target at: in front
        of the camera, projecting at least `margin_px` (scalar or (N,)) inside the image border,
        within `max_range`, and with the camera above the ground."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        if len(xy) == 0:
            return np.zeros(0, dtype=bool)
        if self.height_above_ground <= 0:
            return np.zeros(len(xy), dtype=bool)
        uv, front = self.pixels(xy)
        m = np.broadcast_to(np.asarray(margin_px, dtype=float), (len(xy),))
        with np.errstate(invalid="ignore"):
            inside = ((uv[:, 0] >= -0.5 + m) & (uv[:, 0] <= self.camera.width - 0.5 - m)
                      & (uv[:, 1] >= -0.5 + m) & (uv[:, 1] <= self.camera.height - 0.5 - m))
        finite = np.all(np.isfinite(xy), axis=1)
        return front & inside & finite & (self.slant_range(xy) <= self.max_range)

    def pixel_extent(self, xy: np.ndarray, size_m) -> np.ndarray:
        """Approximate image size (pixels) of an object `size_m` metres across at ground points:
        f * size / slant range (the pinhole scale at that range)."""
        f = 0.5 * (self.camera.fx + self.camera.fy)
        return f * np.asarray(size_m, dtype=float) / np.maximum(self.slant_range(xy), 1e-9)

    def position_covariance(self, xy: np.ndarray, angle_sigma: float, floor_sigma: float) -> np.ndarray:
        """2x2 covariance (N, 2, 2) of a ground position measured at points (N, 2).

        An angular error `angle_sigma` (radians: pixel noise / f plus attitude noise) of the ray
        moves its ground intersection by r * angle_sigma across the line of sight and by
        r * angle_sigma / sin(phi) along it on the ground, where r is the slant range and phi the
        elevation angle (thesis Omega = {theta, phi, r}): the ground sampling distance grows with
        range and stretches as the depression angle falls. `floor_sigma` (metres, isotropic) adds
        what the ray geometry does not model (template quantisation, footprint-centre bias).
        """
        g = self._ground(xy)
        delta = g - self.pose.t
        horiz = np.hypot(delta[:, 0], delta[:, 1])
        r = np.linalg.norm(delta, axis=1)
        sin_phi = np.clip(np.abs(delta[:, 2]) / np.maximum(r, 1e-9), 0.05, 1.0)  # 0.05: ~3 deg floor
        cross = r * angle_sigma
        along = cross / sin_phi
        # Unit vector from the camera's ground point towards the target (along-range); at nadir
        # there is no preferred direction and both sigmas are equal anyway.
        with np.errstate(invalid="ignore", divide="ignore"):
            e = np.where(horiz[:, None] > 1e-9, delta[:, :2] / horiz[:, None], np.array([1.0, 0.0]))
        n = np.stack([-e[:, 1], e[:, 0]], axis=1)
        cov = (along[:, None, None] ** 2) * (e[:, :, None] * e[:, None, :]) \
            + (cross[:, None, None] ** 2) * (n[:, :, None] * n[:, None, :])
        return cov + (floor_sigma ** 2) * np.eye(2)

    def polygon(self, samples_per_side: int = 8) -> np.ndarray:
        """The image's ground footprint as a closed polygon (M, 2) of world x, y (counter-clockwise
        as seen from above), cut at `max_range`: border pixels whose ray misses the ground or
        lands beyond the range limit are pulled in to the range limit along their bearing.
        Empty (0, 2) when no border ray reaches the ground within range."""
        w, h, s = self.camera.width, self.camera.height, max(int(samples_per_side), 1)
        t = np.linspace(0.0, 1.0, s, endpoint=False)
        uv = np.concatenate([
            np.column_stack([-0.5 + t * w, np.full(s, -0.5)]),
            np.column_stack([np.full(s, w - 0.5), -0.5 + t * h]),
            np.column_stack([w - 0.5 - t * w, np.full(s, h - 0.5)]),
            np.column_stack([np.full(s, -0.5), h - 0.5 - t * h]),
        ])
        pts, ok = ground_points(self.camera, self.pose, uv, self.ground_height)
        hag = self.height_above_ground
        if hag <= 0:
            return np.zeros((0, 2))
        reach = np.sqrt(max(self.max_range ** 2 - hag ** 2, 0.0)) if np.isfinite(self.max_range) else np.inf
        if reach <= 0:
            return np.zeros((0, 2))
        rays = self.camera.rays(uv) @ self.pose.R.T
        bearing = rays[:, :2] / np.maximum(np.linalg.norm(rays[:, :2], axis=1, keepdims=True), 1e-12)
        c = self.pose.t[:2]
        out = []
        for i in range(len(uv)):
            if ok[i] and np.hypot(*(pts[i, :2] - c)) <= reach:
                out.append(pts[i, :2])
            elif np.isfinite(reach):
                out.append(c + bearing[i] * reach)
        if len(out) < 3:
            return np.zeros((0, 2))
        poly = np.asarray(out)
        area2 = np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
        return poly if area2 >= 0 else poly[::-1]
