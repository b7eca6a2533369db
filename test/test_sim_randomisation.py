"""The simulator's domain-randomisation keys: real ground photographs, Blinn-Phong highlights,
gamma and vignetting; their validation; the sample bags' bytes when they are absent; several
scenes in one bag."""
import math
import os
from pathlib import Path

import numpy as np
import pytest

from atr_ros.bag.reader import BagReader
from atr_ros.core.camera import CameraPose, PinholeCamera, project_world
from atr_ros.paths import config_path
from atr_ros.sim import load_scenario, simulate
from atr_ros.sim.frames import Simulator
from atr_ros.sim.photos import PhotoTexture, mean_level, photo
from atr_ros.sim.render import Lighting, sun_vector
from atr_ros.sim.scenario import ScenarioError, SensorSpec, scenario_from_dict
from atr_ros.sim.sensor import expose, vignette
from atr_ros.sim.simulator import simulate_scenes

BAGS = Path(__file__).resolve().parents[1] / "bags"
CAM = PinholeCamera.from_fov(160, 120, 60.0)
LIGHT = Lighting(sun=sun_vector(90.0, 60.0), intensity=0.6, ambient=0.4, shadows=False)


def doc(**extra):
    d = {"frames": 1, "uavs": [{"trajectory": {"type": "straight", "start": [0, 0], "altitude": 30}}]}
    d.update(extra)
    return d


@pytest.mark.parametrize("change,message", [
    ({"ground": {"photo": {"image": "sand"}}},
     "bad.yaml: ground.photo.image must be one of gravel, grass, brick, got 'sand'"),
    ({"ground": {"photo": {}}}, "bad.yaml: ground.photo.image is required"),
    ({"ground": {"photo": {"image": "gravel", "metres_per_pixel": 0}}},
     "bad.yaml: ground.photo.metres_per_pixel must be in (0, 1], got 0"),
    ({"ground": {"photo": {"image": "gravel", "albedo": 1.5}}},
     "bad.yaml: ground.photo.albedo must be in [0, 1], got 1.5"),
    ({"ground": {"photo": {"image": "gravel", "contrast": 6}}},
     "bad.yaml: ground.photo.contrast must be in [0, 5], got 6"),
    ({"ground": {"photo": {"image": "gravel", "tile": 2}}}, "bad.yaml: ground.photo.tile is not a known key"),
    ({"ground": {"photo": {"image": "gravel"}, "material": "sand"}},
     "bad.yaml: ground.photo replaces the procedural base texture: give 'photo' or 'material', not both"),
    ({"ground": {"photo": "gravel"}}, "bad.yaml: ground.photo must be a mapping, got str"),
    ({"sensor": {"gamma": 0.1}}, "bad.yaml: sensor.gamma must be in [0.2, 5], got 0.1"),
    ({"sensor": {"vignetting": 1.0}}, "bad.yaml: sensor.vignetting must be in [0, 0.9], got 1"),
    ({"appearance": {"specular": 2}}, "bad.yaml: appearance.specular must be in [0, 1], got 2"),
    ({"appearance": {"shininess": 0.5}}, "bad.yaml: appearance.shininess must be in [1, 1000], got 0.5"),
    ({"targets": [{"class": "box", "position": [0, 0], "specular": -0.1}]},
     "bad.yaml: targets[0].specular must be in [0, 1], got -0.1"),
    ({"targets": [{"class": "box", "position": [0, 0], "shininess": "shiny"}]},
     "bad.yaml: targets[0].shininess must be a number, got 'shiny'"),
    ({"distractors": [{"model": {"shape": "sphere", "radius": 1}, "position": [0, 0], "specular": 3}]},
     "bad.yaml: distractors[0].specular must be in [0, 1], got 3"),
])
def test_new_keys_are_validated_with_one_line(change, message):
    with pytest.raises(ScenarioError) as e:
        scenario_from_dict(doc(**change), source="bad.yaml")
    assert str(e.value).startswith(message)
    assert "\n" not in str(e.value)


