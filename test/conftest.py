"""Test processes side by side (pytest-xdist, `scripts/test -n 2`): each worker takes its own DDS
domain, the run's ROS_DOMAIN_ID plus its worker number, so two workers' nodes, players and
recorders (which share names like /uav1) never see each other. Set before any test makes a node
or starts a child process (both read ROS_DOMAIN_ID from the environment)."""
from __future__ import annotations

import os

_worker = os.environ.get("PYTEST_XDIST_WORKER", "")
if _worker.startswith("gw"):
    _base = int(os.environ.get("ROS_DOMAIN_ID", "0") or 0)
    os.environ["ROS_DOMAIN_ID"] = str((_base + int(_worker[2:])) % 233)
