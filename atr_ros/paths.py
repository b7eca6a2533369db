"""Where the package's installed data lives (config/, built-in models).

In a colcon workspace config/ is installed to share/atr_ros/config; in the project's venv
(editable install) it is the repository's own config/ folder.
"""
from __future__ import annotations

import os

_REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def share_dir() -> str:
    """The package's share directory (or the repository root in a development checkout)."""
    if os.path.isdir(os.path.join(_REPO, "config")):
        return _REPO
    try:
        from ament_index_python.packages import get_package_share_directory
        return get_package_share_directory("atr_ros")
    except Exception:  # not in a ROS environment and not in a checkout
        return _REPO


def config_path(*parts: str) -> str:
    """Path of a file under config/, e.g. ``config_path('targets.yaml')``."""
    return os.path.join(share_dir(), "config", *parts)
