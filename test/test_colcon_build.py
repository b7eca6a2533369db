"""`colcon build` in a scratch ROS workspace installs what `ros2 run atr_ros ...` needs."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    if not (BIN / "colcon").exists():
        pytest.fail("colcon is missing from the venv: scripts/venv installs requirements-test.txt")
    ws = tmp_path_factory.mktemp("ws")
    src = ws / "src" / "atr_ros"
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=REPO,
                           capture_output=True, text=True, check=True).stdout.split("\n")
    for rel in filter(None, files):
        if (REPO / rel).is_file():
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / rel, src / rel)
    env = dict(os.environ, PATH=f"{BIN}:{os.environ['PATH']}")
    r = subprocess.run([str(BIN / "colcon"), "build", "--packages-select", "atr_ros"], cwd=ws,
                       env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    return ws / "install" / "atr_ros"


def test_executables_and_share_files_are_installed(workspace):
    for name in ("detector", "fusion", "atr"):
        exe = workspace / "lib" / "atr_ros" / name
        assert exe.is_file() and os.access(exe, os.X_OK), exe
    assert (workspace / "share" / "atr_ros" / "package.xml").is_file()
    assert (workspace / "share" / "ament_index" / "resource_index" / "packages" / "atr_ros").is_file()
    assert (workspace / "share" / "atr_ros" / "config" / "targets.yaml").is_file()
    assert (workspace / "share" / "atr_ros" / "config" / "fastdds.xml").is_file()
    for name in ("detector.launch.xml", "swarm.launch.xml"):
        assert (workspace / "share" / "atr_ros" / "launch" / name).is_file(), name


def test_installed_atr_runs_from_the_install_space(workspace):
    site = next((workspace / "lib").glob("python3*/site-packages"))
    env = dict(os.environ, PYTHONPATH=str(site))
    # -S: without the venv's site-packages (where the editable checkout is registered) only the
    # install space can provide atr_ros; `atr --help` needs nothing else.
    code = "import atr_ros; print(atr_ros.__file__)"
    r = subprocess.run([sys.executable, "-S", "-c", code], env=env, cwd=workspace, capture_output=True, text=True, check=True)
    assert r.stdout.strip().startswith(str(site)), r.stdout
    r = subprocess.run([sys.executable, "-S", str(workspace / "lib" / "atr_ros" / "atr"), "--help"], env=env, cwd=workspace,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "simulate" in r.stdout, r.stdout + r.stderr
