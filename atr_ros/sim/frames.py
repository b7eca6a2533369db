"""Frames of a scenario: camera poses, lighting, rendered images and ground truth (no ROS).

`Simulator(scenario, seed)` builds the scene once and renders any UAV's k-th frame on its own;
every random draw of a frame (sensor noise, pose noise, light flicker) comes from a generator
seeded by (seed, purpose, UAV index, frame index), so frames do not depend on the order in
which they are rendered and the same seed always gives the same bytes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from atr_ros.core.camera import CameraPose, PinholeCamera, project_world
from atr_ros.core.records import GROUND_TRUTH_DTYPE, empty
from atr_ros.sim.render import Lighting, RenderResult, Renderer, sun_vector
from atr_ros.sim.scenario import Scenario, UavSpec
from atr_ros.sim.scene import build_scene
from atr_ros.sim.sensor import expose

# Purposes of the per-frame random generators.
_NOISE, _POSE, _LIGHT = 2, 3, 4


def rotation_from_vector(rv: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (axis * angle, radians): Rodrigues' formula."""
    theta = float(np.linalg.norm(rv))
    if theta < 1e-12:
        return np.eye(3)
    k = np.asarray(rv, float) / theta
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(theta) * K + (1 - math.cos(theta)) * (K @ K)


def wrap_angle(a: float) -> float:
    """Angle in [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass
class Frame:
    uav: UavSpec
    uav_index: int
    index: int
    stamp_ns: int
    camera: PinholeCamera
    true_pose: CameraPose         # renders the image and the ground truth's u, v
    pose: CameraPose              # what the UAV publishes (true pose + pose noise)
    image: np.ndarray             # uint8, H x W (mono8) or H x W x 3 (rgb8)
    ground_truth: np.ndarray      # GROUND_TRUTH_DTYPE, one row per target in the view
    render: RenderResult


class Simulator:
    def __init__(self, scenario: Scenario, seed: int | None = None):
        self.scenario = scenario
        self.seed = scenario.seed if seed is None else int(seed)
        self.scene = build_scene(scenario, self.seed)
        self.renderer = Renderer(self.scene)
        self.cameras = [PinholeCamera.from_fov(u.camera.width, u.camera.height, u.camera.hfov_deg)
                        for u in scenario.uavs]

    # --- schedule --------------------------------------------------------------------------------
    def schedule(self) -> list[tuple[int, int, int]]:
        """(stamp_ns, uav index, frame index) of every frame, in time order."""
        out = []
        for ui, uav in enumerate(self.scenario.uavs):
            for k in range(self.scenario.frame_count(uav)):
                out.append((self.scenario.frame_stamp_ns(uav, k), ui, k))
        return sorted(out)

    # --- geometry and light -----------------------------------------------------------------------
    def true_pose(self, uav: UavSpec, t: float) -> CameraPose:
        pos, track = uav.trajectory.state(t, self.scenario.ground_height)
        cam = uav.camera
        heading = cam.heading_deg if cam.heading_deg is not None else track + cam.yaw_offset_deg
        return CameraPose.looking_down(pos, cam.depression_deg, heading)

    def noisy_pose(self, uav: UavSpec, pose: CameraPose, rng: np.random.Generator) -> CameraPose:
        pn = uav.pose_noise
        if pn.position_std_m <= 0 and pn.attitude_std_deg <= 0:
            return pose
        dp = rng.normal(0.0, pn.position_std_m, 3) if pn.position_std_m > 0 else np.zeros(3)
        rv = rng.normal(0.0, math.radians(pn.attitude_std_deg), 3) if pn.attitude_std_deg > 0 else np.zeros(3)
        return CameraPose(rotation_from_vector(rv) @ pose.R, pose.t + dp)

    def lighting(self, t: float, rng: np.random.Generator) -> Lighting:
        L = self.scenario.lighting
        az = L.sun_azimuth_deg + L.drift_azimuth_deg_per_s * t
        el = float(np.clip(L.sun_elevation_deg + L.drift_elevation_deg_per_s * t, 1.0, 90.0))
        intensity = max(0.0, L.intensity + L.drift_intensity_per_s * t)
        if L.flicker_std > 0:
            intensity = max(0.0, intensity * (1.0 + L.flicker_std * float(rng.standard_normal())))
        return Lighting(sun=sun_vector(az, el), intensity=intensity, ambient=L.ambient,
                        shadows=L.shadows)

    def _rng(self, purpose: int, ui: int, k: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, purpose, ui, k])

    # --- frames -------------------------------------------------------------------------------------
    def frame(self, ui: int, k: int) -> Frame:
        sc = self.scenario
        uav = sc.uavs[ui]
        t = uav.time_offset_s + k / uav.camera.rate_hz
        camera = self.cameras[ui]
        true_pose = self.true_pose(uav, t)
        light = self.lighting(t, self._rng(_LIGHT, ui, k))
        result = self.renderer.render(camera, true_pose, light,
                                      with_tint=sc.sensor.encoding == "rgb8")
        image = expose(result.radiance, result.tint, sc.sensor, self._rng(_NOISE, ui, k))
        pose = self.noisy_pose(uav, true_pose, self._rng(_POSE, ui, k))
        return Frame(uav=uav, uav_index=ui, index=k, stamp_ns=sc.frame_stamp_ns(uav, k),
                     camera=camera, true_pose=true_pose, pose=pose, image=image,
                     ground_truth=self.ground_truth(camera, true_pose, result), render=result)

    def frames(self):
        for _, ui, k in self.schedule():
            yield self.frame(ui, k)

    def ground_truth(self, camera: PinholeCamera, pose: CameraPose, result: RenderResult) -> np.ndarray:
        """One record per target with any silhouette pixel inside the image."""
        rows = [(i, o) for i, o in self.scene.targets if result.alone_in_image[i] > 0]
        rec = empty(GROUND_TRUTH_DTYPE, len(rows))
        if not rows:
            return rec
        g = self.scene.ground_height
        pts = np.array([[o.position[0], o.position[1], g] for _, o in rows])
        uv, _, _ = project_world(camera, pose, pts)
        for j, (i, o) in enumerate(rows):
            rec[j] = (pts[j, 0], pts[j, 1], g, uv[j, 0], uv[j, 1], wrap_angle(o.yaw), o.class_id,
                      result.visible_fraction(i))
        return rec

    def scene_truth(self) -> np.ndarray:
        """Every target of the scene (u = v = NaN, visible = 1): the full truth for evaluation."""
        rows = self.scene.targets
        rec = empty(GROUND_TRUTH_DTYPE, len(rows))
        g = self.scene.ground_height
        for j, (_, o) in enumerate(rows):
            rec[j] = (o.position[0], o.position[1], g, np.nan, np.nan, wrap_angle(o.yaw),
                      o.class_id, 1.0)
        return rec
