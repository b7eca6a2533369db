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


BAG = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "bags", "ci_small.mcap")


def test_bench_bag_times_every_stage_of_the_pipeline_the_node_runs():
    """`atr bench --bag`: every frame of both UAVs through atr detect's step, the stages adding
    up to the frame, the FFT floor measured beside it."""
    from atr_ros.core.pipeline import STAGES
    from atr_ros.tools.bench_bag import format_table as bag_table
    out = subprocess.run([ATR, "bench", "--bag", BAG, "--json", "--quiet"], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout)
    assert r["namespaces"] == ["/uav1", "/uav2"] and r["frame"] == [160, 120]
    assert r["warmup_frames"] == 2 and r["frames"] == 4 and r["threads"] == 1 and len(r["cpus"]) == 1
    assert list(r["stages"]) == ["decode", "view", *STAGES, "message"]
    stage_sum = sum(s["mean_ms"] for s in r["stages"].values())
    assert 0.9 * r["frame_ms"]["mean"] <= stage_sum <= r["frame_ms"]["mean"] + 1e-6
    assert abs(sum(s["share"] for s in r["stages"].values()) - stage_sum / r["frame_ms"]["mean"]) < 1e-9
    assert r["stages"]["first_stage"]["mean_ms"] > 0 and r["stages"]["message"]["mean_ms"] > 0
    assert r["fft_floor_ms"] > 0 and abs(r["over_floor"] - r["frame_ms"]["median"] / r["fft_floor_ms"]) < 1e-9
    assert r["warmup_ms"]["max"] > 0 and r["declared_per_frame"] >= 1
    assert "frame / floor" in bag_table(r) and "first_stage" in bag_table(r)
    two = subprocess.run([ATR, "bench", "--bag", BAG, "--ns", "uav2", "--frames", "1", "--warmup", "0",
                          "--json", "--quiet"], capture_output=True, text=True, timeout=300)
    assert two.returncode == 0, two.stderr
    r2 = json.loads(two.stdout)
    assert r2["namespaces"] == ["/uav2"] and r2["frames"] == 1 and r2["warmup_frames"] == 0
    assert r["search_workers"] == 1 and r2["search_workers"] == 1
    # each of uav2's 3 images processed 3 times in turn: the first processing its warm-up, 8 timed
    held = subprocess.run([ATR, "bench", "--bag", BAG, "--ns", "uav2", "--repeat", "3", "--json", "--quiet"],
                          capture_output=True, text=True, timeout=300)
    assert held.returncode == 0, held.stderr
    rh = json.loads(held.stdout)
    assert rh["repeat"] == 3 and rh["warmup_frames"] == 1 and rh["frames"] == 8
    # --prepare: each namespace's first view prepared from its pose before its first image, timed
    # apart; the detections are the same
    prepared = subprocess.run([ATR, "bench", "--bag", BAG, "--prepare", "--json", "--quiet"], capture_output=True,
                              text=True, timeout=300)
    assert prepared.returncode == 0, prepared.stderr
    rp = json.loads(prepared.stdout)
    assert r["prepare_ms"] is None and rp["prepare_ms"]["views"] == 2 and rp["prepare_ms"]["max"] > 0
    assert (rp["candidates_per_frame"], rp["declared_per_frame"]) == (r["candidates_per_frame"], r["declared_per_frame"])
    assert "views prepared before their first image" in bag_table(rp)
    assert "each image 3 times" in bag_table(rh)
    if len(os.sched_getaffinity(0)) >= 2:
        both = subprocess.run([ATR, "bench", "--bag", BAG, "--ns", "uav2", "--frames", "1", "--warmup", "0",
                               "--threads", "2", "--json", "--quiet"], capture_output=True, text=True, timeout=300)
        assert both.returncode == 0, both.stderr
        r3 = json.loads(both.stdout)
        assert r3["threads"] == 2 and len(r3["cpus"]) == 2 and r3["search_workers"] == 2
        assert r3["declared_per_frame"] == r2["declared_per_frame"]


def test_bench_bag_writes_every_timed_frame(tmp_path):
    """`atr bench --bag -o DIR`: each timed frame's namespace, stamp, stages and candidates in
    frames.csv and bench.json, drawn in frames.png; the figures the same as without -o."""
    import csv
    out_dir = tmp_path / "bench"
    out = subprocess.run([ATR, "bench", "--bag", BAG, "-o", str(out_dir), "--quiet"], capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "frames.png" in out.stdout and (out_dir / "frames.png").stat().st_size > 10_000
    r = json.loads((out_dir / "bench.json").read_text())
    rows = list(csv.DictReader(open(out_dir / "frames.csv")))
    assert len(rows) == len(r["per_frame"]) == r["frames"] == 4
    assert {row["ns"] for row in rows} == {"/uav1", "/uav2"}
    stamps = [int(row["stamp_ns"]) for row in rows]
    assert all(s > 1_600_000_000 * 10 ** 9 for s in stamps)
    for row, fr in zip(rows, r["per_frame"]):
        stages = sum(float(row[f"{n}_ms"]) for n in r["stages"])
        assert 0.9 * float(row["ms"]) <= stages <= float(row["ms"]) + 1e-3
        assert int(row["candidates"]) == fr["candidates"] and abs(float(row["ms"]) - fr["ms"]) < 1e-3
    assert abs(sum(fr["ms"] for fr in r["per_frame"]) / 4 - r["frame_ms"]["mean"]) < 1e-6
    # a folder holding other files is refused before the work, one line
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    refused = subprocess.run([ATR, "bench", "--bag", BAG, "-o", str(other), "--quiet"], capture_output=True,
                             text=True, timeout=120)
    assert refused.returncode == 1 and len(refused.stderr.strip().splitlines()) == 1
    assert sorted(p.name for p in other.iterdir()) == ["notes.txt"]


def test_bench_bag_refuses_what_it_cannot_run(tmp_path):
    out = subprocess.run([ATR, "bench", "--params", "config/detector.yaml"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 2 and "need --bag" in out.stderr
    # options the chosen way of running would ignore are refused, one line each
    for args, line in ((["--rate", "5"], "--rate does not apply to the fixed benchmark"),
                       (["--bag", BAG, "--seconds", "3", "--seed", "2"], "--seed, --seconds do not apply to --bag "
                                                                         "without --live"),
                       (["--live", "--bag", BAG, "--threads", "2"], "--threads does not apply to --live"),
                       (["--live", "--bag", BAG, "--repeat", "2"], "--repeat does not apply to --live"),
                       (["-o", str(tmp_path / "b")], "--output does not apply to the fixed benchmark"),
                       (["--bag", BAG, "--repeat", "0"], "--repeat must be at least 1"),
                       (["--live", "--bag", BAG, "--ns", "uav1", "uav2"], "--live times one namespace")):
        out = subprocess.run([ATR, "bench", *args], capture_output=True, text=True, timeout=60)
        assert out.returncode == 2 and line in out.stderr and len(out.stderr.strip().splitlines()) == 1, args
    missing = subprocess.run([ATR, "bench", "--bag", str(tmp_path / "none.mcap")], capture_output=True,
                             text=True, timeout=60)
    assert missing.returncode == 1 and len(missing.stderr.strip().splitlines()) == 1
    assert "none.mcap" in missing.stderr
