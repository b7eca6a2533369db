"""Scenario files (config/scenarios/*.yaml): the schema, its defaults and its validation.

A scenario describes a static scene on flat ground (ENU, frame `map`) and the UAVs that film
it. Every problem is reported as one `ScenarioError` (a ValueError) naming the file, the key
and the problem, e.g. ``ch5.yaml: uavs[0].camera.hfov_deg must be in (0, 170), got 200``.
The keys are documented in docs/scenarios.md; in short:

    name, description, seed, start_time_s, frames | duration_s, ground_height, frame_id,
    targets_file | classes,           # the class list (order = class_id); default config/targets.yaml
    ground: {material, albedo, variation, scale_m, patches: {material, ..., coverage, patch_scale_m},
             photo: {image, metres_per_pixel, albedo, contrast, rotation_deg}},
    runways: [{center, length, width, heading_deg, albedo, stripes, stripe_albedo, key_width}],
    targets: [{class, position | count + area, yaw_deg, albedo, camouflage, color, specular, shininess}],
    distractors: [{model: {shape, ...}, position | count + area, yaw_deg, albedo, ...}],
    trees: [{position | count + area, radius, height, shape, albedo, avoid_runways}],
    buildings: [{position | count + area, size, yaw_deg, albedo, avoid_runways}],
    appearance: {polarity, contrast, camouflage, target_albedo, specular, shininess},
    lighting: {sun_azimuth_deg, sun_elevation_deg, intensity, ambient, shadows, flicker_std, drift: {...}},
    sensor: {noise_std, blur_sigma_px, gain, gamma, vignetting, encoding},
    uavs: [{name, camera: {width, height, hfov_deg, rate_hz, depression_deg, yaw_offset_deg | heading_deg},
            trajectory: {type: straight | lawnmower | orbit, ...}, pose_noise: {...}, time_offset_s}]

Angles: `heading_deg` (UAVs, runways, the sun's azimuth) are compass bearings, 0 = north (+y),
90 = east (+x); `yaw_deg` (targets, buildings) is the ENU yaw, counter-clockwise from east, the
`azimuth` of the ground truth. Positions are metres in the world frame.
"""
from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field

import yaml

from atr_ros.core.models import TargetModel, build_model, load_targets
from atr_ros.paths import config_path
from atr_ros.sim import materials as mat
from atr_ros.sim.photos import PHOTOS
from atr_ros.sim.trajectory import Lawnmower, Orbit, Straight, Trajectory
from atr_ros.sim.validate import Node, ScenarioError

ENCODINGS = ("mono8", "rgb8")
DEFAULT_START_TIME_S = 1_700_000_000.0
_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


# --- the parsed scenario ---------------------------------------------------------------------

@dataclass(frozen=True)
class Placement:
    """An explicit `position`, or `count` (a [min, max] range) random positions inside `area`
    ([xmin, ymin, xmax, ymax]); `yaw` in radians (ENU), None = uniformly random."""

    position: tuple[float, float] | None = None
    count: tuple[int, int] = (1, 1)
    area: tuple[float, float, float, float] | None = None
    yaw: float | None = None
    where: str = ""


@dataclass(frozen=True)
class TargetSpec:
    model: TargetModel
    class_id: int                 # -1: a distractor (rendered, not in the ground truth)
    placement: Placement
    albedo: float | None = None   # None: from the appearance settings
    camouflage: float | None = None
    color: tuple[float, float, float] | None = None
    specular: float | None = None     # Blinn-Phong highlight strength; None: the appearance's
    shininess: float | None = None    # Blinn-Phong exponent; None: the appearance's


@dataclass(frozen=True)
class TreeSpec:
    placement: Placement
    radius: tuple[float, float]   # canopy radius, metres (range for random draws)
    height: tuple[float, float]   # total height, metres
    shape: str                    # sphere | cone
    albedo: tuple[float, float]
    avoid_runways: bool = True


@dataclass(frozen=True)
class BuildingSpec:
    placement: Placement
    size: tuple[tuple[float, float], tuple[float, float], tuple[float, float]]  # l, w, h ranges
    albedo: tuple[float, float]
    avoid_runways: bool = True


@dataclass(frozen=True)
class Layer:
    material: str
    albedo: float
    variation: float
    scale_m: float


