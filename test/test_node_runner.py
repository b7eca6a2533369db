"""Both executables refuse a bad configuration the same way: exit status 2, one line naming the
node and the problem, no traceback (atr_ros.nodes.runner)."""
from __future__ import annotations

import subprocess

import pytest

from atr_ros.tools.procs import venv_bin
from test_detector_support import ros_env


@pytest.mark.parametrize("exe, args, words", [
    ("detector", ["-p", "a:=1.5"], "a"),
    ("detector", ["-p", "targets_file:=/nonexistent/targets.yaml"], "targets"),
    ("fusion", ["-p", "method:=telepathy"], "method"),
])
def test_bad_configuration_exits_2_with_one_line(tmp_path, exe, args, words):
    res = subprocess.run([venv_bin(exe), "--ros-args", *args], capture_output=True, text=True,
                         timeout=60, env=ros_env(tmp_path))
    assert res.returncode == 2, (res.returncode, res.stderr[-2000:])
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert "Traceback" not in res.stderr
    assert any(line.startswith(f"{exe}: ") and words in line for line in lines), res.stderr
