"""`atr COMMAND --help` answers at once: argparse's help comes before any heavy import (numpy,
rclpy, matplotlib, ...) in every sub-command, and the whole call takes under 0.5 s."""
from __future__ import annotations

import subprocess
import sys
import time

import pytest

from atr_ros.cli import SUBCOMMANDS
from atr_ros.tools.procs import venv_bin

HEAVY = ("numpy", "scipy", "rclpy", "matplotlib", "cv2", "mcap", "trimesh", "sklearn", "skimage")
PROBE = """
import contextlib, io, sys
from atr_ros.cli import main
out = io.StringIO()
with contextlib.redirect_stdout(out):
    try:
        rc = main([sys.argv[1], "--help"])
    except SystemExit as e:
        rc = e.code
print(rc, "usage:" in out.getvalue(), ",".join(m for m in %r if m in sys.modules))
""" % (HEAVY,)


@pytest.mark.parametrize("command", list(SUBCOMMANDS))
def test_help_imports_nothing_heavy_and_takes_under_half_a_second(command):
    res = subprocess.run([sys.executable, "-c", PROBE, command], capture_output=True, text=True, timeout=60)
    rc, has_usage, heavy = (res.stdout.strip().split(" ") + [""])[:3]
    assert (rc, has_usage) == ("0", "True"), res.stdout + res.stderr
    assert heavy == "", f"atr {command} --help imports {heavy}"
    best = float("inf")
    for _ in range(3):                     # the best of up to three: the machine is shared
        t0 = time.perf_counter()
        subprocess.run([venv_bin("atr"), command, "--help"], capture_output=True, timeout=60, check=True)
        best = min(best, time.perf_counter() - t0)
        if best < 0.5:
            break
    assert best < 0.5, f"atr {command} --help took {best:.2f} s"
