"""package.xml declares valid rosdep keys for everything atr_ros imports, and nothing else.

Valid: each key is defined by ros/rosdistro, checked against the entries recorded in
test/data/rosdep/rosdistro_keys.yaml with the rosdistro commit they were copied from: a system
or pip key of rosdep/python.yaml that resolves on Ubuntu (the platform of Jazzy's binaries), or
a ROS package released into jazzy/distribution.yaml. Complete: every third-party import of the
package (at any depth, read from the source) maps to a declared key, the launch files' needs
too. Used: every declared key is such an import's, a launch file's or a test's. The pins of
requirements.txt hold nothing that nothing imports."""
from __future__ import annotations

import ast
import os
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
DATA = yaml.safe_load((REPO / "test" / "data" / "rosdep" / "rosdistro_keys.yaml").read_text())

#: import name -> the rosdep key that installs it; ROS packages are their own keys
IMPORT_KEYS = {
    "numpy": "python3-numpy", "numba": "python3-numba", "scipy": "python3-scipy", "cv2": "python3-opencv", "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib", "trimesh": "python3-trimesh-pip", "skimage": "python3-skimage",
    # no key of its own in rosdistro: scikit-learn requires it (Debian/Ubuntu and pip alike)
    "threadpoolctl": "python3-sklearn",
    # no key of its own in rosdistro: the mcap-ros2-support key's pip package requires mcap
    "mcap": "mcap-ros2-support",
    "pytest": "python3-pytest", "rosbags": "python3-rosbags-pip",
}
ROS_IMPORTS = {"rclpy", "rcl_interfaces", "ament_index_python", "rosidl_parser", "builtin_interfaces",
               "std_msgs", "std_srvs", "sensor_msgs", "geometry_msgs", "visualization_msgs", "diagnostic_msgs",
               "rosgraph_msgs", "vision_msgs"}
#: what `ros2 launch atr_ros *.launch.xml` needs: the command, the XML front-end, <node> and $(find-pkg-share)
LAUNCH_KEYS = {"ros2launch", "launch_xml", "launch_ros"}
#: pinned in requirements.txt for another package's sake, not imported by us
PINNED_FOR = {"zstandard": "mcap writes zstd-compressed chunks with it",
              "llvmlite": "numba compiles with it",
              "pytest-xdist": "scripts/test runs two test processes with it (a pytest plugin)",
              "execnet": "pytest-xdist talks to its worker processes with it"}


def declared() -> dict[str, set[str]]:
    root = ET.parse(REPO / "package.xml").getroot()
    out: dict[str, set[str]] = {}
    for el in root:
        if el.tag.endswith("depend"):
            out.setdefault(el.tag, set()).add(el.text.strip())
    return out


def third_party_imports(folder: Path) -> set[str]:
    local = {p.stem for p in folder.glob("*.py")}           # the tests' own helper modules
    found = set()
    for path in folder.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module] if isinstance(node, ast.ImportFrom) and node.module and node.level == 0 else []
            for name in names:
                top = name.split(".")[0]
                if top not in sys.stdlib_module_names and top not in local | {"atr_ros", "__future__"}:
                    found.add(top)
    return found


def key_of(module: str) -> str:
    if module in ROS_IMPORTS:
        return module
    assert module in IMPORT_KEYS, f"{module} is imported: give it its rosdep key in IMPORT_KEYS and package.xml"
    return IMPORT_KEYS[module]


def test_every_key_is_defined_by_rosdistro_at_the_recorded_commit():
    assert re.fullmatch(r"[0-9a-f]{40}", DATA["rosdistro"]["commit"])
    python_keys, ros_packages = DATA["rosdep/python.yaml"], DATA["jazzy/distribution.yaml"]
    for kind, keys in declared().items():
        for key in sorted(keys):
            assert key not in DATA["not_keys"], f"{kind} {key} is not a rosdep key"
            if key in ros_packages:
                continue
            assert key in python_keys, f"{kind} {key}: no such key in rosdistro's rosdep/python.yaml or jazzy"
            assert python_keys[key].get("ubuntu"), f"{kind} {key} does not resolve on Ubuntu"


def test_every_import_and_launch_need_is_declared_and_every_key_used():
    deps = declared()
    exec_keys, test_keys = deps.get("exec_depend", set()), deps.get("test_depend", set())
    package_needs = {key_of(m) for m in third_party_imports(REPO / "atr_ros")}
    if list((REPO / "launch").glob("*.launch.xml")):
        package_needs |= LAUNCH_KEYS
    assert package_needs - exec_keys == set(), "imported or needed but not declared"
    assert exec_keys - package_needs == set(), "declared but never used"
    test_needs = {key_of(m) for m in third_party_imports(REPO / "test")} - exec_keys
    if "colcon" in (REPO / "test" / "test_colcon_build.py").read_text():
        test_needs.add("python3-colcon-common-extensions")
    assert test_needs == test_keys, (test_needs, test_keys)


def test_nothing_is_pinned_that_nothing_imports():
    imported = third_party_imports(REPO / "atr_ros") | third_party_imports(REPO / "test")
    dist_to_import = {"opencv-python-headless": "cv2", "scikit-image": "skimage", "scikit-learn": "sklearn",
                      "PyYAML": "yaml", "colcon-common-extensions": "colcon"}
    pinned = []
    for req in ("requirements.txt", "requirements-test.txt"):
        for line in (REPO / req).read_text().splitlines():
            line = line.split("#")[0].strip()
            if line and not line.startswith("-r") and not line.startswith("ros-jazzy-"):
                pinned.append(re.split(r"[=<>\[]", line)[0])
    for name in pinned:
        module = dist_to_import.get(name, name.replace("-", "_"))
        assert module in imported or name in PINNED_FOR or module == "colcon", f"{name} is pinned but never imported"
