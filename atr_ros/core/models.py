"""3-D target models and the targets file (config/targets.yaml).

The thesis (section 2.1) describes each target type by a 3-D polygon that a processor projects
into the UAV's view. Here a model is a trimesh.Trimesh in metres, z up, resting on z = 0 with its
footprint centre at the origin and its length along +x (yaw 0). Built-in models (box, sphere,
cylinder primitives; truck, tank and tractor composed of primitives) need no files; any mesh
trimesh loads can be named with ``mesh:``.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np
import trimesh
import yaml

SHAPES = ("box", "sphere", "cylinder", "mesh", "truck", "tank", "tractor")


def _box(lx, ly, lz, cx=0.0, cy=0.0, z0=0.0):
    m = trimesh.creation.box(extents=(lx, ly, lz))
    m.apply_translation((cx, cy, z0 + lz / 2.0))
    return m


def _cyl(radius, length, axis="z", center=(0, 0, 0), sections=24):
    m = trimesh.creation.cylinder(radius=radius, height=length, sections=sections)
    if axis == "x":
        m.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, (0, 1, 0)))
    elif axis == "y":
        m.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, (1, 0, 0)))
    m.apply_translation(center)
    return m


def truck_mesh() -> trimesh.Trimesh:
    """A 7 m cargo truck: a tall box body behind a lower cab, on six wheels."""
    parts = [
        _box(4.6, 2.4, 2.4, cx=-1.0, z0=0.7),     # cargo box
        _box(1.9, 2.3, 1.7, cx=2.35, z0=0.7),     # cab
        _box(7.0, 2.2, 0.25, cx=0.0, z0=0.5),     # chassis
    ]
    for x in (-2.6, -1.4, 2.4):
        for y in (-1.0, 1.0):
            parts.append(_cyl(0.5, 0.35, "y", (x, y, 0.5)))
    return trimesh.util.concatenate(parts)


def tank_mesh() -> trimesh.Trimesh:
    """A 7 m main battle tank: hull and tracks, a turret and a long gun along +x."""
    parts = [
        _box(6.8, 2.4, 1.0, z0=0.45),                       # hull
        _box(6.6, 0.65, 0.9, cy=1.55, z0=0.0),              # tracks
        _box(6.6, 0.65, 0.9, cy=-1.55, z0=0.0),
        _cyl(1.35, 0.8, "z", (-0.4, 0.0, 1.85)),            # turret
        _cyl(0.12, 4.2, "x", (3.4, 0.0, 1.9)),              # gun, ahead of the turret
    ]
    return trimesh.util.concatenate(parts)


def tractor_mesh() -> trimesh.Trimesh:
    """A farm tractor: small front wheels, large rear wheels, a bonnet and a cab."""
    parts = [
        _box(2.2, 1.0, 0.9, cx=0.9, z0=0.6),      # bonnet / engine
        _box(1.4, 1.5, 1.6, cx=-0.9, z0=0.9),     # cab
        _cyl(0.85, 0.5, "y", (-1.0, 0.95, 0.85)), # rear wheels
        _cyl(0.85, 0.5, "y", (-1.0, -0.95, 0.85)),
        _cyl(0.45, 0.3, "y", (1.5, 0.75, 0.45)),  # front wheels
        _cyl(0.45, 0.3, "y", (1.5, -0.75, 0.45)),
    ]
    return trimesh.util.concatenate(parts)


BUILTIN_MESHES = {"truck": truck_mesh, "tank": tank_mesh, "tractor": tractor_mesh}


@dataclass
class TargetModel:
    """One target class: its mesh, its rotational symmetry and optional thresholds."""

    name: str
    shape: str
    mesh: trimesh.Trimesh
    #: yaw period in radians: templates at theta and theta + symmetry are identical
    #: (2*pi: none; pi: rectangle; pi/2: square box; 0: any yaw, e.g. sphere, upright cylinder).
    symmetry: float
    thresholds: dict | None = None
    params: dict = field(default_factory=dict)

    @property
    def footprint(self) -> tuple[float, float]:
        """(length, width) of the mesh's ground footprint at yaw 0, metres."""
        ext = self.mesh.bounds[1] - self.mesh.bounds[0]
        return float(ext[0]), float(ext[1])

    @property
    def longer_side(self) -> float:
        return max(self.footprint)


