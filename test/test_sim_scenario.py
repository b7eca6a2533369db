"""Scenario files: the shipped thesis scenarios load, bad ones are refused with one clear line,
and trajectories fly where they should."""
import glob
import math
import os

import numpy as np
import pytest
import yaml

from atr_ros.paths import config_path
from atr_ros.sim.frames import Simulator
from atr_ros.sim.scenario import ScenarioError, load_scenario, scenario_from_dict
from atr_ros.sim.scene import build_scene
from atr_ros.sim.trajectory import Lawnmower, Orbit, Straight

SCENARIOS = sorted(glob.glob(config_path("scenarios", "*.yaml")))
THESIS = {"single_box", "boxes_stripe", "spheres_truck", "tank_tree", "ch5_four_frames", "swarm3",
          "ci_small"}


def minimal(**extra):
    doc = {"frames": 1, "uavs": [{"trajectory": {"type": "straight", "start": [0, 0], "altitude": 30}}]}
    doc.update(extra)
    return doc


def test_every_thesis_scenario_exists_and_builds():
    names = {os.path.splitext(os.path.basename(p))[0] for p in SCENARIOS}
    assert THESIS <= names
    for path in SCENARIOS:
        sc = load_scenario(path)
        scene = build_scene(sc)
        assert sc.description and scene.targets, path
        # Every target rests on the ground inside the scene.
        for _, o in scene.targets:
            assert 0 <= o.class_id < len(sc.models)


def test_random_placement_is_seeded_and_collision_free():
    sc = load_scenario(config_path("scenarios", "swarm3.yaml"))
    a, b, c = build_scene(sc, 11), build_scene(sc, 11), build_scene(sc, 12)
    pos = lambda s: [(o.kind, o.position, o.yaw) for o in s.objects]
    assert pos(a) == pos(b) and pos(a) != pos(c)
    assert len([o for o in a.objects if o.kind == "tree"]) == 34
    solids = [o for o in a.objects if o.kind in ("target", "distractor", "building")]
    for i, p in enumerate(solids):
        for q in solids[i + 1:]:
            d = math.dist(p.position, q.position)
            assert d >= p.solid_radius + q.solid_radius, (p.name, q.name)
    # Trees keep off the runway (y in [-67, -37]).
    for o in a.objects:
        if o.kind == "tree":
            assert not (-67 - o.crown_radius < o.position[1] < -37 + o.crown_radius)


@pytest.mark.parametrize("change,message", [
    ({"uavs": [{"camera": {"hfov_deg": 200}, "trajectory": {"type": "straight", "start": [0, 0], "altitude": 30}}]},
     "bad.yaml: uavs[0].camera.hfov_deg must be in (0, 170), got 200"),
    ({"uavs": [{"trajectory": {"type": "spiral", "altitude": 30}}]},
     "bad.yaml: uavs[0].trajectory.type must be one of straight, lawnmower, orbit, got 'spiral'"),
    ({"uavs": [{"trajectory": {"type": "straight", "start": [0, 0]}}]},
     "bad.yaml: uavs[0].trajectory.altitude is required"),
    ({"uavs": [{"trajectory": {"type": "straight", "start": [0, 0], "altitude": -3}}]},
     "bad.yaml: uavs[0].trajectory.altitude must be in (0, inf], got -3"),
    ({"uavs": []}, "bad.yaml: uavs must have at least 1 entry"),
    ({"targets": [{"class": "rocket", "position": [0, 0]}]},
     "bad.yaml: targets[0].class must name one of the classes (box, sphere, truck, tank, tractor), got 'rocket'"),
    ({"targets": [{"class": "box"}]},
     "bad.yaml: targets[0] needs 'position: [x, y]' or 'count' with 'area: [xmin, ymin, xmax, ymax]'"),
    ({"targets": [{"class": "box", "count": 2, "area": [5, 0, 1, 3]}]},
     "bad.yaml: targets[0].area must be [xmin, ymin, xmax, ymax] with min < max"),
    ({"targets": [{"class": "box", "position": [0, float("nan")]}]},
     "bad.yaml: targets[0].position[1] must be a number, got nan"),
    ({"sensor": {"encoding": "bgr16"}}, "bad.yaml: sensor.encoding must be one of mono8, rgb8, got 'bgr16'"),
    ({"sensor": {"noise": 0.1}}, "bad.yaml: sensor.noise is not a known key"),
    ({"lighting": {"sun_elevation_deg": 0}}, "bad.yaml: lighting.sun_elevation_deg must be in (0, 90], got 0"),
    ({"trees": [{"position": [0, 0], "radius": 3, "height": 2}]},
     "bad.yaml: trees[0].height must exceed the canopy radius (3 m), got 2"),
    ({"duration_s": 3}, "bad.yaml: document must give 'frames' or 'duration_s', not both"),
    ({"frames": 0}, "bad.yaml: frames must be in [1, inf], got 0"),
    ({"classes": [{"name": "blob", "shape": "sphere"}]}, "bad.yaml: classes[0] 'blob': 'radius' must be a positive number"),
    ({"targets_file": "nowhere.yaml"}, "bad.yaml: targets_file: "),
    ({"colour": "red"}, "bad.yaml: colour is not a known key"),
])
def test_bad_scenarios_are_refused_naming_file_key_and_problem(change, message):
    doc = minimal(**change)
    with pytest.raises(ScenarioError) as e:
        scenario_from_dict(doc, source="bad.yaml")
    assert str(e.value).startswith(message)
    assert "\n" not in str(e.value)


