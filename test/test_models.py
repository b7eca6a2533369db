"""Target models and the targets file (atr_ros.core.models, contract: 'Targets file')."""
import math

import numpy as np
import pytest
import trimesh

from atr_ros.core.models import build_model, load_targets
from atr_ros.paths import config_path


def l_prism(width=1.0, height=1.5, shift=(0.0, 0.0)) -> trimesh.Trimesh:
    """A closed, non-convex L-shaped prism: footprint [0,3]x[0,1] plus [0,1]x[0,2] (4 m^2 at width
    1), moved by `shift` (metres) in x, y."""
    xy = np.array([(0, 0), (3, 0), (3, 1), (1, 1), (1, 2), (0, 2)], float) * width + np.asarray(shift, float)
    verts = np.vstack([np.c_[xy, np.zeros(6)], np.c_[xy, np.full(6, height)]])
    cap = [(0, 1, 2), (0, 2, 3), (0, 3, 4), (0, 4, 5)]
    faces = [(c, b, a) for a, b, c in cap] + [(a + 6, b + 6, c + 6) for a, b, c in cap]
    for i in range(6):
        j = (i + 1) % 6
        faces += [(i, j, j + 6), (i, j + 6, i + 6)]
    mesh = trimesh.Trimesh(verts, faces, process=True)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    return mesh


