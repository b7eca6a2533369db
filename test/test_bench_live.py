"""`atr bench --live`: a real detector process fed over DDS by the bench, which times each image
from its stamp to the detections that carry it (atr_ros.tools.bench_live)."""
from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from atr_ros.core.camera import quaternion_to_matrix
from atr_ros.tools.bench_live import CLIMB_SPAN_M, climbed, yawed
from atr_ros.tools.procs import venv_bin
from test_detector_support import REPO

BAG = str(REPO / "bags" / "single_box.mcap")


def atr(*args, timeout=240):
    return subprocess.run([venv_bin("atr"), "bench", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout)


def test_the_live_bench_counts_what_a_detector_process_answered_and_how_late():
    # the poses turning and climbing as well, so the held views' labels turn frame after frame
    # and new views replace old ones, as in flight
    rate, seconds, yaw_rate, climb_rate = 5.0, 3.0, 40.0, 4.0
    out = atr("--live", "--bag", BAG, "--rate", str(rate), "--seconds", str(seconds), "--yaw-rate", str(yaw_rate),
              "--climb-rate", str(climb_rate), "--quiet", "--json")
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout)
    assert r["namespace"] == "/uav1" and r["detector_alive"] and r["yaw_rate_deg_s"] == yaw_rate
    assert r["climb_rate_m_s"] == climb_rate
    assert r["sent"] == int(rate * seconds)
    assert 1 <= r["answered"] <= r["sent"]
    assert r["processed_share"] == r["answered"] / r["sent"]
    lat = r["latency_ms"]
    # an answer cannot come before its image was sent, nor (on a frame this small) seconds later
    assert 0.0 < lat["median"] <= lat["p95"] <= lat["p99"] <= lat["max"] < 5000.0
    # the detector's memory, sampled about once a second over the window and once at its end
    m = r["detector_rss"]
    assert m["samples"] >= seconds
    assert 50 * 1024 < m["first_kib"] <= m["max_kib"] and m["last_kib"] <= m["max_kib"] < 4 * 1024 * 1024
    assert len(r["detector_rss_samples"]) == m["samples"]     # a window this short: every sample
    assert m["change_percent"] == round(100.0 * (m["last_kib"] - m["first_kib"]) / m["first_kib"], 2)


def test_a_turned_pose_is_the_pose_turned_about_the_world_vertical():
    rng = np.random.default_rng(4)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    angle = 0.7
    turned = yawed(tuple(q), angle)
    c, s = np.cos(angle), np.sin(angle)
    turn = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(quaternion_to_matrix(turned), turn @ quaternion_to_matrix(q), atol=1e-12)
    assert yawed(tuple(q), 0.0) == pytest.approx(tuple(q), abs=0.0)


def test_a_climbing_pose_goes_up_the_span_and_down_again():
    assert climbed(0.0) == 0.0 and climbed(10.0) == 10.0 and climbed(CLIMB_SPAN_M) == CLIMB_SPAN_M
    assert climbed(CLIMB_SPAN_M + 5.0) == CLIMB_SPAN_M - 5.0 and climbed(2 * CLIMB_SPAN_M) == 0.0
    assert climbed(2 * CLIMB_SPAN_M + 3.0) == pytest.approx(3.0)


def test_the_live_bench_refuses_a_namespace_the_bag_lacks_and_needs_a_bag():
    out = atr("--live", "--bag", BAG, "--ns", "/nowhere", "--seconds", "1")
    assert out.returncode == 1 and "no namespace /nowhere" in out.stderr and len(out.stderr.strip().splitlines()) == 1
    out = atr("--live")
    assert out.returncode == 2 and "--live needs --bag" in out.stderr
    out = atr("--bag", BAG, "--yaw-rate", "10")
    assert out.returncode == 2 and "--yaw-rate does not apply to --bag without --live" in out.stderr
    out = atr("--live", "--bag", BAG, "--yaw-rate", "nan")
    assert out.returncode == 2 and "--yaw-rate must be a finite" in out.stderr
    out = atr("--live", "--bag", BAG, "--climb-rate", "-1")
    assert out.returncode == 2 and "--climb-rate must be a finite, non-negative" in out.stderr
    out = atr("--bag", BAG, "--climb-rate", "1")
    assert out.returncode == 2 and "--climb-rate does not apply to --bag without --live" in out.stderr