@dataclass(frozen=True)
class PhotoSpec:
    """A real photograph as the ground (`atr_ros.sim.photos`): reflectance = albedo +
    contrast * (grey level - the photo's mean grey level)."""

    image: str                    # gravel | grass | brick (scikit-image's bundled photographs)
    metres_per_pixel: float
    albedo: float | None = None   # mean reflectance; None: the photo's own mean grey level
    contrast: float = 1.0
    rotation_deg: float = 0.0     # counter-clockwise, about the world origin


@dataclass(frozen=True)
class GroundSpec:
    base: Layer
    patches: Layer | None = None
    coverage: float = 0.0         # fraction of the ground the patches cover
    patch_scale_m: float = 40.0   # size of the patches
    photo: PhotoSpec | None = None  # replaces the base layer's procedural texture


@dataclass(frozen=True)
class RunwaySpec:
    center: tuple[float, float]
    length: float
    width: float
    heading_deg: float
    albedo: float
    stripes: bool
    stripe_albedo: float
    key_width: float = 1.8        # width of each threshold "piano key" (and of the gaps between)


@dataclass(frozen=True)
class AppearanceSpec:
    polarity: str = "bright"      # bright targets on dark ground (the thesis) or dark on light
    contrast: float = 0.8         # target albedo - ground albedo (bright) or the reverse (dark)
    camouflage: float = 0.0       # relative amplitude of the targets' albedo texture
    target_albedo: float | None = None
    specular: float = 0.0         # Blinn-Phong highlight strength of the targets (0: Lambertian only)
    shininess: float = 20.0       # Blinn-Phong exponent (higher: a smaller, sharper highlight)

    def target_albedo_for(self, ground_albedo: float) -> float:
        if self.target_albedo is not None:
            return self.target_albedo
        if self.polarity == "bright":
            return min(1.0, ground_albedo + self.contrast)
        return max(0.02, ground_albedo - self.contrast)


@dataclass(frozen=True)
class LightingSpec:
    sun_azimuth_deg: float = 135.0
    sun_elevation_deg: float = 55.0
    # Soft light by default (high ambient): sunlit tops near white, walls in shade still above
    # mid-grey, as in the thesis' images of white targets on dark ground (section 2.1).
    intensity: float = 0.5
    ambient: float = 0.55
    shadows: bool = True
    flicker_std: float = 0.0              # per-frame relative jitter of the sun's intensity
    drift_azimuth_deg_per_s: float = 0.0
    drift_elevation_deg_per_s: float = 0.0
    drift_intensity_per_s: float = 0.0


@dataclass(frozen=True)
class SensorSpec:
    noise_std: float = 0.01               # Gaussian read noise, grey levels / 255
    blur_sigma_px: float = 0.6            # Gaussian optics blur
    gain: float = 1.0
    gamma: float = 1.0                    # response curve: grey = x ** gamma (x the exposed signal in [0, 1])
    vignetting: float = 0.0               # relative darkening at the image corners (quadratic in radius)
    encoding: str = "mono8"


@dataclass(frozen=True)
class CameraSpec:
    width: int
    height: int
    hfov_deg: float
    rate_hz: float
    depression_deg: float
    yaw_offset_deg: float = 0.0           # camera heading relative to the flight direction
    heading_deg: float | None = None      # fixed compass heading (overrides the offset)


@dataclass(frozen=True)
class PoseNoiseSpec:
    position_std_m: float = 0.0
    attitude_std_deg: float = 0.0


@dataclass(frozen=True)
class UavSpec:
    name: str
    camera: CameraSpec
    trajectory: Trajectory
    pose_noise: PoseNoiseSpec
    time_offset_s: float = 0.0


@dataclass
class Scenario:
    name: str
    source: str
    models: list[TargetModel]
    ground: GroundSpec
    uavs: list[UavSpec]
    description: str = ""
    seed: int = 0
    start_time_ns: int = int(DEFAULT_START_TIME_S * 1e9)
    frames: int | None = None
    duration_s: float | None = None
    ground_height: float = 0.0
    frame_id: str = "map"
    runways: list[RunwaySpec] = field(default_factory=list)
    targets: list[TargetSpec] = field(default_factory=list)
    distractors: list[TargetSpec] = field(default_factory=list)
    trees: list[TreeSpec] = field(default_factory=list)
    buildings: list[BuildingSpec] = field(default_factory=list)
    appearance: AppearanceSpec = field(default_factory=AppearanceSpec)
    lighting: LightingSpec = field(default_factory=LightingSpec)
    sensor: SensorSpec = field(default_factory=SensorSpec)

    def frame_count(self, uav: UavSpec) -> int:
        if self.frames is not None:
            return self.frames
        return max(1, int(math.floor(self.duration_s * uav.camera.rate_hz + 1e-9)))

    def frame_times(self, uav: UavSpec) -> list[float]:
        """Seconds after the start of each of this UAV's frames."""
        return [uav.time_offset_s + k / uav.camera.rate_hz for k in range(self.frame_count(uav))]

    def frame_stamp_ns(self, uav: UavSpec, k: int) -> int:
        return self.start_time_ns + int(round((uav.time_offset_s + k / uav.camera.rate_hz) * 1e9))


