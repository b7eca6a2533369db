"""The package's layers: data flows one way, a lower layer never imports a higher one.

Read from the source (every import statement, at any depth, including imports inside
functions), so a lazy upward import is caught as well as a top-level one.
"""
from __future__ import annotations

import ast
import os

import pytest

ROOT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "atr_ros")

#: what each part of the package may import of the package (leaf modules import nothing of it)
ALLOWED = {
    "paths": set(),
    "outputs": set(),
    "core": {"core"},
    "interfaces": {"core", "interfaces"},
    "bag": {"core", "interfaces", "bag", "outputs", "paths"},
    "sim": {"core", "interfaces", "bag", "sim", "outputs", "paths"},
    "baselines": {"core", "interfaces", "bag", "sim", "baselines", "outputs", "paths"},
    "nodes": {"core", "interfaces", "nodes", "paths"},
    "tools": {"core", "interfaces", "bag", "sim", "baselines", "nodes", "tools", "outputs", "paths"},
    "cli": set(),          # dispatches by module name only, so `atr --help` stays cheap
    "__init__": set(),
}
#: third-party packages that belong to ROS: the core must stay importable without them
ROS_PACKAGES = {"rclpy", "rcl_interfaces", "builtin_interfaces", "std_msgs", "sensor_msgs", "geometry_msgs",
                "visualization_msgs", "diagnostic_msgs", "rosidl_parser", "rosidl_runtime_py",
                "ament_index_python", "mcap_ros2"}


def _modules():
    for folder, _, files in os.walk(ROOT):
        for name in files:
            if name.endswith(".py"):
                path = os.path.join(folder, name)
                rel = os.path.relpath(path, ROOT)
                part = rel.split(os.sep)[0].removesuffix(".py")
                yield rel, part, path


def _imports(path: str):
    tree = ast.parse(open(path).read(), path)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.lineno, node.module


def test_every_module_belongs_to_a_known_layer():
    unknown = sorted({part for _, part, _ in _modules()} - set(ALLOWED))
    assert not unknown, f"add these parts of atr_ros to the layer table: {unknown}"


@pytest.mark.parametrize("rel,part,path", sorted(_modules()), ids=lambda v: v if isinstance(v, str) else "")
def test_imports_follow_the_layers(rel, part, path):
    bad = []
    for line, module in _imports(path):
        top = module.split(".")
        if top[0] == "atr_ros" and len(top) > 1:
            target = top[1]
            if target not in ALLOWED[part]:
                bad.append(f"{rel}:{line} imports {module} ({part} may import {sorted(ALLOWED[part]) or 'nothing'})")
        elif part == "core" and top[0] in ROS_PACKAGES:
            bad.append(f"{rel}:{line} imports {module}: the core is pure numpy/scipy, no ROS")
    assert not bad, "\n".join(bad)


def test_the_layer_check_catches_an_upward_import(tmp_path):
    """The check itself: a core module importing a node module is reported."""
    f = tmp_path / "bad.py"
    f.write_text("def f():\n    from atr_ros.nodes.detector import DetectorNode\n    import rclpy\n")
    found = [m for _, m in _imports(str(f))]
    assert found == ["atr_ros.nodes.detector", "rclpy"]
