"""`atr demo` end to end on the tiny scenario: real `detector`, `fusion`, `atr record` and `atr play`
processes over DDS (the environment's ROS_DOMAIN_ID), `atr evaluate`, and the report folder.

One demo run (module fixture) is checked file by file: the report's PNGs are real images of a
sensible size, the summary states the Pd numbers the evaluation computed, the frame counts add
up (every image a detector received was processed, dropped or skipped; only processed frames are
scored), and nothing is left behind (no work folder, no process). Failures and Ctrl-C are
checked too.
"""
from __future__ import annotations

import io
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from atr_ros.tools.procs import venv_bin

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "config" / "scenarios" / "ci_small.yaml"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
DEMO_TIMEOUT_S = 420


def demo_env(tmp: Path) -> dict:
    env = dict(os.environ)       # ROS_DOMAIN_ID comes from the environment, never from here
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["PYTHONUNBUFFERED"] = "1"
    env["ROS_LOG_DIR"] = str(tmp / "roslog")
    return env


def start_demo(tmp: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen([venv_bin("atr"), "demo", *args], cwd=REPO, env=demo_env(tmp), text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)


def kill_group(p: subprocess.Popen) -> None:
    if p.poll() is None:
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        p.wait(10)


def processes_mentioning(text: str) -> list[int]:
    """Processes whose command line or environment holds `text` (the demo's children all carry
    its work folder in ROS_LOG_DIR)."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        for part in ("cmdline", "environ"):
            try:
                if text.encode() in (d / part).read_bytes():
                    found.append(int(d.name))
                    break
            except OSError:
                pass
    return found


def assert_png(path: Path, min_bytes: int = 5000) -> np.ndarray:
    import cv2
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE, f"{path} is not a PNG"
    assert len(data) >= min_bytes, f"{path} is only {len(data)} bytes"
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None, f"{path} does not decode"
    assert img.shape[0] >= 200 and img.shape[1] >= 200, f"{path}: {img.shape}"
    assert float(img.std()) > 5.0, f"{path} is blank"
    return img


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("demo")
    out = tmp / "report"
    p = start_demo(tmp, "--scenario", str(SCENARIO), "-o", str(out), "--rate", "1", "--compare")
    try:
        stdout, stderr = p.communicate(timeout=DEMO_TIMEOUT_S)
    finally:
        kill_group(p)
    return tmp, out, p.returncode, stdout, stderr


def test_demo_prints_progress_and_the_report_path_last(demo):
    tmp, out, rc, stdout, stderr = demo
    assert rc == 0, f"atr demo failed (exit {rc}):\n{stdout[-3000:]}\n{stderr[-3000:]}"
    lines = stdout.strip().splitlines()
    assert lines[-1] == str(out)
    steps = [ln for ln in lines if re.match(r"^\[\s*\d+\.\d s\] ", ln)]
    for name in ("simulate", "start", "prime", "play", "drain", "stop", "evaluate", "figures"):
        assert any(f"  {name} done in " in ln for ln in steps), f"no '{name} done' step line:\n{stdout}"
    elapsed = [float(re.match(r"^\[\s*(\d+\.\d) s\]", ln).group(1)) for ln in steps]
    assert elapsed == sorted(elapsed) and elapsed[-1] > 1.0


def test_report_figures_are_real_pngs(demo):
    tmp, out, rc, stdout, stderr = demo
    assert rc == 0, stderr[-2000:]
    for name in ("roc.png", "roc_normalised.png", "roc_thresholds.png"):
        assert_png(out / "evaluation" / name)
    fused = assert_png(out / "fused_map.png", 20000)
    assert fused.shape[1] > fused.shape[0] * 0.9
    annotated = sorted((out / "annotated").glob("*.png"))
    assert {p.name.split("_")[0] for p in annotated} == {"uav1", "uav2"}, annotated
    for p in annotated:
        img = assert_png(p, 20000)
        assert img.shape[0] >= 480 + 22 and img.shape[1] == 640       # 160x120 scaled x4, caption strip
        # the drawing is in colour: declared squares (green), candidates (amber) or truth (magenta)
        b, g, r = (img[..., k].astype(int) for k in range(3))
        assert int(((abs(b - g) > 60) | (abs(g - r) > 60)).sum()) > 40, f"{p}: nothing drawn"


def test_summary_states_the_numbers_of_the_evaluation(demo):
    tmp, out, rc, stdout, stderr = demo
    assert rc == 0, stderr[-2000:]
    md = (out / "summary.md").read_text()
    ev = json.loads((out / "evaluation" / "summary.json").read_text())
    op = ev["methods"]["dual"]["operating"]
    row = next(ln for ln in md.splitlines() if ln.startswith("| single frame, all UAVs |"))
    assert f"| {op['pd']:.3f} | {op['fa_per_frame']:.3f} | {op['frames']} |" in row
    assert "Pd" in md and "fused, final map" in md and "![" in md
    for ref in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md):
        assert (out / ref).is_file(), f"summary.md links a missing file {ref}"
    html = (out / "summary.html").read_text()
    assert html.count("data:image/png;base64,") == md.count("![")
    assert (out / "evaluation" / "summary.html").stat().st_size > 1000
    for name in ("launch", "recorder", "fusion", "uav1_detector", "uav2_detector", "play", "simulate", "evaluate"):
        assert (out / "logs" / f"{name}.log").is_file()


def test_frame_counts_add_up_and_only_processed_frames_are_scored(demo):
    tmp, out, rc, stdout, stderr = demo
    assert rc == 0, stderr[-2000:]
    run = json.loads((out / "run.json").read_text())
    ev = json.loads((out / "evaluation" / "summary.json").read_text())
    counts = run["uav_counts"]
    assert sorted(counts) == ["/uav1", "/uav2"]
    assert run["detector_overrides"] == {"threads": 1}      # three detectors on one machine's cores
    # every detector prepared its first view from the pose and camera_info sent before the play
    assert sorted(run["prime"]) == ["/uav1", "/uav2"] and all(t > 0 for t in run["prime"].values()), run["prime"]
    for ns, c in counts.items():
        assert c["played"] == 3, (ns, c)
        assert 1 <= c["received"] <= 3 and c["processed"] >= 1, (ns, c)
        assert c["processed"] + c["dropped"] + sum(c["skipped"].values()) == c["received"], (ns, c)
        assert c["recorded"] == c["processed"], (ns, c)
        assert c["fused_frames"] + c["dropped_late"] == c["processed"], (ns, c)
        assert c["fused_late"] <= c["fused_frames"]
    processed = sum(c["processed"] for c in counts.values())
    assert ev["frames"] == processed == run["scoring"]["frames_scored"]
    assert run["scoring"]["frames_scored"] + run["scoring"]["frames_not_scored"] == 6
    assert run["scoring"]["fused_maps"] >= 1 and ev["methods"]["fused"]["final_map"] is not None
    assert run["recorded"]["/uav1/atr/detections"] == counts["/uav1"]["processed"]
    # the final fused map's score in the figure matches the evaluation's final map
    fm = ev["methods"]["fused"]["final_map"]
    assert run["fused_map"]["hits"] == fm["hits"] and run["fused_map"]["present"] == fm["present"]
    assert run["fused_map"]["false_alarms"] == fm["false_alarms"]


def test_nothing_is_left_behind(demo):
    tmp, out, rc, stdout, stderr = demo
    assert rc == 0, stderr[-2000:]
    assert not list(tmp.glob(".demo-*")), "the work folder was not removed"
    assert not (out / "bags").exists()
    assert processes_mentioning(str(tmp)) == []


def test_bad_scenario_is_one_clear_line_and_no_folder(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nuavs: [\n")
    for scenario in (tmp_path / "missing.yaml", bad):
        p = start_demo(tmp_path, "--scenario", str(scenario), "-o", str(tmp_path / "out"))
        try:
            stdout, stderr = p.communicate(timeout=60)
        finally:
            kill_group(p)
        assert p.returncode == 1, stderr
        err = stderr.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("atr demo: ") and str(scenario) in err[0], stderr
        assert not (tmp_path / "out").exists() and not list(tmp_path.glob(".demo-*"))


def test_a_failing_step_reports_the_tail_of_its_log(tmp_path):
    from atr_ros.tools.demo import Demo, DemoError, Steps, parse_args
    from atr_ros.tools.procs import ProcessGroup
    args = parse_args(["--scenario", str(SCENARIO), "-o", str(tmp_path / "out")])
    d = Demo(args, Steps(io.StringIO()))
    try:
        with ProcessGroup(tmp_path / "logs") as procs:
            d.procs = procs
            with pytest.raises(DemoError) as e:
                d._run_tool("simulate", [venv_bin("atr"), "simulate", str(tmp_path / "nope.yaml"), "-o",
                                         str(tmp_path / "x.mcap")], 60, "simulating")
        msg = str(e.value)
        assert msg.startswith("simulate failed (exit 1)")
        assert "last lines of simulate's log" in msg and "nope.yaml" in msg.splitlines()[-1]
    finally:
        assert d.finish(False) is None
    assert not list(tmp_path.glob(".demo-*")) and not (tmp_path / "out").exists()


def test_ctrl_c_stops_every_process(tmp_path):
    p = start_demo(tmp_path, "--scenario", str(SCENARIO), "-o", str(tmp_path / "out"), "--rate", "0.05")
    lines = []
    try:
        end = time.monotonic() + 120
        while time.monotonic() < end:
            line = p.stdout.readline()
            if not line:
                break
            lines.append(line)
            if "playing the bag" in line:       # detectors, fusion, recorder and player are running
                break
        assert any("playing the bag" in ln for ln in lines), "".join(lines) + p.stderr.read()
        time.sleep(1.0)
        assert len(processes_mentioning(str(tmp_path / ".demo-"))) >= 5
        os.kill(p.pid, signal.SIGINT)
        rc = p.wait(60)
        err = p.stderr.read()
    finally:
        kill_group(p)
    assert rc == 130, err
    assert "interrupted" in err
    assert processes_mentioning(str(tmp_path / ".demo-")) == []
    assert not list(tmp_path.glob(".demo-*")) and not (tmp_path / "out").exists()


def test_fused_map_scores_and_draws_a_known_map(tmp_path):
    """The figure's counts on hand-placed fused targets over bags/ci_small.mcap's truth (a box
    seen in every frame, a sphere visible >= 0.5 only in uav1's first frame and uav2's frames)."""
    from atr_ros.baselines.frames import TruthBag
    from atr_ros.core.models import load_targets
    from atr_ros.core.records import FUSED_DTYPE
    from atr_ros.paths import config_path
    from atr_ros.tools.fused_map import MapCounts, draw_fused_map, map_data

    truth = TruthBag(str(REPO / "bags" / "ci_small.mcap"))
    models = load_targets(config_path("targets.yaml"))
    last = max(k[1] for k in truth.frames)
    fused = np.zeros(4, FUSED_DTYPE)
    #            x     y    class declared track
    for i, (x, y, c, d) in enumerate([(-1.5, 0.9, 0, 1),      # on the box
                                      (3.2, 1.1, 1, 1),       # on the sphere
                                      (10.0, -5.0, 0, 1),     # nothing there: a false alarm
                                      (0.0, 5.0, 1, 0)]):     # tentative
        fused[i] = (x, y, 0.0, 0.9, 0.0, c, i + 1, 3, 2, d)
    wall_clock = 2_000_000_000_000_000_000          # a map published before any frame
    # in publication order: the last map of the latest stamp is the final one
    maps = [(last - 500_000_000, fused[:1]), (last, fused[:2]), (last, fused), (wall_clock, fused[:0])]

    data = map_data(truth, maps, models)
    assert data.stamp_ns == last and len(data.fused) == 4
    assert set(data.trajectories) == {"/uav1", "/uav2"} and len(data.trajectories["/uav2"]) == 3
    counts = draw_fused_map(str(tmp_path / "all.png"), data, "every frame")
    assert counts == MapCounts(present=2, hits=2, false_alarms=1, tentative=1, unseen=0)
    assert_png(tmp_path / "all.png", 20000)

    # only uav1's second frame processed: the sphere (visible 0.42 there) was never seen, so the
    # fused target on it is neither a hit nor a false alarm, and only that frame's footprint is drawn
    data = map_data(truth, maps, models, processed={("/uav1", 1_700_000_000_500_000_000)})
    assert sum(len(v) for v in data.footprints.values()) == 1
    counts = draw_fused_map(str(tmp_path / "one.png"), data)
    assert counts == MapCounts(present=1, hits=1, false_alarms=1, tentative=1, unseen=1)

    with pytest.raises(ValueError, match="no fused map to draw"):
        map_data(truth, [(wall_clock, fused)], models)


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))