def test_new_keys_parse_with_their_values():
    sc = scenario_from_dict(doc(ground={"photo": {"image": "brick", "metres_per_pixel": 0.03, "albedo": 0.4,
                                                  "contrast": 0.5, "rotation_deg": 20}},
                                appearance={"specular": 0.3, "shininess": 50},
                                sensor={"gamma": 1.4, "vignetting": 0.2},
                                targets=[{"class": "box", "position": [0, 0], "specular": 0.7, "shininess": 8}]),
                            source="ok.yaml")
    p = sc.ground.photo
    assert (p.image, p.metres_per_pixel, p.albedo, p.contrast, p.rotation_deg) == ("brick", 0.03, 0.4, 0.5, 20.0)
    assert (sc.appearance.specular, sc.appearance.shininess) == (0.3, 50.0)
    assert (sc.sensor.gamma, sc.sensor.vignetting) == (1.4, 0.2)
    assert (sc.targets[0].specular, sc.targets[0].shininess) == (0.7, 8.0)


@pytest.mark.parametrize("name", ["ci_small", "dark_targets"])
def test_sample_bags_keep_their_bytes(tmp_path, name):
    """Without the new keys a scenario renders exactly as before (the file name is in the bag's
    metadata, so the copy gets the same name)."""
    out = tmp_path / f"{name}.mcap"
    simulate(load_scenario(config_path("scenarios", f"{name}.yaml")), str(out), progress=False)
    assert out.read_bytes() == (BAGS / f"{name}.mcap").read_bytes()


# --- ground photographs ---------------------------------------------------------------------------

def test_photos_are_bundled_grey_images():
    for name in ("gravel", "grass", "brick"):
        img = photo(name)
        assert img.ndim == 2 and img.dtype == np.float32 and 0.0 <= img.min() < img.max() <= 1.0
        assert mean_level(name) == pytest.approx(float(img.mean()), abs=1e-6)


def test_photo_tiles_by_mirroring_without_seams_and_is_exact_at_texel_centres():
    tex = PhotoTexture("gravel", 0.02)
    img = photo("gravel")
    h, w = img.shape
    # texel centre (i, j) of the photo: u = (j + 0.5) * mpp, v = -(i + 0.5) * mpp
    i, j = np.array([0, 5, 100, 511]), np.array([0, 7, 300, 511])
    x, y = (j + 0.5) * 0.02, -(i + 0.5) * 0.02
    assert np.allclose(tex.sample(x, y), img[i, j], atol=1e-6)
    # the mirrored 2 x 2 tile repeats every 2W, 2H photo pixels
    assert np.allclose(tex.sample(x + 2 * w * 0.02, y - 2 * h * 0.02), tex.sample(x, y), atol=1e-5)
    # across the seam at u = W the texture mirrors: u = W - d and u = W + d agree
    d = np.linspace(0.1, 3.0, 7) * 0.02
    assert np.allclose(tex.sample(w * 0.02 - d, y[:1].repeat(7)), tex.sample(w * 0.02 + d, y[:1].repeat(7)), atol=1e-5)