def write(tmp_path, text, name="targets.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def test_default_targets_file_loads_every_class():
    models = load_targets(config_path("targets.yaml"))
    assert [m.name for m in models] == ["box", "sphere", "truck", "tank", "tractor"]
    for m in models:
        lo, hi = m.mesh.bounds
        assert lo[2] == pytest.approx(0.0, abs=1e-9)                 # rests on the ground
        low = m.mesh.vertices[m.mesh.vertices[:, 2] < 1.0]           # below a tank's overhanging gun
        centre = (low.min(axis=0) + low.max(axis=0)) / 2
        assert abs(centre[0]) < 0.1 and abs(centre[1]) < 1e-6        # footprint centre at the origin
        assert m.thresholds is None                                  # the detector's defaults apply
    by = {m.name: m for m in models}
    assert by["box"].symmetry == pytest.approx(math.pi / 2)          # 2 x 2 footprint
    assert by["sphere"].symmetry == 0.0
    assert by["truck"].symmetry == pytest.approx(2 * math.pi)
    length, width = by["truck"].footprint
    assert length == pytest.approx(7.0) and width == pytest.approx(2.4)
    assert by["tank"].footprint[0] > by["tank"].footprint[1]         # length along +x (yaw 0)
    assert by["sphere"].mesh.bounds[1][2] == pytest.approx(1.6, rel=1e-3)  # centre at z = radius


def test_primitives_and_their_symmetry(tmp_path):
    rect = build_model({"name": "crate", "shape": "box", "size": [4, 2, 1]})
    assert rect.symmetry == pytest.approx(math.pi)
    assert np.allclose(rect.mesh.bounds, [[-2, -1, 0], [2, 1, 1]])
    drum = build_model({"name": "drum", "shape": "cylinder", "radius": 0.7, "height": 1.2})
    assert drum.symmetry == 0.0
    assert np.allclose(drum.mesh.bounds[:, 2], [0, 1.2])
    assert drum.mesh.bounds[1][0] == pytest.approx(0.7)
    ball = build_model({"name": "ball", "shape": "sphere", "radius": 0.5})
    assert ball.mesh.volume == pytest.approx(4 / 3 * math.pi * 0.5 ** 3, rel=0.03)


@pytest.mark.parametrize("text, message", [
    ("targets: [ {name: a, shape: box, size: [1, 2", "not valid YAML"),
    ("just a string", "non-empty list 'targets'"),
    ("targets: []", "non-empty list 'targets'"),
    ("targets:\n  - {name: a, shape: box}", "'size' must be a list of 3 positive numbers"),
    ("targets:\n  - {name: a, shape: box, size: [1, 2]}", "'size' must be a list of 3"),
    ("targets:\n  - {name: a, shape: box, size: [1, 0, 2]}", "'size' must be a list of 3"),
    ("targets:\n  - {name: a, shape: box, size: [1, .nan, 2]}", "'size' must be a list of 3"),
    ("targets:\n  - {name: a, shape: sphere, radius: -1}", "'radius' must be a positive number"),
    ("targets:\n  - {name: a, shape: sphere}", "'radius' must be a positive number"),
    ("targets:\n  - {name: a, shape: cylinder, radius: 1}", "'height' must be a positive number"),
    ("targets:\n  - {name: a, shape: pyramid}", "'shape' must be one of"),
    ("targets:\n  - {shape: box, size: [1, 1, 1]}", "'name' must be a non-empty string"),
    ("targets:\n  - {name: a, mesh: nowhere/truck.stl}", "mesh file not found"),
    ("targets:\n  - {name: a, shape: mesh}", "needs 'mesh: PATH'"),
    ("targets:\n  - {name: a, shape: box, size: [1, 1, 1]}\n  - {name: a, shape: sphere, radius: 1}",
     "target names must be unique"),
    ("targets:\n  - {name: a, shape: box, size: [1, 1, 1], thresholds: {t1: 1.5}}", "threshold t1"),
    ("targets:\n  - {name: a, shape: box, size: [1, 1, 1], thresholds: {t3: 0.5}}", "keys t1 and/or t2"),
    ("targets:\n  - 42", "each target must be a mapping"),
    ("targets:\n  - {name: a, mesh: m.obj, scale: .nan}", "'scale' must be a positive number"),
    ("targets:\n  - {name: a, mesh: m.obj, scale: true}", "'scale' must be a positive number"),
    ("targets:\n  - {name: a, mesh: m.obj, scale: -2}", "'scale' must be a positive number"),
])
def test_every_contract_rule_is_refused_with_a_message_naming_the_file(tmp_path, text, message):
    l_prism().export(str(tmp_path / "m.obj"))   # a valid mesh for the scale rules
    path = write(tmp_path, text)
    with pytest.raises(ValueError) as err:
        load_targets(path)
    assert message in str(err.value)
    assert path in str(err.value)


def test_missing_targets_file_is_named():
    with pytest.raises(ValueError, match="targets file not found"):
        load_targets("/nonexistent/targets.yaml")


def test_corrupt_empty_or_nan_mesh_file_is_refused(tmp_path):
    (tmp_path / "junk.stl").write_bytes(b"solid junk\n facet normal oops\n")
    (tmp_path / "empty.obj").write_text("# no geometry\n")
    # trimesh's default processing would drop the NaN vertex and its faces without a word
    (tmp_path / "nan.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 nan\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    for name in ("junk.stl", "empty.obj", "nan.obj"):
        path = write(tmp_path, f"targets:\n  - {{name: a, mesh: {name}}}")
        with pytest.raises(ValueError) as err:
            load_targets(path)
        assert name in str(err.value) and path in str(err.value)


@pytest.mark.parametrize("ext", ["stl", "obj"])
def test_mesh_file_that_trimesh_loads_is_recentred_and_scaled(tmp_path, ext):
    # an L-shaped prism, off-centre and floating above the ground, in centimetres
    mesh = l_prism(width=100.0, height=150.0)
    mesh.apply_translation((500.0, -800.0, 40.0))
    mesh.export(str(tmp_path / f"ell.{ext}"))
    path = write(tmp_path, f"targets:\n  - {{name: ell, mesh: ell.{ext}, scale: 0.01, "
                           f"thresholds: {{t2: 0.6}}}}\n  - {{name: drum, shape: cylinder, radius: 1, height: 2}}")
    models = load_targets(path)
    ell = models[0]
    assert ell.shape == "mesh" and ell.symmetry == pytest.approx(2 * math.pi)
    assert ell.thresholds == {"t2": 0.6}
    assert np.allclose(ell.mesh.bounds, [[-1.5, -1.0, 0.0], [1.5, 1.0, 1.5]], atol=1e-6)
    assert ell.mesh.volume == pytest.approx(4.0 * 1.5, rel=1e-6)   # 4 m^2 footprint x 1.5 m
    assert models[1].name == "drum"


@pytest.mark.parametrize("name, content, problem", [
    ("cut.stl", b"\x00" * 80 + (12).to_bytes(4, "little") + b"\x01" * 100, "announces 12 triangles (684 bytes) but the file has 184"),
    ("noise.stl", bytes(range(7, 256)) * 2, "no ASCII 'solid' line"),
    ("binary.obj", b"v 0 0 0\n" + bytes(range(128, 256)), "not a valid OBJ file (a text format): byte 8 (0x80) is not text"),
    ("binary.off", b"OFF\n\x00\x01\x02\x03", "not a valid OFF file"),
    ("empty.stl", b"", "the file is empty"),
])
def test_corrupt_mesh_is_named_with_what_is_wrong(tmp_path, name, content, problem):
    (tmp_path / name).write_bytes(content)
    path = write(tmp_path, f"targets:\n  - {{name: a, mesh: {name}}}")
    with pytest.raises(ValueError) as err:
        load_targets(path)
    text = str(err.value)
    assert name in text and problem in text, text
    assert "module" not in text, text