def test_unplaceable_random_objects_are_refused():
    sc = scenario_from_dict(minimal(targets=[{"class": "truck", "count": 40, "area": [0, 0, 10, 10]}]),
                            source="crowded.yaml")
    with pytest.raises(ValueError, match=r"crowded.yaml: targets\[0\]: cannot place another object"):
        build_scene(sc)


def test_file_errors_name_the_file(tmp_path):
    with pytest.raises(ScenarioError, match="missing.yaml: scenario file not found"):
        load_scenario(str(tmp_path / "missing.yaml"))
    bad = tmp_path / "broken.yaml"
    bad.write_text("uavs: [1, 2\n")
    with pytest.raises(ScenarioError, match="broken.yaml: not valid YAML"):
        load_scenario(str(bad))
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    with pytest.raises(ScenarioError, match="empty.yaml: the scenario file is empty"):
        load_scenario(str(empty))
    # Relative targets files resolve beside the scenario.
    (tmp_path / "mine.yaml").write_text(yaml.safe_dump(
        {"targets": [{"name": "drum", "shape": "cylinder", "radius": 0.7, "height": 1.2}]}))
    ok = tmp_path / "ok.yaml"
    ok.write_text(yaml.safe_dump(minimal(targets_file="mine.yaml", targets=[{"class": "drum", "position": [0, 0]}])))
    assert [m.name for m in load_scenario(str(ok)).models] == ["drum"]


def test_frame_schedule_and_stamps():
    sc = load_scenario(config_path("scenarios", "swarm3.yaml"))
    assert [sc.frame_count(u) for u in sc.uavs] == [30, 30, 30]
    stamps = [sc.frame_stamp_ns(sc.uavs[1], k) for k in range(3)]
    assert stamps[0] == sc.start_time_ns + 110_000_000
    assert np.diff(stamps).tolist() == [333_333_333, 333_333_334]


def test_trajectories_fly_where_they_should():
    s = Straight(start=(1, 2), heading_deg=90, speed=4, altitude=50)
    p, h = s.state(2.5)
    assert np.allclose(p, [11, 2, 50]) and h == 90
    lm = Lawnmower(origin=(0, 0), heading_deg=0, leg_length=100, spacing=20, legs=3, speed=10, altitude=40)
    assert np.allclose(lm.state(5)[0], [0, 50, 40]) and lm.state(5)[1] == pytest.approx(0)
    assert np.allclose(lm.state(11)[0], [10, 100, 40]) and lm.state(11)[1] == pytest.approx(90)
    assert np.allclose(lm.state(17)[0], [20, 50, 40]) and lm.state(17)[1] == pytest.approx(180)
    assert np.allclose(lm.state(26)[0], [40, 20, 40])       # last leg, going north again
    o = Orbit(center=(5, 5), radius=30, altitude=60, speed=15, start_bearing_deg=180)
    for t in (0, 1, 3.3, 10):
        p, h = o.state(t)
        assert math.hypot(p[0] - 5, p[1] - 5) == pytest.approx(30)
        # look='center': the heading points from the UAV to the orbit centre
        bearing = math.degrees(math.atan2(5 - p[0], 5 - p[1]))
        assert (bearing - h + 180) % 360 - 180 == pytest.approx(0, abs=1e-9)
    # Counter-clockwise seen from above, starting south of the centre: first moves east.
    assert o.state(0.1)[0][0] > 5


def test_orbit_camera_looks_at_the_orbit_centre():
    doc = minimal(uavs=[{"camera": {"width": 160, "height": 120},
                         "trajectory": {"type": "orbit", "center": [10, -4], "radius": 40, "altitude": 30, "speed": 12}}])
    sc = scenario_from_dict(doc, source="orbit.yaml")
    sim = Simulator(sc, 0)
    from atr_ros.core.camera import project_world
    for t in (0.0, 2.0, 7.5):
        pose = sim.true_pose(sc.uavs[0], t)
        uv = project_world(sim.cameras[0], pose, np.array([[10, -4, 0.0]]))[0][0]
        assert np.allclose(uv, [79.5, 59.5], atol=1e-6)
