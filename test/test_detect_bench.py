"""`atr bench` runs as a real subprocess and reports consistent numbers."""
from __future__ import annotations

import json
import os
import subprocess
import sys

from atr_ros.tools.bench import format_table

ATR = os.path.join(os.path.dirname(sys.executable), "atr")


def test_bench_json_numbers():
    out = subprocess.run([ATR, "bench", "--frames", "3", "--exhaustive-frames", "1", "--json"],
                         capture_output=True, text=True, timeout=180)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout)
    assert r["frame"] == [640, 480]
    assert r["classes"] == {"box": 9, "sphere": 1, "truck": 36}     # 36 azimuths less symmetry
    assert r["frames"] == {"fast": 3, "exhaustive": 1}
    assert 0 < r["fast_s"] < r["exhaustive_s"]
    assert r["speedup"] > 2                                          # generous: measured ~9x
    assert r["fft"]["shape"] == [480, 640] and r["fft"]["floor_s"] > 0
    assert r["fast_over_floor"] == r["fast_s"] / r["fft"]["floor_s"]
    assert r["agreement"]["exhaustive_declared"] >= 3 and r["agreement"]["fraction"] >= 0.99
    assert r["targets"] == {"total": 3, "fast_declared": 3, "exhaustive_declared": 3}
    table = format_table(r)
    assert "fast / FFT floor" in table and "exhaustive / fast" in table


def test_bench_refuses_bad_arguments():
    out = subprocess.run([ATR, "bench", "--frames", "0"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "at least 1" in out.stderr and out.stdout == ""
