"""Run several ROS processes together (our stand-in for `ros2 launch`): start them in their own
process groups with logs to files, watch them, and stop them in order (SIGINT, then SIGTERM, then
SIGKILL) so recorders close their bags and nothing is left running.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path


def run_logged(cmd: list[str], log: str) -> None:
    """Run a command to completion with its output in `log`; ValueError naming the command, its
    exit status, the log and the log's last lines when it fails."""
    with open(log, "w") as f:
        rc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT).returncode
    if rc != 0:
        with open(log) as f:
            tail = f.read().strip().splitlines()[-3:]
        raise ValueError(f"{' '.join(os.path.basename(c) if i == 0 else c for i, c in enumerate(cmd[:2]))} "
                         f"failed (exit {rc}, log {log}): " + " / ".join(tail))


def venv_bin(name: str) -> str:
    """An executable installed beside this Python (the venv's bin), else from PATH."""
    cand = Path(sys.executable).parent / name
    return str(cand) if cand.exists() else name


@dataclass
class Proc:
    name: str
    popen: subprocess.Popen
    log: Path

    def alive(self) -> bool:
        return self.popen.poll() is None

    def tail(self, n: int = 20) -> str:
        try:
            return "\n".join(self.log.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""

    def rss_kib(self) -> int | None:
        """The process' resident memory (VmRSS, KiB); None once it is gone."""
        try:
            with open(f"/proc/{self.popen.pid}/status") as f:
                for line in f:
                    if line.startswith("VmRSS:"):
                        return int(line.split()[1])
        except OSError:
            return None
        return None


def rss_summary(samples: list[tuple[float, int | None]], from_s: float = 0.0) -> dict | None:
    """First, last and largest of (seconds, VmRSS KiB) samples taken from `from_s` on (all of them
    when none is that late), the change from first to last in percent, and the count; None
    without a sample."""
    vals = [(t, v) for t, v in samples if v is not None and t >= from_s] or \
        [(t, v) for t, v in samples if v is not None]
    if not vals:
        return None
    first, last = vals[0][1], vals[-1][1]
    return {"first_kib": first, "last_kib": last, "max_kib": max(v for _, v in vals),
            "change_percent": round(100.0 * (last - first) / first, 2), "samples": len(vals)}


class ProcessGroup:
    """Named child processes; a context manager that always stops what it started."""

    def __init__(self, log_dir: str | os.PathLike, env: dict | None = None):
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = dict(os.environ if env is None else env)
        self.env.setdefault("PYTHONUNBUFFERED", "1")
        self.procs: dict[str, Proc] = {}

    def start(self, name: str, argv: list[str], env: dict | None = None, cwd: str | None = None) -> Proc:
        """Start `argv` as `name` (its own environment `env`, else the group's)."""
        log = self.log_dir / f"{name}.log"
        fh = open(log, "wb")
        p = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                             env=self.env if env is None else {"PYTHONUNBUFFERED": "1", **env},
                             cwd=cwd, start_new_session=True)
        fh.close()
        proc = Proc(name, p, log)
        self.procs[name] = proc
        return proc

    def wait_for_log(self, name: str, text: str, timeout: float) -> bool:
        """True once `text` appears in the process' log (False on timeout or exit)."""
        proc, end = self.procs[name], time.monotonic() + timeout
        while time.monotonic() < end:
            if text in proc.tail(200):
                return True
            if not proc.alive():
                return False
            time.sleep(0.1)
        return False

    def kill(self, name: str, sig: int = signal.SIGKILL) -> None:
        proc = self.procs[name]
        if proc.alive():
            try:
                os.killpg(proc.popen.pid, sig)
            except ProcessLookupError:
                pass

    def stop(self, name: str, timeout: float = 10.0) -> int | None:
        """SIGINT, then SIGTERM, then SIGKILL; returns the exit code."""
        proc = self.procs[name]
        for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
            if not proc.alive():
                break
            try:
                os.killpg(proc.popen.pid, sig)
            except ProcessLookupError:
                break
            try:
                proc.popen.wait(wait)
            except subprocess.TimeoutExpired:
                continue
        return proc.popen.poll()

    def stop_all(self, timeout: float = 10.0) -> None:
        for name in reversed(list(self.procs)):
            self.stop(name, timeout)

    def __enter__(self) -> "ProcessGroup":
        return self

    def __exit__(self, *exc) -> None:
        self.stop_all()
