"""The robustness suite's conditions: randomised scenario generators (docs/suite.md).

`condition_scenario(condition, seed, ...)` draws one scene and one short flight over it from a
generator seeded by (seed, condition) and returns it as a scenario document (the dict a scenario
YAML file holds, validated by `scenario_from_dict` like any other), so every drawn scene can be
written out, read and rendered again with `atr simulate`. Same condition and seed, same document.

Common to every condition: 640x480, focal length 500-540 px (other image sizes scale both with
the width: the same views at another resolution), 30-45 m above the ground, one UAV
in a straight line (`frames` frames, 1 Hz, 2-5 m/s), pose noise, 2-5 targets of the targets
file's classes placed where every frame sees them, each with its own albedo and Blinn-Phong
highlight, and domain randomisation of the photometry: exposure gain, gamma, sun elevation and
azimuth, ambient and direct light, sensor noise, blur and vignetting (8-bit output).

- ``thesis``: near-nadir (80-90 deg depression), bright targets on darker procedural ground,
  soft light, sometimes a runway with stripes or a few dark trees; narrow photometric ranges.
- ``oblique``: 55-70 deg depression, the full photometric ranges, a few trees and sometimes a
  runway or a building.
- ``cluttered``: trees (some with light crowns), buildings, a runway with stripes, containers,
  a low sun (long shadows).
- ``dark``: dark targets on light ground (concrete, sand), trees, sometimes a runway.
- ``textured``: a real photograph (gravel, grass or brick) as the ground, bright targets.
"""
from __future__ import annotations

import math

import numpy as np

from atr_ros.core.camera import ground_points, project_world
from atr_ros.core.models import TargetModel
from atr_ros.sim.photos import PHOTOS

#: condition name -> the code mixed into its generator's seed (fixed: changing one changes its scenes)
CONDITION_CODES = {"thesis": 1, "oblique": 2, "cluttered": 3, "dark": 4, "textured": 5}
CONDITIONS = tuple(CONDITION_CODES)
WIDTH, HEIGHT = 640, 480
#: a target's footprint centre stays this many pixels (at 640 px wide) inside every frame
EDGE_MARGIN_PX = 30
#: targets keep this far apart (metres, footprint centres)
TARGET_SPACING_M = 5.0


def _u(rng, lo, hi, digits=4) -> float:
    return round(float(rng.uniform(lo, hi)), digits)


def _log_u(rng, lo, hi, digits=4) -> float:
    return round(float(math.exp(rng.uniform(math.log(lo), math.log(hi)))), digits)


def _photometry(rng, narrow: bool) -> tuple[dict, dict]:
    """(lighting, sensor) sections: the thesis' soft light within narrow ranges, or the suite's
    full domain randomisation."""
    if narrow:
        lighting = {"sun_azimuth_deg": _u(rng, 0, 360, 2), "sun_elevation_deg": _u(rng, 45, 90, 2),
                    "intensity": _u(rng, 0.4, 0.6), "ambient": _u(rng, 0.45, 0.6)}
        sensor = {"gain": _u(rng, 0.85, 1.15), "gamma": _u(rng, 0.9, 1.1),
                  "noise_std": _u(rng, 0.005, 0.015), "blur_sigma_px": _u(rng, 0.4, 0.8),
                  "vignetting": _u(rng, 0.0, 0.15)}
    else:
        lighting = {"sun_azimuth_deg": _u(rng, 0, 360, 2), "sun_elevation_deg": _u(rng, 20, 90, 2),
                    "intensity": _u(rng, 0.3, 0.8), "ambient": _u(rng, 0.25, 0.6)}
        sensor = {"gain": _u(rng, 0.5, 1.5), "gamma": _log_u(rng, 0.6, 1.6),
                  "noise_std": _u(rng, 0.003, 0.03), "blur_sigma_px": _u(rng, 0.3, 1.5),
                  "vignetting": _u(rng, 0.0, 0.4)}
    return lighting, sensor


def _flight(rng, depression: tuple[float, float], frames: int, name: str, size: tuple[int, int]) -> dict:
    f = _u(rng, 500, 540, 2)
    return {"name": name,
            "camera": {"width": size[0], "height": size[1], "rate_hz": 1.0,
                       "hfov_deg": round(math.degrees(2 * math.atan(WIDTH / 2 / f)), 5),
                       "depression_deg": _u(rng, *depression, 2)},
            "trajectory": {"type": "straight", "start": [0.0, 0.0], "heading_deg": _u(rng, 0, 360, 2),
                           "speed": _u(rng, 2.0, 5.0, 2) if frames > 1 else 0.0,
                           "altitude": _u(rng, 30, 45, 2)},
            "pose_noise": {"position_std_m": _u(rng, 0.1, 0.5), "attitude_std_deg": _u(rng, 0.05, 0.3)}}