def _positive(spec, key, where, n=None):
    v = spec.get(key)
    vals = v if isinstance(v, (list, tuple)) else [v]
    if v is None or (n is not None and len(vals) != n) or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0 for x in vals):
        need = f"a list of {n} positive numbers" if n else "a positive number"
        raise ValueError(f"{where}: '{key}' must be {need}, got {v!r}")
    return [float(x) for x in vals] if n else float(vals[0])


def _thresholds(spec, where):
    th = spec.get("thresholds")
    if th is None:
        return None
    if not isinstance(th, dict) or set(th) - {"t1", "t2"}:
        raise ValueError(f"{where}: 'thresholds' must be a mapping with keys t1 and/or t2, got {th!r}")
    out = {}
    for k, v in th.items():
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not 0.0 <= float(v) <= 1.0:
            raise ValueError(f"{where}: threshold {k} must be a number in [0, 1] (normalised), got {v!r}")
        out[k] = float(v)
    return out


#: mesh formats whose files are text (a binary byte in one means the file is not that format)
TEXT_MESH_FORMATS = {".obj": "OBJ", ".off": "OFF", ".dae": "COLLADA", ".x3d": "X3D", ".gltf": "glTF (JSON)"}
_STL_HEADER, _STL_TRIANGLE = 84, 50


def mesh_file_problem(path: str, error: Exception | None = None) -> str | None:
    """What is wrong with a mesh file, in words, for one that trimesh failed to load (`error`)
    or loaded without a triangle: the file's own layout is checked for the formats whose
    errors trimesh reports poorly (binary and ASCII STL, the text formats), else trimesh's
    error is named. None when the layout shows nothing wrong and there is no error."""
    ext = os.path.splitext(path)[1].lower()
    try:
        size = os.path.getsize(path)
        with open(path, "rb") as f:
            head = f.read(1 << 16)
    except OSError as e:
        return f"cannot read it: {e.strerror or e}"
    if size == 0:
        return "the file is empty"
    if ext == ".stl":
        if not head.lstrip().startswith(b"solid"):
            if size < _STL_HEADER:
                return (f"not an STL file: {size} bytes, shorter than a binary STL's {_STL_HEADER}-byte "
                        "header, and no ASCII 'solid' line")
            n = int.from_bytes(head[80:84], "little")
            want = _STL_HEADER + _STL_TRIANGLE * n
            if want != size:
                return (f"not a valid STL file: as binary STL its header announces {n} triangles "
                        f"({want} bytes) but the file has {size} bytes, and it has no ASCII 'solid' line")
        elif _binary_byte(head) is not None:
            return f"not a valid ASCII STL file: {_binary_byte(head)}"
    elif ext in TEXT_MESH_FORMATS and _binary_byte(head) is not None:
        return f"not a valid {TEXT_MESH_FORMATS[ext]} file (a text format): {_binary_byte(head)}"
    if error is None:
        return None
    if isinstance(error, ImportError):    # trimesh reached for an optional decoder: not its format
        return f"not a valid {ext.lstrip('.').upper() or 'mesh'} file (trimesh could not parse it)"
    return f"{error}".splitlines()[0] if str(error).strip() else type(error).__name__


