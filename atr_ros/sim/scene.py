"""The static 3-D scene of a scenario: ground, targets, distractors, trees and buildings.

`build_scene(scenario, seed)` places every object (explicit positions as given; random ones
drawn with a generator seeded by `seed`, without collisions) and turns each into world-frame
triangle meshes with their albedo, tint and shading mode. The same seed always gives the
same scene.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import trimesh

from atr_ros.core.models import TargetModel
from atr_ros.sim import materials as mat
from atr_ros.sim.ground import Ground
from atr_ros.sim.scenario import BuildingSpec, Placement, Scenario, TargetSpec, TreeSpec

#: Clearance between the solid footprints of randomly placed objects, metres.
CLEARANCE_M = 0.5
#: Random placement gives up after this many rejected draws per object.
MAX_TRIES = 2000


@dataclass
class Part:
    """One mesh of an object with one material, in object-local coordinates (z up, on z = 0)."""

    mesh: trimesh.Trimesh
    albedo: float
    tint: tuple[float, float, float]
    smooth: bool = False        # Gouraud shading from vertex normals (canopies, spheres)
    camouflage: float = 0.0     # relative depth of the dark camouflage blotches
    specular: float = 0.0       # Blinn-Phong highlight strength (0: Lambertian only)
    shininess: float = 20.0     # Blinn-Phong exponent


@dataclass
class SceneObject:
    kind: str                   # target | distractor | tree | building
    name: str
    position: tuple[float, float]
    yaw: float                  # ENU yaw, radians
    parts: list[Part]
    class_id: int = -1          # index into the scenario's classes (targets only)
    solid_radius: float = 0.0   # radius of its footprint on the ground
    crown_radius: float = 0.0   # trees: canopy radius; others: solid_radius
    crown_base: float = 0.0     # trees: height of the canopy's underside; others: 0
    top: float = 0.0            # highest point above the ground
    seed: int = 0               # texture seed (camouflage)

    def local_to_world(self, ground_height: float) -> np.ndarray:
        """4x4 transform from object-local to world coordinates."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        T = np.eye(4)
        T[:2, :2] = [[c, -s], [s, c]]
        T[:3, 3] = [self.position[0], self.position[1], ground_height]
        return T


@dataclass
class Scene:
    ground: Ground
    objects: list[SceneObject]
    ground_height: float = 0.0
    models: list[TargetModel] = field(default_factory=list)

    @property
    def targets(self) -> list[tuple[int, SceneObject]]:
        """(object index, object) of every object listed in the ground truth."""
        return [(i, o) for i, o in enumerate(self.objects) if o.kind == "target"]


# --- object construction ----------------------------------------------------------------------

def _footprint_radius(mesh: trimesh.Trimesh) -> float:
    lo, hi = mesh.bounds
    return float(np.hypot(max(abs(lo[0]), abs(hi[0])), max(abs(lo[1]), abs(hi[1]))))


def target_object(spec: TargetSpec, appearance_albedo: float, camouflage: float,
                  position, yaw: float, seed: int, kind: str,
                  specular: float = 0.0, shininess: float = 20.0) -> SceneObject:
    mesh = spec.model.mesh
    albedo = spec.albedo if spec.albedo is not None else appearance_albedo
    camo = spec.camouflage if spec.camouflage is not None else camouflage
    ks = spec.specular if spec.specular is not None else specular
    shin = spec.shininess if spec.shininess is not None else shininess
    smooth = spec.model.shape == "sphere"
    tint = spec.color if spec.color is not None else mat.TARGET_TINT
    r = _footprint_radius(mesh)
    return SceneObject(kind=kind, name=spec.model.name, position=tuple(position), yaw=float(yaw),
                       parts=[Part(mesh, float(albedo), tint, smooth=smooth, camouflage=float(camo),
                                   specular=float(ks), shininess=float(shin))],
                       class_id=spec.class_id, solid_radius=r, crown_radius=r,
                       top=float(mesh.bounds[1][2]), seed=seed)


def tree_object(position, radius: float, height: float, shape: str, albedo: float,
                rng: np.random.Generator) -> SceneObject:
    trunk_r = max(0.15, 0.1 * radius)
    if shape == "sphere":
        crown_h = 0.85 * radius                      # slightly flattened crown
        centre_z = height - crown_h
        crown = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        # A little radial irregularity so crowns do not look like billiard balls.
        bumps = 1.0 + 0.12 * (rng.random(len(crown.vertices)) - 0.5)
        v = crown.vertices * bumps[:, None] * np.array([radius, radius, crown_h])
        crown = trimesh.Trimesh(v + [0, 0, centre_z], crown.faces, process=False)
        base = centre_z - crown_h
        trunk_top = centre_z
    else:
        base = 0.25 * height
        crown = trimesh.creation.cone(radius=radius, height=height - base, sections=16)
        crown.apply_translation((0, 0, base))
        trunk_top = base + 0.3
    trunk = trimesh.creation.cylinder(radius=trunk_r, height=trunk_top, sections=8)
    trunk.apply_translation((0, 0, trunk_top / 2))
    parts = [Part(crown, float(albedo), mat.TREE_TINT, smooth=(shape == "sphere")),
             Part(trunk, mat.TRUNK_ALBEDO, mat.TRUNK_TINT)]
    return SceneObject(kind="tree", name="tree", position=tuple(position), yaw=0.0, parts=parts,
                       solid_radius=trunk_r, crown_radius=float(radius), crown_base=float(base),
                       top=float(height))