def _views(uav: dict, frames: int):
    """(camera, true pose) of each frame of the flight, as the simulator renders them."""
    from atr_ros.sim.scenario import scenario_from_dict
    from atr_ros.sim.frames import Simulator
    sc = scenario_from_dict({"frames": frames, "classes": [{"name": "probe", "shape": "sphere", "radius": 1.0}],
                             "uavs": [uav]}, source="<condition>")
    sim = Simulator(sc, 0)
    u = sc.uavs[0]
    return [(sim.cameras[0], sim.true_pose(u, t)) for t in sc.frame_times(u)]


def _in_every_view(views, p: np.ndarray, margin: float) -> bool:
    for cam, pose in views:
        uv, depth, front = project_world(cam, pose, p[None, :])
        if not front[0] or not (margin <= uv[0, 0] <= cam.width - 1 - margin and
                                margin <= uv[0, 1] <= cam.height - 1 - margin):
            return False
    return True


def _view_centre(views) -> tuple[np.ndarray, float]:
    """Ground point of the middle frame's image centre and the ground half-width seen there."""
    cam, pose = views[len(views) // 2]
    pts, ok = ground_points(cam, pose, np.array([[cam.cx, cam.cy], [0.0, cam.cy], [cam.width - 1.0, cam.cy]]))
    if not ok.all():
        raise ValueError("the drawn view does not see the ground")
    return pts[0, :2], 0.5 * float(np.linalg.norm(pts[2, :2] - pts[1, :2]))


def _place_targets(rng, views, models: list[TargetModel], count: int, albedo, highlight) -> list[dict]:
    """`count` targets at ground points every frame sees (EDGE_MARGIN_PX inside the image),
    TARGET_SPACING_M apart; `albedo(rng)` and `highlight(rng)` draw each one's surface."""
    cam, pose = views[0]
    margin = max(2.0, EDGE_MARGIN_PX * cam.width / WIDTH)
    placed: list[np.ndarray] = []
    out = []
    for _ in range(200 * count):
        if len(out) == count:
            break
        uv = np.array([[rng.uniform(margin, cam.width - 1 - margin),
                        rng.uniform(margin, cam.height - 1 - margin)]])
        pts, ok = ground_points(cam, pose, uv)
        if not ok[0]:
            continue
        p = pts[0]
        if any(np.hypot(*(p[:2] - q[:2])) < TARGET_SPACING_M for q in placed):
            continue
        if not _in_every_view(views, p, margin):
            continue
        placed.append(p)
        m = models[int(rng.integers(len(models)))]
        spec, shin = highlight(rng)
        out.append({"class": m.name, "position": [round(float(p[0]), 3), round(float(p[1]), 3)],
                    "yaw_deg": _u(rng, 0, 360, 2), "albedo": albedo(rng),
                    "specular": spec, "shininess": shin})
    return out


def _highlight(strength: float):
    return lambda rng: (_u(rng, 0.0, strength), _log_u(rng, 5.0, 200.0, 2))


def _runway(rng, centre: np.ndarray, half_width_m: float, keys_in_view: bool, beside: bool = False) -> dict:
    """A runway passing near the view centre (with `beside`, off to one side of it); with
    `keys_in_view` its threshold keys are in view."""
    heading = _u(rng, 0, 360, 2)
    length = 300.0
    h = math.radians(heading)
    along, across = np.array([math.sin(h), math.cos(h)]), np.array([math.cos(h), -math.sin(h)])
    shift = (length / 2 - 6.0 - 15.0 + rng.uniform(-12, 12)) if keys_in_view else rng.uniform(-40, 40)
    side = rng.uniform(0.5, 0.9) * rng.choice([-1.0, 1.0]) if beside else rng.uniform(-0.6, 0.6)
    c = centre + along * shift + across * side * half_width_m
    return {"center": [round(float(c[0]), 3), round(float(c[1]), 3)], "length": length,
            "width": _u(rng, 15, 30, 2), "heading_deg": heading, "stripes": True,
            "key_width": _u(rng, 1.5, 2.5, 3)}


def _area(centre: np.ndarray, half: float) -> list[float]:
    return [round(float(centre[0] - half), 2), round(float(centre[1] - half), 2),
            round(float(centre[0] + half), 2), round(float(centre[1] + half), 2)]


def condition_scenario(condition: str, seed: int, models: list[TargetModel], targets_file: str,
                       frames: int = 2, start_time_s: float = 1.7e9, name: str | None = None,
                       size: tuple[int, int] = (WIDTH, HEIGHT)) -> dict:
    """The scenario document of `condition` for `seed` (see the module docstring): one UAV named
    `name` (default s<seed>) flying `frames` frames from `start_time_s`, images of `size`
    (width, height) pixels; classes from `targets_file` (whose models are `models`)."""
    if condition not in CONDITION_CODES:
        raise ValueError(f"unknown condition {condition!r} (known: {', '.join(CONDITIONS)})")
    if seed < 0 or frames < 1:
        raise ValueError(f"seed must be >= 0 and frames >= 1, got seed {seed}, frames {frames}")
    rng = np.random.default_rng([int(seed), CONDITION_CODES[condition], 0xC0D])
    uav_name = name or f"s{seed}"
    narrow = condition == "thesis"
    depression = {"thesis": (80.0, 90.0), "oblique": (55.0, 70.0)}.get(condition, (60.0, 90.0))
    uav = _flight(rng, depression, frames, uav_name, (int(size[0]), int(size[1])))
    views = _views(uav, frames)
    centre, half_width = _view_centre(views)
    lighting, sensor = _photometry(rng, narrow)
    doc: dict = {"name": f"{condition}_{seed}",
                 "description": f"atr suite condition '{condition}', seed {seed} (atr_ros.sim.conditions)",
                 "seed": int(seed) * 16 + CONDITION_CODES[condition], "frames": int(frames),
                 "start_time_s": float(start_time_s), "targets_file": targets_file}
    around = _area(centre, half_width + 25.0)
    runways, trees, buildings, distractors = [], [], [], []
    if condition == "thesis":
        ground = {"material": str(rng.choice(["grass", "soil", "asphalt"])), "albedo": _u(rng, 0.1, 0.3)}
        if rng.random() < 0.4:
            ground["patches"] = {"material": str(rng.choice(["grass", "soil"])), "albedo": _u(rng, 0.1, 0.3),
                                 "coverage": _u(rng, 0.2, 0.4)}
        albedo, highlight = (lambda r: _u(r, 0.75, 0.98)), _highlight(0.2)
        if rng.random() < 0.5:
            runways.append(_runway(rng, centre, half_width, keys_in_view=rng.random() < 0.5))
        n_trees = int(rng.integers(0, 4))
        if n_trees:
            trees.append({"count": n_trees, "area": around, "radius": [1.5, 3.0], "height": [5.0, 9.0],
                          "albedo": [0.05, 0.1]})
    elif condition == "oblique":
        ground = {"material": str(rng.choice(["grass", "soil", "asphalt", "concrete"])), "albedo": _u(rng, 0.1, 0.4)}
        albedo, highlight = (lambda r: _u(r, 0.55, 0.98)), _highlight(0.6)
        if rng.random() < 0.4:
            runways.append(_runway(rng, centre, half_width, keys_in_view=rng.random() < 0.5))
        trees.append({"count": [0, 6], "area": around, "radius": [1.5, 3.5], "height": [5.0, 10.0],
                      "albedo": [0.05, 0.2]})
        if rng.random() < 0.3:
            buildings.append({"count": 1, "area": around})
    elif condition == "cluttered":
        ground = {"material": str(rng.choice(["grass", "soil"])), "albedo": _u(rng, 0.12, 0.3),
                  "patches": {"material": "soil", "coverage": _u(rng, 0.1, 0.4)}}
        albedo, highlight = (lambda r: _u(r, 0.6, 0.98)), _highlight(0.6)
        lighting["sun_elevation_deg"] = _u(rng, 20, 60, 2)
        if rng.random() < 0.8:
            runways.append(_runway(rng, centre, half_width, keys_in_view=rng.random() < 0.6, beside=True))
        trees.append({"count": [8, 25], "area": _area(centre, half_width + 10.0), "radius": [1.5, 4.0], "height": [5.0, 12.0],
                      "albedo": [0.05, 0.3]})
        buildings.append({"count": [1, 3], "area": _area(centre, half_width + 15.0), "albedo": [0.5, 0.85]})
        distractors.append({"model": {"shape": "box", "size": [6.0, 2.4, 2.6]}, "count": [0, 2], "area": around,
                            "albedo": _u(rng, 0.5, 0.9)})
    elif condition == "dark":
        ground = {"material": str(rng.choice(["concrete", "sand"])), "albedo": _u(rng, 0.45, 0.7)}
        albedo, highlight = (lambda r: _u(r, 0.03, 0.2)), _highlight(0.3)
        if rng.random() < 0.3:
            runways.append(_runway(rng, centre, half_width, keys_in_view=rng.random() < 0.5))
        trees.append({"count": [0, 6], "area": around, "radius": [1.5, 3.5], "height": [5.0, 10.0],
                      "albedo": [0.05, 0.15]})
    else:  # textured
        ground = {"photo": {"image": str(rng.choice(PHOTOS, p=[0.5, 0.3, 0.2])),
                            "metres_per_pixel": _u(rng, 0.015, 0.04), "albedo": _u(rng, 0.25, 0.5),
                            "contrast": _u(rng, 0.7, 1.3), "rotation_deg": _u(rng, 0, 360, 2)}}
        albedo, highlight = (lambda r: _u(r, 0.65, 0.95)), _highlight(0.5)
        trees.append({"count": [0, 4], "area": around, "radius": [1.5, 3.5], "height": [5.0, 10.0],
                      "albedo": [0.05, 0.2]})
    doc["targets"] = _place_targets(rng, views, models, int(rng.integers(2, 6)), albedo, highlight)
    doc["ground"] = ground
    for key, v in (("runways", runways), ("trees", trees), ("buildings", buildings), ("distractors", distractors)):
        if v:
            doc[key] = v
    doc["lighting"] = lighting
    doc["sensor"] = sensor
    doc["uavs"] = [uav]
    return doc
