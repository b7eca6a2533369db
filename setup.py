"""ament_python packaging for atr_ros.

`colcon build` installs the executables to lib/atr_ros (so `ros2 run atr_ros detector` works),
package.xml, config/ (parameters, targets, scenarios, the Fast DDS profile) and launch/ (so
`ros2 launch atr_ros swarm.launch.xml` works) to share/atr_ros, and the ament index marker. Inside the project's
virtual environment (`scripts/venv`) the same entry points land on the venv's PATH.
"""
import os
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "atr_ros"


def data_tree(folder):
    """(install dir, files) pairs for every file below `folder`, keeping its layout."""
    pairs = {}
    for path in glob(os.path.join(folder, "**", "*"), recursive=True):
        if os.path.isfile(path):
            pairs.setdefault(os.path.join("share", PACKAGE, os.path.dirname(path)), []).append(path)
    return sorted(pairs.items())


setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    package_data={PACKAGE: ["data/*", "data/**/*"]},
    include_package_data=True,
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ] + data_tree("config") + data_tree("launch"),
    # rclpy and the message packages come from the ROS distribution in a workspace, and from
    # the ros-jazzy-* wheels in the venv (requirements.txt pins every version).
    # (OpenCV is left out: ROS's python3-opencv installs no distribution metadata of that name)
    install_requires=["setuptools", "numpy", "numba", "scipy", "trimesh", "mcap", "PyYAML", "matplotlib",
                      "scikit-image", "threadpoolctl"],
    zip_safe=False,
    maintainer="atr_ros maintainers",
    maintainer_email="atr-ros@example.com",
    description="Correlation-based ATR for swarmed UAVs (ROS 2 Jazzy)",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "detector = atr_ros.nodes.detector:main",
            "fusion = atr_ros.nodes.fusion:main",
            "atr = atr_ros.cli:main",
        ],
    },
)
