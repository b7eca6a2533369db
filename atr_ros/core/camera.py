"""Pinhole camera, camera pose and the flat-ground geometry of the UAV's view.

Frames (REP-103): the world is ENU (x east, y north, z up); the camera's optical frame is
x right, y down, z forward. A `CameraPose` is the optical frame's pose in the world.

The thesis (section 2.1, Fig. 2.3) assumes that the elevation angle phi and range r of a target
are known from the UAV's position and the terrain: here the terrain is the plane
z = ground_height, and phi, r follow for every pixel from the ray through it.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Rays whose downward component is below this are treated as at/above the horizon.
HORIZON_EPS = 1e-6


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics from a CameraInfo: K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], plumb_bob D."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    dist: tuple = field(default=(0.0, 0.0, 0.0, 0.0, 0.0))  # k1, k2, p1, p2, k3

    def __post_init__(self):
        vals = (self.fx, self.fy, self.cx, self.cy)
        if not all(np.isfinite(v) for v in vals):
            raise ValueError(f"camera intrinsics must be finite, got fx={self.fx} fy={self.fy} cx={self.cx} cy={self.cy}")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"camera focal lengths must be positive, got fx={self.fx} fy={self.fy}")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(f"camera image size must be positive, got {self.width}x{self.height}")
        d = tuple(float(x) for x in self.dist)
        if len(d) < 5:
            d = d + (0.0,) * (5 - len(d))
        if not all(np.isfinite(d)):
            raise ValueError(f"camera distortion must be finite, got {d}")
        object.__setattr__(self, "dist", d[:5])

    @classmethod
    def from_K(cls, K, width: int, height: int, D=None) -> "PinholeCamera":
        K = np.asarray(K, dtype=float).reshape(3, 3)
        return cls(K[0, 0], K[1, 1], K[0, 2], K[1, 2], int(width), int(height),
                   tuple(D) if D is not None and len(D) else (0.0,) * 5)

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float) -> "PinholeCamera":
        """Square pixels, principal point at the image centre, horizontal field of view."""
        f = (width / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
        return cls(f, f, (width - 1) / 2.0, (height - 1) / 2.0, width, height)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    @property
    def distorted(self) -> bool:
        return any(abs(x) > 0 for x in self.dist)

    def _distort(self, xn: np.ndarray, yn: np.ndarray):
        k1, k2, p1, p2, k3 = self.dist
        r2 = xn * xn + yn * yn
        radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
        xd = xn * radial + 2 * p1 * xn * yn + p2 * (r2 + 2 * xn * xn)
        yd = yn * radial + p1 * (r2 + 2 * yn * yn) + 2 * p2 * xn * yn
        return xd, yd

    def project(self, points_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) [u, v] of optical-frame points (N, 3), and a mask of points in front."""
        p = np.atleast_2d(np.asarray(points_cam, dtype=float))
        z = p[:, 2]
        front = z > 1e-9
        zs = np.where(front, z, np.nan)
        xn, yn = p[:, 0] / zs, p[:, 1] / zs
        if self.distorted:
            xn, yn = self._distort(xn, yn)
        uv = np.stack([self.fx * xn + self.cx, self.fy * yn + self.cy], axis=1)
        return uv, front

    def rays(self, uv: np.ndarray) -> np.ndarray:
        """Unit directions (N, 3) in the optical frame of the rays through pixels uv (N, 2)."""
        uv = np.atleast_2d(np.asarray(uv, dtype=float))
        xd = (uv[:, 0] - self.cx) / self.fx
        yd = (uv[:, 1] - self.cy) / self.fy
        xn, yn = xd.copy(), yd.copy()
        if self.distorted:  # fixed-point undistortion, as OpenCV's undistortPoints does
            for _ in range(20):
                xe, ye = self._distort(xn, yn)
                xn, yn = xn + (xd - xe), yn + (yd - ye)
        d = np.stack([xn, yn, np.ones_like(xn)], axis=1)
        return d / np.linalg.norm(d, axis=1, keepdims=True)