def building_object(position, size, yaw: float, albedo: float) -> SceneObject:
    l, w, h = size
    box = trimesh.creation.box(extents=(l, w, h))
    box.apply_translation((0, 0, h / 2))
    r = 0.5 * math.hypot(l, w)
    return SceneObject(kind="building", name="building", position=tuple(position), yaw=float(yaw),
                       parts=[Part(box, float(albedo), mat.BUILDING_TINT)], solid_radius=r,
                       crown_radius=r, top=float(h))


# --- placement -------------------------------------------------------------------------------

def _conflict(a: SceneObject, b: SceneObject) -> bool:
    d = math.hypot(a.position[0] - b.position[0], a.position[1] - b.position[1])
    if d < a.solid_radius + b.solid_radius + CLEARANCE_M:
        return True
    if a.kind == "tree" and b.kind == "tree":
        return d < 0.5 * (a.crown_radius + b.crown_radius)   # crowns may overlap a little
    for t, o in ((a, b), (b, a)):
        # Something taller than a canopy's underside must stay clear of the canopy.
        if t.kind == "tree" and d < t.crown_radius + o.solid_radius and o.top > t.crown_base - 0.3:
            return True
    return False


class _Placer:
    def __init__(self, scene_ground: Ground, rng: np.random.Generator, placed: list[SceneObject]):
        self.ground = scene_ground
        self.rng = rng
        self.placed = placed

    def count(self, p: Placement) -> int:
        lo, hi = p.count
        return int(self.rng.integers(lo, hi + 1)) if hi > lo else int(lo)

    def yaw(self, p: Placement) -> float:
        return float(self.rng.uniform(0.0, 2 * math.pi)) if p.yaw is None else p.yaw

    def place(self, make, p: Placement, avoid_runways: bool, source: str) -> None:
        """Draw positions inside p.area until `make(position)` fits; add it to the scene."""
        x0, y0, x1, y1 = p.area
        for _ in range(MAX_TRIES):
            pos = (float(self.rng.uniform(x0, x1)), float(self.rng.uniform(y0, y1)))
            obj = make(pos)
            if avoid_runways and self.ground.distance_to_runways(*pos) < obj.crown_radius + CLEARANCE_M:
                continue
            if any(_conflict(obj, o) for o in self.placed):
                continue
            self.placed.append(obj)
            return
        raise ValueError(f"{source}: {p.where}: cannot place another object inside area "
                         f"{list(p.area)} without overlapping others ({len(self.placed)} placed); "
                         "enlarge the area or lower the count")


def build_scene(scenario: Scenario, seed: int | None = None) -> Scene:
    """Place every object of the scenario; random draws come from `seed` (default: the
    scenario's own). Raises ValueError when random objects cannot be placed."""
    seed = scenario.seed if seed is None else int(seed)
    rng = np.random.default_rng([seed, 1])
    ground = Ground(scenario.ground, scenario.runways, seed)
    app = scenario.appearance
    target_albedo = app.target_albedo_for(ground.mean_albedo)
    objects: list[SceneObject] = []
    placer = _Placer(ground, rng, objects)

    def tex_seed() -> int:
        return int(rng.integers(0, 2**31 - 1))

    def tgt(spec: TargetSpec, pos, yaw, kind):
        return target_object(spec, target_albedo, app.camouflage, pos, yaw, tex_seed(), kind,
                             app.specular, app.shininess)

    def tree_maker(spec: TreeSpec):
        def make(pos):
            return tree_object(pos, float(rng.uniform(*spec.radius)),
                               float(rng.uniform(*spec.height)), spec.shape,
                               float(rng.uniform(*spec.albedo)), rng)
        return make

    def building_maker(spec: BuildingSpec):
        def make(pos):
            size = tuple(float(rng.uniform(*s)) for s in spec.size)
            return building_object(pos, size, placer.yaw(spec.placement), float(rng.uniform(*spec.albedo)))
        return make

    groups = [("building", s) for s in scenario.buildings] + \
             [("target", s) for s in scenario.targets] + \
             [("distractor", s) for s in scenario.distractors] + \
             [("tree", s) for s in scenario.trees]
    # Explicit positions first, so random objects keep clear of them.
    for kind, spec in groups:
        p = spec.placement
        if p.position is None:
            continue
        if kind in ("target", "distractor"):
            objects.append(tgt(spec, p.position, placer.yaw(p), kind))
        elif kind == "tree":
            objects.append(tree_maker(spec)(p.position))
        else:
            objects.append(building_maker(spec)(p.position))
    for kind, spec in groups:
        p = spec.placement
        if p.position is not None:
            continue
        for _ in range(placer.count(p)):
            if kind in ("target", "distractor"):
                yaw = placer.yaw(p)
                placer.place(lambda pos, s=spec, y=yaw, k=kind: tgt(s, pos, y, k), p,
                             avoid_runways=False, source=scenario.source)
            elif kind == "tree":
                placer.place(tree_maker(spec), p, spec.avoid_runways, scenario.source)
            else:
                placer.place(building_maker(spec), p, spec.avoid_runways, scenario.source)
    return Scene(ground=ground, objects=objects, ground_height=scenario.ground_height,
                 models=scenario.models)