# --- parsing ---------------------------------------------------------------------------------

def load_scenario(path: str) -> Scenario:
    """Read and validate a scenario file; raises ScenarioError (a ValueError) naming the file,
    the key and the problem."""
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except FileNotFoundError:
        raise ScenarioError(f"{path}: scenario file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ScenarioError(f"{path}: cannot read scenario file: {e}") from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as e:
        msg = " ".join(str(e).split())
        raise ScenarioError(f"{path}: not valid YAML: {msg}") from None
    if doc is None:
        raise ScenarioError(f"{path}: the scenario file is empty")
    name = os.path.splitext(os.path.basename(path))[0]
    return scenario_from_dict(doc, source=path, base_dir=os.path.dirname(os.path.abspath(path)),
                              default_name=name)


def scenario_from_dict(doc, source: str = "<scenario>", base_dir: str = ".",
                       default_name: str = "scenario") -> Scenario:
    """Validate a parsed scenario document (see the module docstring for the keys)."""
    root = Node(doc, "", source)
    name = root.string("name", default_name)
    description = root.raw("description", "")
    if not isinstance(description, str):
        raise root.key_error("description", "must be a string")
    seed = root.number("seed", 0, lo=0, integer=True)
    start = root.number("start_time_s", DEFAULT_START_TIME_S, lo=0.0)
    frames = root.number("frames", None, lo=1, integer=True)
    duration = root.number("duration_s", None, lo=0.0, lo_open=True)
    if frames is None and duration is None:
        raise root.error("needs 'frames' (frames per UAV) or 'duration_s'")
    if frames is not None and duration is not None:
        raise root.error("must give 'frames' or 'duration_s', not both")
    ground_height = root.number("ground_height", 0.0)
    frame_id = root.string("frame_id", "map")

    models = _classes(root, base_dir)
    ground = _ground(root.child("ground"))
    appearance = _appearance(root.child("appearance"))
    lighting = _lighting(root.child("lighting"))
    sensor = _sensor(root.child("sensor"))
    runways = [_runway(n) for n in root.items("runways")]
    by_name = {m.name: i for i, m in enumerate(models)}
    targets = [_target(n, models, by_name) for n in root.items("targets")]
    distractors = [_distractor(n, base_dir, i) for i, n in enumerate(root.items("distractors"))]
    trees = [_tree(n) for n in root.items("trees")]
    buildings = [_building(n) for n in root.items("buildings")]
    uavs = [_uav(n, i) for i, n in enumerate(root.items("uavs", required=True, min_len=1))]
    names = [u.name for u in uavs]
    if len(set(names)) != len(names):
        raise root.key_error("uavs", f"names must be unique, got {names}")
    root.finish()
    return Scenario(name=name, source=source, models=models, ground=ground, uavs=uavs,
                    description=description, seed=seed, start_time_ns=int(round(start * 1e9)),
                    frames=frames, duration_s=duration, ground_height=ground_height,
                    frame_id=frame_id, runways=runways, targets=targets, distractors=distractors,
                    trees=trees, buildings=buildings, appearance=appearance, lighting=lighting,
                    sensor=sensor)


def _classes(root: Node, base_dir: str) -> list[TargetModel]:
    if root.has("targets_file") and root.has("classes"):
        raise root.error("must give 'targets_file' or 'classes', not both")
    if root.has("classes"):
        specs = root.raw("classes")
        if not isinstance(specs, list) or not specs:
            raise root.key_error("classes", "must be a non-empty list of target specs")
        try:
            models = [build_model(s, base_dir, where=f"{root.source}: classes[{i}]")
                      for i, s in enumerate(specs)]
        except ValueError as e:
            raise ScenarioError(str(e)) from None
        names = [m.name for m in models]
        if len(set(names)) != len(names):
            raise root.key_error("classes", f"names must be unique, got {names}")
        return models
    path = root.string("targets_file", "") if root.has("targets_file") else ""
    if not path:
        full = config_path("targets.yaml")
    elif os.path.isabs(path):
        full = path
    else:
        full = os.path.join(base_dir, path)
        if not os.path.isfile(full) and os.path.isfile(config_path(path)):
            full = config_path(path)
    try:
        return load_targets(full)
    except ValueError as e:
        raise ScenarioError(f"{root.source}: targets_file: {e}") from None


def _layer(n: Node, default_material: str) -> Layer:
    material = n.string("material", default_material, choices=tuple(mat.MATERIALS))
    d = mat.MATERIALS[material]
    return Layer(material=material,
                 albedo=n.number("albedo", d.albedo, lo=0.0, hi=1.0),
                 variation=n.number("variation", d.variation, lo=0.0, hi=0.5),
                 scale_m=n.number("scale_m", d.scale_m, lo=0.0, lo_open=True))


def _photo(n: Node) -> PhotoSpec:
    spec = PhotoSpec(image=n.string("image", choices=PHOTOS),
                     metres_per_pixel=n.number("metres_per_pixel", 0.02, lo=0.0, lo_open=True, hi=1.0),
                     albedo=n.number("albedo", None, lo=0.0, hi=1.0),
                     contrast=n.number("contrast", 1.0, lo=0.0, hi=5.0),
                     rotation_deg=n.number("rotation_deg", 0.0))
    n.finish()
    return spec


def _ground(n: Node) -> GroundSpec:
    photo = None
    if n.has("photo"):
        for key in ("material", "variation", "scale_m", "albedo"):
            if n.has(key):
                raise n.key_error("photo", f"replaces the procedural base texture: give 'photo' or '{key}', not both")
        photo = _photo(n.child("photo"))
    else:
        n.raw("photo", None)
    base = _layer(n, "grass")
    patches = None
    coverage, patch_scale = 0.0, 40.0
    if n.has("patches"):
        p = n.child("patches")
        patches = _layer(p, "soil")
        coverage = p.number("coverage", 0.3, lo=0.0, hi=1.0)
        patch_scale = p.number("patch_scale_m", 40.0, lo=0.0, lo_open=True)
        p.finish()
    else:
        n.raw("patches", None)
    n.finish()
    return GroundSpec(base=base, patches=patches, coverage=coverage, patch_scale_m=patch_scale, photo=photo)


def _appearance(n: Node) -> AppearanceSpec:
    a = AppearanceSpec(polarity=n.string("polarity", "bright", choices=("bright", "dark")),
                       contrast=n.number("contrast", 0.8, lo=0.0, hi=1.0),
                       camouflage=n.number("camouflage", 0.0, lo=0.0, hi=1.0),
                       target_albedo=n.number("target_albedo", None, lo=0.0, hi=1.0),
                       specular=n.number("specular", 0.0, lo=0.0, hi=1.0),
                       shininess=n.number("shininess", 20.0, lo=1.0, hi=1000.0))
    n.finish()
    return a


def _lighting(n: Node) -> LightingSpec:
    drift = n.child("drift")
    spec = LightingSpec(
        sun_azimuth_deg=n.number("sun_azimuth_deg", 135.0),
        sun_elevation_deg=n.number("sun_elevation_deg", 55.0, lo=0.0, hi=90.0, lo_open=True),
        intensity=n.number("intensity", 0.5, lo=0.0, hi=2.0),
        ambient=n.number("ambient", 0.55, lo=0.0, hi=1.0),
        shadows=n.boolean("shadows", True),
        flicker_std=n.number("flicker_std", 0.0, lo=0.0, hi=0.5),
        drift_azimuth_deg_per_s=drift.number("azimuth_deg_per_s", 0.0),
        drift_elevation_deg_per_s=drift.number("elevation_deg_per_s", 0.0),
        drift_intensity_per_s=drift.number("intensity_per_s", 0.0))
    drift.finish()
    n.finish()
    return spec


def _sensor(n: Node) -> SensorSpec:
    s = SensorSpec(noise_std=n.number("noise_std", 0.01, lo=0.0, hi=0.5),
                   blur_sigma_px=n.number("blur_sigma_px", 0.6, lo=0.0, hi=10.0),
                   gain=n.number("gain", 1.0, lo=0.0, lo_open=True, hi=10.0),
                   gamma=n.number("gamma", 1.0, lo=0.2, hi=5.0),
                   vignetting=n.number("vignetting", 0.0, lo=0.0, hi=0.9),
                   encoding=n.string("encoding", "mono8", choices=ENCODINGS))
    n.finish()
    return s


def _runway(n: Node) -> RunwaySpec:
    r = RunwaySpec(center=n.vector("center", 2),
                   length=n.number("length", lo=0.0, lo_open=True),
                   width=n.number("width", lo=0.0, lo_open=True),
                   heading_deg=n.number("heading_deg", 90.0),
                   albedo=n.number("albedo", mat.MATERIALS["asphalt"].albedo, lo=0.0, hi=1.0),
                   stripes=n.boolean("stripes", True),
                   stripe_albedo=n.number("stripe_albedo", mat.STRIPE_ALBEDO, lo=0.0, hi=1.0),
                   key_width=n.number("key_width", 1.8, lo=0.2, hi=20.0))
    n.finish()
    return r


def _placement(n: Node) -> Placement:
    yaw = n.number("yaw_deg", None)
    yaw = None if yaw is None else math.radians(yaw)
    if n.has("position"):
        if n.has("count") or n.has("area"):
            raise n.error("must give 'position' or 'count' with 'area', not both")
        return Placement(position=n.vector("position", 2), yaw=yaw, where=n.path)
    if n.has("count"):
        count = n.span("count", lo=0, integer=True)
        area = n.vector("area", 4)
        if not (area[0] < area[2] and area[1] < area[3]):
            raise n.key_error("area", f"must be [xmin, ymin, xmax, ymax] with min < max, got {list(area)}")
        return Placement(count=(int(count[0]), int(count[1])), area=area, yaw=yaw, where=n.path)
    raise n.error("needs 'position: [x, y]' or 'count' with 'area: [xmin, ymin, xmax, ymax]'")


def _color(n: Node):
    c = n.vector("color", 3, None, lo=0.0, hi=1.0)
    return None if c is None else mat.unit_luma(c)


def _highlight(n: Node) -> dict:
    return {"specular": n.number("specular", None, lo=0.0, hi=1.0),
            "shininess": n.number("shininess", None, lo=1.0, hi=1000.0)}


def _target(n: Node, models, by_name) -> TargetSpec:
    cls = n.string("class")
    if cls not in by_name:
        raise n.key_error("class", f"must name one of the classes ({', '.join(by_name)}), got {cls!r}")
    spec = TargetSpec(model=models[by_name[cls]], class_id=by_name[cls], placement=_placement(n),
                      albedo=n.number("albedo", None, lo=0.0, hi=1.0),
                      camouflage=n.number("camouflage", None, lo=0.0, hi=1.0),
                      color=_color(n), **_highlight(n))
    n.finish()
    return spec


def _distractor(n: Node, base_dir: str, i: int) -> TargetSpec:
    model_spec = n.raw("model")
    if isinstance(model_spec, dict) and "name" not in model_spec:
        model_spec = {**model_spec, "name": f"distractor{i}"}
    try:
        model = build_model(model_spec, base_dir, where=f"{n.source}: {n.key_path('model')}")
    except ValueError as e:
        raise ScenarioError(str(e)) from None
    spec = TargetSpec(model=model, class_id=-1, placement=_placement(n),
                      albedo=n.number("albedo", None, lo=0.0, hi=1.0),
                      camouflage=n.number("camouflage", None, lo=0.0, hi=1.0),
                      color=_color(n), **_highlight(n))
    n.finish()
    return spec


def _tree(n: Node) -> TreeSpec:
    radius = n.span("radius", (2.5, 2.5), lo=0.1, hi=50.0)
    height = n.span("height", (7.0, 7.0), lo=0.5, hi=100.0)
    if height[0] <= radius[1]:
        raise n.key_error("height", f"must exceed the canopy radius ({radius[1]:g} m), got {height[0]:g}")
    spec = TreeSpec(placement=_placement(n), radius=radius, height=height,
                    shape=n.string("shape", "sphere", choices=("sphere", "cone")),
                    albedo=n.span("albedo", (mat.TREE_ALBEDO, mat.TREE_ALBEDO), lo=0.0, hi=1.0),
                    avoid_runways=n.boolean("avoid_runways", True))
    n.finish()
    return spec


def _building(n: Node) -> BuildingSpec:
    v = n.raw("size", [[12.0, 25.0], [10.0, 20.0], [5.0, 10.0]])
    p = n.key_path("size")
    if not isinstance(v, (list, tuple)) or len(v) != 3:
        raise n.error(f"must be [length, width, height], each a number or a [min, max] pair, got {v!r}", p)
    sub = Node({"l": v[0], "w": v[1], "h": v[2]}, p, n.source)
    size = (sub.span("l", lo=0.1, lo_open=True), sub.span("w", lo=0.1, lo_open=True),
            sub.span("h", lo=0.1, lo_open=True))
    spec = BuildingSpec(placement=_placement(n), size=size,
                        albedo=n.span("albedo", (mat.BUILDING_ALBEDO, mat.BUILDING_ALBEDO), lo=0.0, hi=1.0),
                        avoid_runways=n.boolean("avoid_runways", True))
    n.finish()
    return spec


def _camera(n: Node) -> CameraSpec:
    if n.has("heading_deg") and n.has("yaw_offset_deg"):
        raise n.error("must give 'heading_deg' or 'yaw_offset_deg', not both")
    cam = CameraSpec(width=n.number("width", 640, lo=8, hi=8192, integer=True),
                     height=n.number("height", 480, lo=8, hi=8192, integer=True),
                     hfov_deg=n.number("hfov_deg", 60.0, lo=0.0, hi=170.0, lo_open=True, hi_open=True),
                     rate_hz=n.number("rate_hz", 2.0, lo=0.0, hi=1000.0, lo_open=True),
                     depression_deg=n.number("depression_deg", float("nan"), lo=1.0, hi=90.0),
                     yaw_offset_deg=n.number("yaw_offset_deg", 0.0),
                     heading_deg=n.number("heading_deg", None))
    n.finish()
    return cam


def _trajectory(n: Node) -> Trajectory:
    kind = n.string("type", choices=("straight", "lawnmower", "orbit"))
    alt = n.number("altitude", lo=0.0, lo_open=True)
    if kind == "straight":
        t = Straight(start=n.vector("start", 2), heading_deg=n.number("heading_deg", 90.0),
                     speed=n.number("speed", 0.0, lo=0.0), altitude=alt)
    elif kind == "lawnmower":
        t = Lawnmower(origin=n.vector("origin", 2), heading_deg=n.number("heading_deg", 90.0),
                      leg_length=n.number("leg_length", lo=0.0, lo_open=True),
                      spacing=n.number("spacing", lo=0.0, lo_open=True),
                      legs=n.number("legs", 2, lo=1, integer=True),
                      speed=n.number("speed", lo=0.0, lo_open=True), altitude=alt,
                      turn=n.string("turn", "right", choices=("right", "left")))
    else:
        t = Orbit(center=n.vector("center", 2), radius=n.number("radius", lo=0.0, lo_open=True),
                  altitude=alt, speed=n.number("speed", lo=0.0, lo_open=True),
                  clockwise=n.boolean("clockwise", False),
                  start_bearing_deg=n.number("start_bearing_deg", 180.0),
                  look=n.string("look", "center", choices=("center", "forward")))
    n.finish()
    return t


def _uav(n: Node, i: int) -> UavSpec:
    name = n.string("name", f"uav{i + 1}")
    if not _NAME_RE.match(name):
        raise n.key_error("name", f"must be a ROS name (letters, digits, underscores; a letter first), got {name!r}")
    camera = _camera(n.child("camera"))
    trajectory = _trajectory(n.child("trajectory", required=True))
    if math.isnan(camera.depression_deg):
        auto = trajectory.auto_depression_deg if isinstance(trajectory, Orbit) and trajectory.look == "center" else 90.0
        camera = CameraSpec(**{**camera.__dict__, "depression_deg": auto})
    pn = n.child("pose_noise")
    noise = PoseNoiseSpec(position_std_m=pn.number("position_std_m", 0.0, lo=0.0, hi=100.0),
                          attitude_std_deg=pn.number("attitude_std_deg", 0.0, lo=0.0, hi=30.0))
    pn.finish()
    uav = UavSpec(name=name, camera=camera, trajectory=trajectory, pose_noise=noise,
                  time_offset_s=n.number("time_offset_s", 0.0, lo=0.0))
    n.finish()
    return uav