def _binary_byte(data: bytes) -> str | None:
    """Where `data` stops being text (None: it is UTF-8 text without control bytes)."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        if e.start >= len(data) - 3:          # a character cut by the read limit
            text = data[:e.start].decode("utf-8", errors="ignore")
        else:
            return f"byte {e.start} (0x{data[e.start]:02x}) is not text"
    for i, ch in enumerate(text):
        if ord(ch) < 32 and ch not in "\t\n\r\f\v":
            return f"character {i} (0x{ord(ch):02x}) is a control byte, not text"
    return None


def build_model(spec: dict, base_dir: str = ".", where: str = "target") -> TargetModel:
    """A TargetModel from one entry of the targets file (see the interfaces contract)."""
    if not isinstance(spec, dict):
        raise ValueError(f"{where}: each target must be a mapping, got {spec!r}")
    name = spec.get("name")
    if not isinstance(name, str) or not name:
        raise ValueError(f"{where}: 'name' must be a non-empty string")
    where = f"{where} '{name}'"
    shape = spec.get("shape", "mesh" if "mesh" in spec else None)
    if shape not in SHAPES:
        raise ValueError(f"{where}: 'shape' must be one of {', '.join(SHAPES)}, got {shape!r}")
    params = {}
    if shape == "box":
        lx, ly, lz = _positive(spec, "size", where, 3)
        mesh, params = _box(lx, ly, lz), {"size": [lx, ly, lz]}
        symmetry = math.pi / 2 if abs(lx - ly) < 1e-9 else math.pi
    elif shape == "sphere":
        r = _positive(spec, "radius", where)
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=r)
        mesh.apply_translation((0, 0, r))
        symmetry, params = 0.0, {"radius": r}
    elif shape == "cylinder":
        r, h = _positive(spec, "radius", where), _positive(spec, "height", where)
        mesh = _cyl(r, h, "z", (0, 0, h / 2), sections=48)
        symmetry, params = 0.0, {"radius": r, "height": h}
    elif shape == "mesh":
        path = spec.get("mesh")
        if not isinstance(path, str):
            raise ValueError(f"{where}: shape mesh needs 'mesh: PATH'")
        full = path if os.path.isabs(path) else os.path.join(base_dir, path)
        if not os.path.isfile(full):
            raise ValueError(f"{where}: mesh file not found: {full}")
        try:
            # unprocessed first: trimesh's processing would silently drop NaN vertices and their faces
            mesh = trimesh.load(full, force="mesh", process=False)
        except Exception as e:  # trimesh raises many types for bad files
            raise ValueError(f"{where}: cannot load mesh {full}: {mesh_file_problem(full, e)}") from None
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            problem = mesh_file_problem(full)
            raise ValueError(f"{where}: {full} holds no triangles" + (f": {problem}" if problem else ""))
        if not np.all(np.isfinite(mesh.vertices)):
            raise ValueError(f"{where}: {full} has non-finite vertex coordinates")
        mesh = trimesh.Trimesh(mesh.vertices, mesh.faces, process=True)  # merge duplicate vertices
        scale = spec.get("scale", 1.0)
        if not isinstance(scale, (int, float)) or isinstance(scale, bool) or not math.isfinite(scale) \
                or scale <= 0:
            raise ValueError(f"{where}: 'scale' must be a positive number, got {scale!r}")
        mesh = mesh.copy()
        mesh.apply_scale(float(scale))
        lo, hi = mesh.bounds
        mesh.apply_translation((-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]))  # rest on z = 0
        symmetry, params = 2 * math.pi, {"mesh": full}
    else:
        mesh, symmetry = BUILTIN_MESHES[shape](), 2 * math.pi
    return TargetModel(name=name, shape=shape, mesh=mesh, symmetry=symmetry,
                       thresholds=_thresholds(spec, where), params=params)


def load_targets(path: str) -> list[TargetModel]:
    """The target list of a targets file; list order gives class_id. Raises ValueError naming
    the file and the problem for anything that breaks the contract."""
    try:
        with open(path) as f:
            doc = yaml.safe_load(f)
    except FileNotFoundError:
        raise ValueError(f"{path}: targets file not found") from None
    except yaml.YAMLError as e:
        raise ValueError(f"{path}: not valid YAML: {e}".replace("\n", " ")) from None
    if not isinstance(doc, dict) or not isinstance(doc.get("targets"), list) or not doc["targets"]:
        raise ValueError(f"{path}: expected a mapping with a non-empty list 'targets'")
    base = os.path.dirname(os.path.abspath(path))
    models = [build_model(s, base, where=f"{path}: targets[{i}]") for i, s in enumerate(doc["targets"])]
    names = [m.name for m in models]
    if len(set(names)) != len(names):
        raise ValueError(f"{path}: target names must be unique, got {names}")
    return models