def test_photo_is_averaged_over_each_pixel_footprint():
    """Seen from far (footprint 8 photo pixels) the ground is the photo's local mean, not a
    point sample: the texture's spread drops to about the 8 x 8 box-filtered photo's (a little
    below it: trilinear interpolation averages further), without aliasing."""
    tex = PhotoTexture("gravel", 0.01)
    rng = np.random.default_rng(0)
    x, y = rng.uniform(0, 40, 4000), rng.uniform(-40, 0, 4000)
    point = tex.sample(x, y)
    far = tex.sample(x, y, footprint=0.08)
    img = photo("gravel")
    k = 8
    box = img[: img.shape[0] // k * k, : img.shape[1] // k * k].reshape(img.shape[0] // k, k, -1, k).mean(axis=(1, 3))
    assert point.std() == pytest.approx(img.std(), rel=0.1)
    assert 0.6 * box.std() < far.std() <= box.std() < 0.7 * point.std()
    assert far.mean() == pytest.approx(img.mean(), abs=0.01)


def test_photo_ground_renders_with_its_albedo_and_contrast():
    def ground(contrast):
        sim = Simulator(scenario_from_dict(doc(ground={"photo": {"image": "grass", "metres_per_pixel": 0.05,
                                                                 "albedo": 0.3, "contrast": contrast}}),
                                           source="t.yaml"), seed=0)
        return sim.renderer.render(CAM, CameraPose.looking_down([0, 0, 20.0], 90.0), LIGHT).radiance
    light = LIGHT.ambient + LIGHT.intensity * LIGHT.sun[2]
    flat, full = ground(0.0), ground(1.0)
    assert np.allclose(flat, 0.3 * light, atol=1e-5)
    assert full.mean() == pytest.approx(0.3 * light, abs=0.03)
    assert full.std() > 0.02


def test_appearance_contrast_is_relative_to_the_photo_mean():
    sc = scenario_from_dict(doc(ground={"photo": {"image": "gravel"}}, appearance={"contrast": 0.3},
                                targets=[{"class": "box", "position": [0, 0]}]), source="t.yaml")
    target = Simulator(sc, seed=0).scene.objects[0]
    assert target.parts[0].albedo == pytest.approx(mean_level("gravel") + 0.3, abs=1e-6)


# --- highlights, gamma, vignetting -----------------------------------------------------------------

def _sphere(**target):
    sc = scenario_from_dict(doc(targets=[{"class": "sphere", "position": [0, 0], "albedo": 0.5, **target}],
                                ground={"material": "grass", "variation": 0.0}), source="t.yaml")
    r = Simulator(sc, seed=0).renderer.render(CAM, CameraPose.looking_down([0, 0, 12.0], 90.0), LIGHT)
    return r.radiance, r.object_index == 0


def test_blinn_phong_highlight_adds_a_white_spot_where_the_half_vector_is_normal():
    plain, mask = _sphere()
    shiny, _ = _sphere(specular=0.8, shininess=40)
    assert np.array_equal(plain[~mask], shiny[~mask])          # the ground is untouched
    extra = shiny[mask] - plain[mask]
    assert extra.min() >= 0
    # the peak reaches about strength * intensity (n . h = 1 on the pixel grid, nearly)
    assert extra.max() == pytest.approx(0.8 * LIGHT.intensity, rel=0.1)
    # a sharp highlight: most of the sphere gets almost nothing
    assert np.mean(extra < 0.05 * extra.max()) > 0.5
    zero, _ = _sphere(specular=0.0, shininess=40)
    assert np.array_equal(zero, plain)


def test_gamma_and_vignetting_of_the_sensor():
    radiance = np.full((30, 40), 0.5, np.float32)
    rng = np.random.default_rng(0)
    out = expose(radiance, None, SensorSpec(noise_std=0.0, blur_sigma_px=0.0, gamma=1.6), rng)
    assert np.all(out == round(255 * 0.5 ** 1.6))
    out = expose(radiance, None, SensorSpec(noise_std=0.0, blur_sigma_px=0.0, vignetting=0.4), rng)
    assert out[0, 0] == round(255 * 0.5 * 0.6) and out[15, 20] >= 127
    v = vignette(30, 40, 0.4)
    assert v.max() <= 1.0 and v[0, 0] == pytest.approx(0.6) and v[29, 39] == pytest.approx(0.6)
    assert np.all(np.diff(v[15, 20:]) <= 0)                   # darker towards the edge


# --- several scenes in one bag ------------------------------------------------------------------

def _small(name, start, seed):
    return scenario_from_dict({
        "seed": seed, "frames": 2, "start_time_s": start,
        "targets": [{"class": "box", "position": [0, 0]}],
        "uavs": [{"name": name, "camera": {"width": 64, "height": 48, "rate_hz": 1},
                  "trajectory": {"type": "straight", "start": [0, 0], "altitude": 15}}]}, source=f"{name}.yaml")


def test_several_scenes_in_one_bag(tmp_path):
    scenes = [_small("s1", 100.0, 1), _small("s2", 200.0, 2)]
    a, b = tmp_path / "a.mcap", tmp_path / "b" / "a.mcap"
    b.parent.mkdir()
    summary = simulate_scenes(scenes, str(a), progress=False)
    simulate_scenes(scenes, str(b), progress=False)
    assert a.read_bytes() == b.read_bytes()
    assert summary.frames == 4 and summary.uavs == ["s1", "s2"]
    with BagReader(a) as r:
        assert "/scenario/targets" not in r.topics
        for ns in ("/s1", "/s2"):
            assert r.message_count(f"{ns}/camera/image_raw") == 2
            assert r.message_count(f"{ns}/ground_truth") == 2
    with pytest.raises(ValueError, match=r"s1\.yaml: UAV name\(s\) s1 used by another scenario"):
        simulate_scenes([scenes[0], _small("s1", 300.0, 3)], str(tmp_path / "c.mcap"), progress=False)
    with pytest.raises(ValueError, match=r"s2\.yaml: its first frame .* give it a later start_time_s"):
        simulate_scenes([scenes[0], _small("s2", 100.5, 2)], str(tmp_path / "d.mcap"), progress=False)
    assert not (tmp_path / "c.mcap").exists() and not (tmp_path / "d.mcap").exists()
