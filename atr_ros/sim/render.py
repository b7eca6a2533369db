"""Render a `Scene` through a pinhole camera: the radiance image, object ids and visibility.

- Ground: each pixel's ray meets the plane z = ground_height (`core.camera` geometry), and the
  procedural texture is sampled there, so perspective is exact; shadows are the objects'
  sun-facing triangles projected onto the ground along the sun direction.
- Objects (targets, distractors, trees, buildings): all triangles through the same camera into
  a z-buffer (`raster`), so a canopy hides what is under it, whatever the drawing order.
- Shading is Lambertian: radiance = albedo * (ambient + intensity * max(0, n . s)) with s the
  unit vector towards the sun; flat per face, or Gouraud from vertex normals for round parts.
  Parts with a specular strength k add a white Blinn-Phong highlight,
  k * intensity * max(0, n . h)^shininess with h the unit half-vector of s and the direction to
  the camera (normals interpolated per pixel), on faces the sun lights.
- Visibility: each target is also rasterised on its own over a plane three times the image in
  each direction, so `visible` = (its pixels that won the z-buffer inside the image) /
  (pixels its silhouette covers alone): occlusion and the frame edge both count.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from atr_ros.core.camera import CameraPose, PinholeCamera
from atr_ros.sim import materials as mat
from atr_ros.sim.noise import fractal_noise
from atr_ros.sim.raster import DepthBuffer, fragments
from atr_ros.sim.scene import Scene
from atr_ros.sim.trajectory import bearing_vector

#: Triangles with a corner closer than this (metres, along the optical axis) are not drawn.
NEAR_M = 0.05
#: object_index of pixels that see the ground, and of those that see the sky.
GROUND, SKY = -1, -2
#: Feature size (metres) of the camouflage blotches.
CAMO_SCALE_M = 0.7


def transform(points: np.ndarray, M: np.ndarray, offset=None) -> np.ndarray:
    """points (N, 3) @ M (3, 3), minus `offset` first, without BLAS.

    The renderer's products are tall and skinny: BLAS splits them across threads, which on a
    busy machine (tests run in parallel) costs 10-50x more than these nine multiply-adds.
    """
    p = points if offset is None else points - offset
    out = np.empty(p.shape[:-1] + (3,), dtype=np.result_type(p, M))
    for j in range(3):
        out[..., j] = p[..., 0] * M[0, j] + p[..., 1] * M[1, j] + p[..., 2] * M[2, j]
    return out


def dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot product of (..., 3) vectors with a (3,) vector, without BLAS."""
    return a[..., 0] * b[0] + a[..., 1] * b[1] + a[..., 2] * b[2]