def quaternion_to_matrix(q) -> np.ndarray:
    """Rotation matrix of a quaternion given as (x, y, z, w) (the ROS order).

    Raises ValueError for NaN/inf components or a norm far from 1 (zero-norm included):
    a pose the detector cannot trust is refused, not silently normalised from garbage.
    """
    q = np.asarray(q, dtype=float).reshape(4)
    if not np.all(np.isfinite(q)):
        raise ValueError(f"quaternion has non-finite components: {q.tolist()}")
    n = np.linalg.norm(q)
    if n < 1e-6 or abs(n - 1.0) > 0.1:
        raise ValueError(f"quaternion norm {n:.4g} is not close to 1: {q.tolist()}")
    x, y, z, w = q / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """(x, y, z, w) of a rotation matrix (Shepperd's method, numerically stable)."""
    R = np.asarray(R, dtype=float)
    t = np.trace(R)
    if t > 0:
        s = 2.0 * np.sqrt(t + 1.0)
        w, x, y, z = 0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        w, x, y, z = (R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        w, x, y, z = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        w, x, y, z = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s
    q = np.array([x, y, z, w])
    return q / np.linalg.norm(q)


def euler_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (the ROS/tf convention for fixed-axis RPY)."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


@dataclass(frozen=True)
class CameraPose:
    """Pose of the camera optical frame in the world: p_world = R @ p_cam + t."""

    R: np.ndarray
    t: np.ndarray

    def __post_init__(self):
        R = np.asarray(self.R, dtype=float).reshape(3, 3)
        t = np.asarray(self.t, dtype=float).reshape(3)
        if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
            raise ValueError("camera pose has non-finite values")
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
            raise ValueError("camera pose rotation is not a proper rotation matrix")
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)

    @classmethod
    def from_position_quaternion(cls, position, quaternion_xyzw) -> "CameraPose":
        return cls(quaternion_to_matrix(quaternion_xyzw), np.asarray(position, dtype=float))

    @classmethod
    def looking_down(cls, position, depression_deg: float = 90.0, heading_deg: float = 0.0) -> "CameraPose":
        """A camera at `position` whose optical axis points `depression_deg` below the horizon
        towards compass heading `heading_deg` (0 = +y north, 90 = +x east); image top is ahead.
        At 90 degrees (nadir) the image's up direction points towards `heading_deg`.
        """
        dep, hd = np.radians(depression_deg), np.radians(heading_deg)
        fwd_h = np.array([np.sin(hd), np.cos(hd), 0.0])             # horizontal heading
        z_axis = np.cos(dep) * fwd_h + np.array([0, 0, -np.sin(dep)])  # optical axis
        right = np.array([np.cos(hd), -np.sin(hd), 0.0])              # x: right of heading
        y_axis = np.cross(z_axis, right)                               # y: image down
        R = np.stack([right, y_axis, z_axis], axis=1)
        return cls(R, np.asarray(position, dtype=float))

    @property
    def quaternion(self) -> np.ndarray:
        return matrix_to_quaternion(self.R)

    def world_to_camera(self, points_world: np.ndarray) -> np.ndarray:
        return (np.atleast_2d(points_world) - self.t) @ self.R

    def camera_to_world(self, points_cam: np.ndarray) -> np.ndarray:
        return np.atleast_2d(points_cam) @ self.R.T + self.t

    def compose(self, R_body_cam: np.ndarray, t_body_cam: np.ndarray) -> "CameraPose":
        """This pose (of a body) followed by a fixed body->camera mount."""
        return CameraPose(self.R @ R_body_cam, self.R @ np.asarray(t_body_cam, float) + self.t)


def project_world(camera: PinholeCamera, pose: CameraPose, points_world: np.ndarray):
    """Pixels (N, 2), depth (N,) and in-front mask of world points."""
    pc = pose.world_to_camera(points_world)
    uv, front = camera.project(pc)
    return uv, pc[:, 2], front


def ground_points(camera: PinholeCamera, pose: CameraPose, uv: np.ndarray,
                  ground_height: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Where the rays through pixels uv (N, 2) meet the plane z = ground_height.

    Returns world points (N, 3) and a validity mask; pixels whose ray points at or above the
    horizon (or whose camera is below the ground) get NaN and False: they see no ground.
    """
    d = camera.rays(uv) @ pose.R.T            # world directions
    h = pose.t[2] - ground_height
    valid = (d[:, 2] < -HORIZON_EPS) & (h > 0)
    s = np.where(valid, h / np.where(valid, -d[:, 2], 1.0), np.nan)
    pts = pose.t + d * s[:, None]
    pts[~valid] = np.nan
    return pts, valid


def elevation_range(pose: CameraPose, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Elevation angle phi (radians above the horizon, seen from the ground point towards the
    camera) and slant range r (metres) of ground points (N, 3). Thesis Omega = {theta, phi, r}."""
    delta = pose.t - np.atleast_2d(points_world)
    horiz = np.hypot(delta[:, 0], delta[:, 1])
    return np.arctan2(delta[:, 2], horiz), np.linalg.norm(delta, axis=1)


def ground_view(camera: PinholeCamera, pose: CameraPose, u: float, v: float, ground_height: float = 0.0):
    """(ground point, phi, r) for one pixel; raises ValueError when that pixel sees no ground."""
    pts, ok = ground_points(camera, pose, np.array([[u, v]]), ground_height)
    if not ok[0]:
        raise ValueError(f"pixel ({u:.1f}, {v:.1f}) looks at or above the horizon: no ground point")
    phi, r = elevation_range(pose, pts)
    return pts[0], float(phi[0]), float(r[0])


def mount_transform(mount) -> tuple[np.ndarray, np.ndarray] | None:
    """(R, t) of body->optical from [x, y, z, roll, pitch, yaw]; None for the identity."""
    m = [float(v) for v in mount]
    if len(m) != 6 or not all(np.isfinite(m)):
        raise ValueError(f"camera_mount must be 6 finite numbers [x, y, z, roll, pitch, yaw], got {mount!r}")
    if not any(m):
        return None
    return euler_to_matrix(m[3], m[4], m[5]), np.array(m[:3])