def sun_vector(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """Unit world vector pointing towards the sun (azimuth a compass bearing)."""
    e = math.radians(elevation_deg)
    h = bearing_vector(azimuth_deg) * math.cos(e)
    return np.array([h[0], h[1], math.sin(e)])


@dataclass(frozen=True)
class Lighting:
    sun: np.ndarray          # unit vector towards the sun, world frame
    intensity: float
    ambient: float
    shadows: bool = True


@dataclass
class RenderResult:
    radiance: np.ndarray        # float32 H x W, about [0, 1]
    tint: np.ndarray | None     # float32 H x W x 3 (unit-luma colour), or None
    object_index: np.ndarray    # int32 H x W: scene object index, GROUND or SKY
    alone: np.ndarray           # int64 per object: silhouette pixels rendered alone (unbounded)
    alone_in_image: np.ndarray  # int64 per object: of those, pixels inside the image
    visible: np.ndarray         # int64 per object: pixels of it that are seen in the image

    def visible_fraction(self, i: int) -> float:
        return float(self.visible[i]) / float(self.alone[i]) if self.alone[i] else 0.0


class Renderer:
    """Holds the scene's triangles in world coordinates; `render` draws one view."""

    def __init__(self, scene: Scene):
        self.scene = scene
        self.n_objects = len(scene.objects)
        verts, faces, f_obj, f_alb, f_tint, f_camo, f_cull, c_norm, c_local = ([] for _ in range(9))
        f_spec, f_shin = [], []
        centers, radii = [], []
        nv = 0
        for oi, obj in enumerate(scene.objects):
            T = obj.local_to_world(scene.ground_height)
            R = T[:3, :3]
            obj_verts = []
            for part in obj.parts:
                m = part.mesh
                v_local = np.asarray(m.vertices, float)
                v_world = transform(v_local, R.T) + T[:3, 3]
                f = np.asarray(m.faces, np.int64)
                fn = transform(np.asarray(m.face_normals, float), R.T)
                if part.smooth:
                    cn = transform(np.asarray(m.vertex_normals, float), R.T)[f]
                else:
                    cn = np.repeat(fn[:, None, :], 3, axis=1)
                verts.append(v_world)
                faces.append(f + nv)
                nv += len(v_world)
                n = len(f)
                f_obj.append(np.full(n, oi, np.int64))
                f_alb.append(np.full(n, part.albedo, np.float32))
                f_tint.append(np.tile(np.asarray(part.tint, np.float32), (n, 1)))
                f_camo.append(np.full(n, part.camouflage, np.float32))
                f_spec.append(np.full(n, part.specular, np.float32))
                f_shin.append(np.full(n, part.shininess, np.float32))
                # Back faces can be skipped only on closed, consistently wound meshes.
                f_cull.append(np.full(n, bool(m.is_watertight and m.is_winding_consistent)))
                c_norm.append(cn)
                c_local.append(v_local[f])
                obj_verts.append(v_world)
            allv = np.concatenate(obj_verts)
            c = 0.5 * (allv.min(axis=0) + allv.max(axis=0))
            centers.append(c)
            radii.append(float(np.linalg.norm(allv - c, axis=1).max()))
        if verts:
            self.V = np.concatenate(verts)
            self.F = np.concatenate(faces)
            self.face_obj = np.concatenate(f_obj)
            self.face_albedo = np.concatenate(f_alb)
            self.face_tint = np.concatenate(f_tint)
            self.face_camo = np.concatenate(f_camo)
            self.face_specular = np.concatenate(f_spec)
            self.face_shininess = np.concatenate(f_shin)
            self.face_cullable = np.concatenate(f_cull)
            self.corner_normals = np.concatenate(c_norm)
            self.corner_local = np.concatenate(c_local)
        else:
            self.V = np.zeros((0, 3))
            self.F = np.zeros((0, 3), np.int64)
            self.face_obj = np.zeros(0, np.int64)
            self.face_albedo = np.zeros(0, np.float32)
            self.face_tint = np.zeros((0, 3), np.float32)
            self.face_camo = np.zeros(0, np.float32)
            self.face_specular = np.zeros(0, np.float32)
            self.face_shininess = np.zeros(0, np.float32)
            self.face_cullable = np.zeros(0, bool)
            self.corner_normals = np.zeros((0, 3, 3))
            self.corner_local = np.zeros((0, 3, 3))
        tri = self.V[self.F]
        self.face_center = tri.mean(axis=1)
        self.face_normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        self.obj_center = np.array(centers).reshape(-1, 3)
        self.obj_radius = np.array(radii)
        self.obj_is_target = np.array([o.kind == "target" for o in scene.objects], bool)
        self.obj_seed = np.array([o.seed for o in scene.objects], np.int64)
        self._rays: dict = {}

    # --- geometry helpers ---------------------------------------------------------------------
    def _camera_rays(self, camera: PinholeCamera) -> np.ndarray:
        rays = self._rays.get(camera)
        if rays is None:
            cols, rows = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
            uv = np.stack([cols.ravel(), rows.ravel()], axis=1).astype(float)
            rays = camera.rays(uv).astype(np.float32)
            if len(self._rays) > 16:        # a few cameras per scenario; bound the memory
                self._rays.clear()
            self._rays[camera] = rays
        return rays

    def _ground_hits(self, rays: np.ndarray, pose: CameraPose, fx: float):
        """Which rays (camera frame) meet the ground, where (N, 2), and each hit's footprint
        (metres per pixel, about range / (f * sqrt(cos incidence)))."""
        d = transform(rays, pose.R.T)
        height = pose.t[2] - self.scene.ground_height
        down = -d[:, 2]
        valid = (down > 1e-6) & (height > 0)
        s = height / down[valid]
        gxy = pose.t[:2] + d[valid, :2] * s[:, None]
        footprint = s / (fx * np.sqrt(down[valid]))
        return valid, gxy, footprint

    def _ground_texture(self, camera: PinholeCamera, pose: CameraPose, valid: np.ndarray,
                        with_tint: bool):
        """Ground albedo (and tint) at the valid pixels, from a texture evaluated on a grid of
        half the resolution and upsampled: the texture is smooth at that scale, and this
        quarters the cost of the noise. Sharp markings are painted at full resolution after."""
        W, H = camera.width, camera.height
        W2, H2 = (W + 1) // 2, (H + 1) // 2
        key = ("half", camera)
        rays = self._rays.get(key)
        if rays is None:
            # Centres of the low-resolution pixels in full-resolution coordinates, with
            # cv2.resize's pixel-centre convention, so the upsampling lines up.
            cols, rows = np.meshgrid((np.arange(W2) + 0.5) * (W / W2) - 0.5,
                                     (np.arange(H2) + 0.5) * (H / H2) - 0.5)
            rays = camera.rays(np.stack([cols.ravel(), rows.ravel()], axis=1)).astype(np.float32)
            self._rays[key] = rays
        lo_valid, gxy, footprint = self._ground_hits(rays, pose, camera.fx / max(W / W2, H / H2))
        alb, tint = self.scene.ground.shade(gxy[:, 0], gxy[:, 1], footprint, with_tint,
                                            markings=False)
        fill = float(alb.mean()) if len(alb) else 0.0
        lo = np.full(W2 * H2, fill, np.float32)
        lo[lo_valid] = alb
        albedo = cv2.resize(lo.reshape(H2, W2), (W, H), interpolation=cv2.INTER_LINEAR).ravel()[valid]
        full_tint = None
        if with_tint:
            lt = np.ones((W2 * H2, 3), np.float32)
            lt[lo_valid] = tint
            full_tint = cv2.resize(lt.reshape(H2, W2, 3), (W, H),
                                   interpolation=cv2.INTER_LINEAR).reshape(-1, 3)[valid]
        return albedo, full_tint

    def _objects_in_view(self, camera: PinholeCamera, pose: CameraPose) -> np.ndarray:
        c = transform(self.obj_center, pose.R, pose.t)
        r = self.obj_radius
        W, H = camera.width, camera.height
        planes = np.array([[camera.fx, 0.0, camera.cx + 0.5], [-camera.fx, 0.0, W - 0.5 - camera.cx],
                           [0.0, camera.fy, camera.cy + 0.5], [0.0, -camera.fy, H - 0.5 - camera.cy],
                           [0.0, 0.0, 1.0]])
        planes /= np.linalg.norm(planes, axis=1, keepdims=True)
        dist = c @ planes.T
        dist[:, 4] -= NEAR_M
        return np.all(dist > -r[:, None], axis=1)

    # --- the passes ------------------------------------------------------------------------------
    def _shadow_mask(self, camera: PinholeCamera, pose: CameraPose, sun: np.ndarray) -> np.ndarray:
        W, H = camera.width, camera.height
        mask = np.zeros((H, W), np.uint8)
        if len(self.F) == 0 or sun[2] <= 1e-3:
            return mask.astype(bool)
        facing = (dot3(self.face_normal, sun) > 0) | ~self.face_cullable
        tri = self.V[self.F[facing]]                                    # (T, 3, 3)
        g = self.scene.ground_height
        ground = tri - ((tri[..., 2:3] - g) / sun[2]) * sun              # along the sun ray
        pc = transform(ground.reshape(-1, 3), pose.R, pose.t)
        z = pc[:, 2].reshape(-1, 3)
        ok = np.all(z > NEAR_M, axis=1)
        zc = np.where(z > NEAR_M, z, 1.0)
        u = camera.fx * pc[:, 0].reshape(-1, 3) / zc + camera.cx
        v = camera.fy * pc[:, 1].reshape(-1, 3) / zc + camera.cy
        ok &= (u.max(axis=1) >= -1) & (u.min(axis=1) <= W) & (v.max(axis=1) >= -1) & (v.min(axis=1) <= H)
        ok &= (np.abs(u).max(axis=1) < 1e5) & (np.abs(v).max(axis=1) < 1e5)
        pts = np.round(np.stack([u[ok], v[ok]], axis=2) * 16).astype(np.int32)
        for p in pts:
            cv2.fillConvexPoly(mask, p, 1, cv2.LINE_8, 4)
        return mask.astype(bool)

    def render(self, camera: PinholeCamera, pose: CameraPose, light: Lighting,
               with_tint: bool = False) -> RenderResult:
        if camera.distorted:
            raise ValueError("the renderer draws straight edges: it needs an undistorted camera")
        W, H = camera.width, camera.height
        # Ground pass: which pixels see the ground; the texture at half resolution; runway
        # markings (sharp) where each full-resolution pixel's ray meets the ground.
        rays = self._camera_rays(camera)
        height = pose.t[2] - self.scene.ground_height
        down = -dot3(rays, pose.R[2])
        valid = (down > 1e-6) & (height > 0)
        albedo, gtint = self._ground_texture(camera, pose, valid, with_tint)
        if self.scene.ground.has_markings:
            d = transform(rays[valid], pose.R.T)
            gxy = pose.t[:2] + d[:, :2] * (height / -d[:, 2])[:, None]
            marks, mark_albedo = self.scene.ground.markings(gxy[:, 0], gxy[:, 1])
            albedo[marks] = mark_albedo[marks]
            if with_tint:
                gtint[marks] = mat.STRIPE_TINT
        radiance = np.full(W * H, mat.SKY_RADIANCE, np.float32)
        sun_z = max(0.0, float(light.sun[2]))
        direct = np.full(len(albedo), light.intensity * sun_z, np.float32)
        if light.shadows:
            shadow = self._shadow_mask(camera, pose, light.sun).ravel()[valid]
            direct[shadow] = 0.0
        radiance[valid] = albedo * (np.float32(light.ambient) + direct)
        tint = None
        if with_tint:
            tint = np.empty((W * H, 3), np.float32)
            tint[:] = mat.SKY_TINT
            tint[valid] = gtint
        object_index = np.where(valid, GROUND, SKY).astype(np.int32)
        faces, w, zbuf, alone, alone_in = self._rasterize_objects(camera, pose)
        if zbuf is not None:
            hit = np.flatnonzero(zbuf.tri >= 0)
            if len(hit):
                ft = faces[zbuf.tri[hit]]
                radiance[hit] = self._shade_objects(ft, zbuf.b[hit], w[zbuf.tri[hit]], light)
                shiny = self.face_specular[ft] > 0
                if shiny.any():
                    view = -transform(rays[hit[shiny]], pose.R.T)     # towards the camera, world frame
                    radiance[hit[shiny]] += self._highlight(ft[shiny], zbuf.b[hit[shiny]], view, light)
                object_index[hit] = self.face_obj[ft]
                if with_tint:
                    tint[hit] = self.face_tint[ft]
        visible = np.bincount(object_index[object_index >= 0],
                              minlength=self.n_objects).astype(np.int64)
        return RenderResult(radiance=radiance.reshape(H, W),
                            tint=None if tint is None else tint.reshape(H, W, 3),
                            object_index=object_index.reshape(H, W), alone=alone,
                            alone_in_image=alone_in, visible=visible)

    def _rasterize_objects(self, camera: PinholeCamera, pose: CameraPose):
        """Z-buffer of every object's front faces in view, and each target's silhouette counts.

        Returns (faces drawn, their corners' 1/z, the DepthBuffer or None, alone, alone_in_image).
        Targets' faces are also rasterised outside the image, on a plane three times its size
        each way, and their unique (object, pixel) pairs counted: the silhouette "alone".
        """
        W, H = camera.width, camera.height
        alone = np.zeros(self.n_objects, np.int64)
        alone_in = np.zeros(self.n_objects, np.int64)
        in_view = self._objects_in_view(camera, pose) if self.n_objects else np.zeros(0, bool)
        faces = np.flatnonzero(in_view[self.face_obj]) if len(self.F) else np.zeros(0, np.int64)
        if len(faces):
            back = self.face_cullable[faces] & (
                np.einsum("ij,ij->i", self.face_normal[faces], self.face_center[faces] - pose.t) >= 0)
            faces = faces[~back]
        if not len(faces):
            return faces, np.zeros((0, 3)), None, alone, alone_in
        pc = transform(self.V, pose.R, pose.t)
        zc = pc[self.F[faces], 2]
        front = np.all(zc > NEAR_M, axis=1)
        faces, zc = faces[front], zc[front]
        corners = pc[self.F[faces]]
        u = camera.fx * corners[..., 0] / zc + camera.cx
        v = camera.fy * corners[..., 1] / zc + camera.cy
        w = 1.0 / zc
        is_t = self.obj_is_target[self.face_obj[faces]]
        bounds = np.where(is_t[:, None], [[-W, -H, 2 * W - 1, 2 * H - 1]], [[0, 0, W - 1, H - 1]])
        zbuf = DepthBuffer(W, H)
        canvas = 9 * W * H
        keys = []
        for frag in fragments(u, v, w, bounds):
            zbuf.add(frag)
            t = is_t[frag.tri]
            if t.any():
                obj = self.face_obj[faces[frag.tri[t]]]
                keys.append(obj * canvas + (frag.py[t] + H) * (3 * W) + (frag.px[t] + W))
        if keys:
            k = np.unique(np.concatenate(keys))
            obj = k // canvas
            rem = k % canvas
            px, py = rem % (3 * W) - W, rem // (3 * W) - H
            alone = np.bincount(obj, minlength=self.n_objects).astype(np.int64)
            inside = (px >= 0) & (px < W) & (py >= 0) & (py < H)
            alone_in = np.bincount(obj[inside], minlength=self.n_objects).astype(np.int64)
        return faces, w, zbuf, alone, alone_in

    def _shade_objects(self, ft: np.ndarray, b: np.ndarray, w: np.ndarray, light: Lighting) -> np.ndarray:
        """Lambertian radiance of object pixels: face ft, barycentrics b, corners' 1/z w."""
        lit = np.float32(light.ambient) + np.float32(light.intensity) * np.clip(
            dot3(self.corner_normals[ft], light.sun), 0.0, None).astype(np.float32)
        shade = np.einsum("ij,ij->i", b, lit).astype(np.float32)
        alb = self.face_albedo[ft].copy()
        camo = self.face_camo[ft] > 0
        if camo.any():
            alb[camo] = self._camouflage(ft[camo], b[camo], w[camo], alb[camo])
        return alb * shade

    def _highlight(self, ft: np.ndarray, b: np.ndarray, view: np.ndarray, light: Lighting) -> np.ndarray:
        """Blinn-Phong highlight of object pixels: face ft, barycentrics b, view (P, 3) towards
        the camera; the normal interpolated from the corners' and renormalised."""
        n = np.einsum("ij,ijk->ik", b, self.corner_normals[ft])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        v = view / np.maximum(np.linalg.norm(view, axis=1, keepdims=True), 1e-12)
        h = v + light.sun[None, :]
        h /= np.maximum(np.linalg.norm(h, axis=1, keepdims=True), 1e-12)
        lit = dot3(n, light.sun) > 0
        nh = np.clip(np.einsum("ij,ij->i", n, h), 0.0, 1.0)
        spec = self.face_specular[ft] * np.float32(light.intensity) * nh ** self.face_shininess[ft]
        return np.where(lit, spec, 0.0).astype(np.float32)

    def _camouflage(self, ft, b, w, albedo):
        """Albedo with dark blotches in object-local coordinates (perspective-correct)."""
        bw = b * w
        local = np.einsum("ij,ijk->ik", bw, self.corner_local[ft]) / bw.sum(axis=1, keepdims=True)
        out = albedo.copy()
        objs = self.face_obj[ft]
        for oi in np.unique(objs):
            sel = objs == oi
            p = local[sel]
            n = fractal_noise(p[:, 0] + 0.7 * p[:, 2], p[:, 1] - 0.5 * p[:, 2], CAMO_SCALE_M,
                              int(self.obj_seed[oi]), octaves=2)
            blotch = np.clip(n / 0.4 + 0.5, 0.0, 1.0)
            out[sel] = albedo[sel] * (1.0 - self.face_camo[ft[sel]] * blotch)
        return out
