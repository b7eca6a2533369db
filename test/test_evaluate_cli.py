"""`atr evaluate` on small bags with known answers: truth and detection bags written here with
BagWriter, detections placed by hand, Pd and false alarms checked exactly."""
from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from atr_ros.bag.writer import BagWriter
from atr_ros.core.camera import CameraPose, PinholeCamera, project_world
from atr_ros.core.records import DETECTION_DTYPE, FUSED_DTYPE, GROUND_TRUTH_DTYPE, empty
from atr_ros.interfaces.convert import (array_to_image, camera_pose_to_pose, camera_to_camera_info, make_header,
                                   records_to_pointcloud2)
from atr_ros.tools.evaluate import main as evaluate_main

SEC = 1_000_000_000
CAMERA = PinholeCamera.from_fov(200, 150, 60.0)
POSE = CameraPose.looking_down([0.0, 0.0, 50.0], 90.0)
BOX, SPHERE, TRUCK = 0, 1, 2          # class ids of config/targets.yaml


def pixel(x, y):
    uv, _, _ = project_world(CAMERA, POSE, np.array([[x, y, 0.0]]))
    return uv[0]


def truth(rows):
    """rows: (x, y, class_id, visible)"""
    out = np.zeros(len(rows), GROUND_TRUTH_DTYPE)
    for i, (x, y, c, vis) in enumerate(rows):
        u, v = pixel(x, y)
        out[i] = (x, y, 0.0, u, v, 0.0, c, vis)
    return out


def detections(rows):
    """rows: (x, y, class_id, score, z1, z2, declared); x None: no world coordinates, (y = (u, v))"""
    out = empty(DETECTION_DTYPE, len(rows))
    for i, (x, y, c, s, z1, z2, d) in enumerate(rows):
        if x is None:
            out[i]["u"], out[i]["v"] = y
        else:
            out[i]["x"], out[i]["y"], out[i]["z"] = x, y, 0.0
            out[i]["u"], out[i]["v"] = pixel(x, y)
        out[i]["score"], out[i]["z1"], out[i]["z2"] = s, z1, z2
        out[i]["class_id"], out[i]["declared"] = c, d
    return out


A_PIXEL = pixel(0.0, 0.0)
FRAMES = {
    # frame 1: box A present, box B partly hidden (don't care), sphere C present
    1: truth([(0.0, 0.0, BOX, 1.0), (10.0, 0.0, BOX, 0.3), (-10.0, 5.0, SPHERE, 0.8)]),
    2: truth([(0.0, 0.0, BOX, 1.0)]),
    3: truth([(5.0, 5.0, SPHERE, 1.0)]),
}
DETECTIONS = {
    1: detections([
        (0.5, 0.0, BOX, 0.90, 0.90, 0.90, 1),      # hit A
        (-0.5, 0.3, BOX, 0.80, 0.85, 0.75, 1),     # a second detection on A: false alarm
        (10.2, 0.0, BOX, 0.85, 0.90, 0.80, 1),     # on B (visible 0.3): don't care
        (-10.0, 5.5, SPHERE, 0.60, 0.70, 0.50, 0),  # hit C, below the thresholds
        (-10.0, 5.0, BOX, 0.95, 0.95, 0.95, 1),    # wrong class on C: false alarm (taken first)
        (30.0, 30.0, TRUCK, 0.50, 0.60, 0.40, 0),  # nothing there: false alarm
    ]),
    # frame 2: no world coordinates, 2 px from A's pixel (gate: half of 2 m * f / 50 m = 3.46 px)
    2: detections([(None, (A_PIXEL[0] + 2.0, A_PIXEL[1]), BOX, 0.70, 0.85, 0.90, 1)]),
    # frame 3: the detector published nothing
}


def frame_image(gt):
    """A mono8 frame with a bright disc at each target's pixel."""
    yy, xx = np.mgrid[:CAMERA.height, :CAMERA.width]
    img = np.full((CAMERA.height, CAMERA.width), 40, np.uint8)
    for u, v in zip(gt["u"], gt["v"]):
        img[(yy - v) ** 2 + (xx - u) ** 2 <= 16] = 220
    return img


def write_truth(path, with_truth=True, scenario=None, images=False):
    with BagWriter(path) as w:
        for k, gt in FRAMES.items():
            t = k * SEC
            h = make_header(t, "map")
            w.write("/uav1/camera/camera_info", camera_to_camera_info(CAMERA, h), t)
            w.write("/uav1/pose", camera_pose_to_pose(POSE, h), t)
            if images:
                w.write("/uav1/camera/image_raw", array_to_image(frame_image(gt), "mono8", h), t)
            if with_truth:
                w.write("/uav1/ground_truth", records_to_pointcloud2(gt, h), t)
        if scenario is not None:
            w.write("/scenario/targets", records_to_pointcloud2(scenario, make_header(0, "map")), 0)


def write_detections(path):
    with BagWriter(path) as w:
        for k, d in DETECTIONS.items():
            w.write("/uav1/atr/detections", records_to_pointcloud2(d, make_header(k * SEC, "map")), k * SEC)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    d = tmp_path_factory.mktemp("eval")
    write_truth(str(d / "truth.mcap"), images=True)
    write_detections(str(d / "det.mcap"))
    # the known answers below are for T1 = 0.8, T2 = 0.7 in every class (not the shipped tuning)
    (d / "params.yaml").write_text("/**:\n  ros__parameters:\n    thresholds:\n" + "".join(
        f"      {c}: {{t1: 0.8, t2: 0.7}}\n" for c in ("box", "sphere", "truck", "tank", "tractor")))
    rc = evaluate_main(["--truth", str(d / "truth.mcap"), "--detections", str(d / "det.mcap"),
                        "--params", str(d / "params.yaml"), "-o", str(d / "report"), "--compare", "--quiet"])
    assert rc == 0
    return d / "report"


def _points(folder, method="dual", sweep="score"):
    with open(folder / "points.csv") as f:
        return [r for r in csv.DictReader(f) if r["method"] == method and r["sweep"] == sweep]


def _at(points, t):
    return next(p for p in points if math.isclose(float(p["threshold"]), t, abs_tol=1e-9))


def test_operating_point_counts_exactly(report):
    s = json.loads((report / "summary.json").read_text())
    assert s["frames"] == 3 and s["present"] == 4 and s["dont_care"] == 1
    op = s["methods"]["dual"]["operating"]
    # declared: frame 1 wrong class on C (FA), hit A, B don't care, duplicate on A (FA); frame 2 hit
    assert (op["hits"], op["present"], op["false_alarms"], op["frames"]) == (2, 4, 2, 3)
    assert op["pd"] == pytest.approx(0.5)
    assert op["fa_per_frame"] == pytest.approx(2 / 3)


def test_score_sweep_counts_exactly(report):
    pts = _points(report)
    p = _at(pts, 0.55)                 # adds the sphere hit (0.60) and the pixel-only hit (0.70)
    assert (int(p["hits"]), int(p["false_alarms"])) == (3, 2)
    p = _at(pts, 0.45)                 # adds the truck false alarm (0.50)
    assert (int(p["hits"]), int(p["false_alarms"])) == (3, 3)
    p = _at(pts, 0.92)                 # only the wrong-class box (0.95)
    assert (int(p["hits"]), int(p["false_alarms"])) == (0, 1)
    p = _at(pts, 0.87)                 # + hit A (0.90); B (0.85) is not yet kept
    assert (int(p["hits"]), int(p["false_alarms"])) == (1, 1)
    assert (int(pts[-1]["hits"]), int(pts[-1]["false_alarms"])) == (0, 0)   # above every score


def test_threshold_sweeps_keep_the_other_threshold_fixed(report):
    t1 = _points(report, sweep="t1 (t2 fixed)")
    # t2 fixed at 0.7 for every class: the sphere hit (z2 = 0.5) and the truck (0.4) never pass
    p = _at(t1, 0.0)
    assert (int(p["hits"]), int(p["false_alarms"])) == (2, 2)
    p = _at(t1, 0.86)                  # z1 >= 0.86 drops the duplicate (z1 0.85) and frame 2 (0.85)
    assert (int(p["hits"]), int(p["false_alarms"])) == (1, 1)
    t2 = _points(report, sweep="t2 (t1 fixed)")
    p = _at(t2, 0.0)                   # t1 fixed at 0.8: sphere (z1 0.7) and truck (0.6) out
    assert (int(p["hits"]), int(p["false_alarms"])) == (2, 2)
    p = _at(t2, 0.76)                  # the duplicate (z2 0.75) goes
    assert (int(p["hits"]), int(p["false_alarms"])) == (2, 1)


def test_table31_ranges(report):
    with open(report / "table31.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["targets"]) for r in rows] == [2, 1, 1]
    assert rows[0]["t1_min"] == "" and rows[0]["t2_min"] == ""      # sphere C cannot pass t2: N/A
    assert float(rows[1]["t1_min"]) == 0.0 and float(rows[1]["t1_max"]) == pytest.approx(0.85)
    assert float(rows[1]["t2_min"]) == 0.0 and float(rows[1]["t2_max"]) == pytest.approx(0.90)
    assert rows[2]["t1_min"] == ""                                    # nothing detected: N/A


def test_report_files(report):
    for name in ("roc.png", "roc_normalised.png", "roc_thresholds.png", "thresholds.png", "confusion.png",
                 "summary.md", "summary.html", "points.csv", "table31.csv", "summary.json"):
        assert (report / name).stat().st_size > 0, name
    html = (report / "summary.html").read_text()
    assert html.count("data:image/png;base64,") == 6
    md = (report / "summary.md").read_text()
    assert "![" in md and "Table 3.1" in md
    s = json.loads((report / "summary.json").read_text())
    # ROC area: best Pd within f FA/frame over [0, 1]: 0 below 1/3, 1/4 up to 2/3, 3/4 to 1
    assert s["methods"]["dual"]["auc"] == pytest.approx((1 / 3) * 0.25 + (1 / 3) * 0.75)


def test_targets_no_candidate_came_near_are_counted_listed_and_shown(report):
    s = json.loads((report / "summary.json").read_text())
    # frame 1: A and C each have a candidate (C's of the wrong class counts: any class); frame 2:
    # A's pixel-only candidate; frame 3: the detector published nothing for the sphere
    assert s["never_proposed"] == {"count": 1, "by_class": {"box": 0, "sphere": 1, "truck": 0, "tank": 0,
                                                            "tractor": 0}, "shown": 1, "registered_off": 0}
    with open(report / "never_proposed.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(r["source"], int(r["stamp_ns"]), r["class"]) for r in rows] == [("/uav1", 3 * SEC, "sphere")]
    u, v = pixel(5.0, 5.0)
    assert float(rows[0]["u"]) == pytest.approx(u, abs=1e-3) and float(rows[0]["v"]) == pytest.approx(v, abs=1e-3)
    assert (report / "never_proposed.png").stat().st_size > 0
    assert "1 of the 4 present targets have no candidate" in (report / "summary.md").read_text()


def test_fused_scoring(tmp_path):
    """Fused maps scored per target: present once seen (visible >= 0.5) by some frame."""
    scenario = truth([(0.0, 0.0, BOX, 1.0), (10.0, 0.0, BOX, 1.0), (-10.0, 5.0, SPHERE, 1.0),
                      (5.0, 5.0, SPHERE, 1.0)])
    scenario["u"] = scenario["v"] = np.nan
    write_truth(str(tmp_path / "truth.mcap"), scenario=scenario)
    write_detections(str(tmp_path / "det.mcap"))
    fused = np.zeros(3, FUSED_DTYPE)
    fused[0] = (0.3, 0.1, 0, 0.9, 0, BOX, 1, 3, 1, 1)         # A: hit
    fused[1] = (10.0, 0.5, 0, 0.8, 0, BOX, 2, 2, 1, 1)        # B, never visible >= 0.5: don't care
    fused[2] = (40.0, 0.0, 0, 0.7, 0, SPHERE, 3, 1, 1, 1)     # nothing there: false alarm
    with BagWriter(str(tmp_path / "fused.mcap")) as w:
        # at 1.5 s: seen so far A and C (frame 1); at 3.5 s: also the sphere at (5, 5)
        for t in (int(1.5 * SEC), int(3.5 * SEC)):
            w.write("/atr/fused", records_to_pointcloud2(fused, make_header(t, "map")), t)
    rc = evaluate_main(["--truth", str(tmp_path / "truth.mcap"), "--detections", str(tmp_path / "det.mcap"),
                        "--fused", str(tmp_path / "fused.mcap"), "-o", str(tmp_path / "r"), "--compare", "--quiet"])
    assert rc == 0
    s = json.loads((tmp_path / "r" / "summary.json").read_text())
    op = s["methods"]["fused"]["operating"]
    assert (op["hits"], op["present"], op["false_alarms"], op["frames"]) == (2, 5, 2, 2)
    fin = s["methods"]["fused"]["final_map"]
    assert (fin["hits"], fin["present"], fin["false_alarms"]) == (1, 3, 1)
    assert (tmp_path / "r" / "roc_fused.png").stat().st_size > 0


def test_bag_without_ground_truth_is_a_clear_error(tmp_path):
    write_truth(str(tmp_path / "truth.mcap"), with_truth=False)
    write_detections(str(tmp_path / "det.mcap"))
    out = tmp_path / "report"
    env = dict(os.environ)
    p = subprocess.run([sys.executable, "-m", "atr_ros.cli", "evaluate", "--truth", str(tmp_path / "truth.mcap"),
                        "--detections", str(tmp_path / "det.mcap"), "-o", str(out), "--compare"],
                       capture_output=True, text=True, timeout=120, env=env)
    assert p.returncode != 0
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "truth.mcap" in lines[0] and "no ground truth" in lines[0]
    assert not out.exists()
    assert [x.name for x in tmp_path.iterdir() if x.name.startswith(".")] == []   # no temp folder left


def test_detections_bag_without_detections_is_a_clear_error(tmp_path):
    write_truth(str(tmp_path / "truth.mcap"))
    rc = evaluate_main(["--truth", str(tmp_path / "truth.mcap"), "--detections", str(tmp_path / "truth.mcap"),
                        "-o", str(tmp_path / "r"), "--compare", "--quiet"])
    assert rc == 1 and not (tmp_path / "r").exists()


def test_truncated_truth_bag_is_a_clear_error(tmp_path, capsys):
    write_truth(str(tmp_path / "truth.mcap"))
    write_detections(str(tmp_path / "det.mcap"))
    data = (tmp_path / "truth.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    rc = evaluate_main(["--truth", str(tmp_path / "cut.mcap"), "--detections", str(tmp_path / "det.mcap"),
                        "-o", str(tmp_path / "r"), "--compare", "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1 and "cut.mcap" in err[0]
    assert not (tmp_path / "r").exists()


def test_class_agnostic_pd_and_confusion_of_the_declared_detections(report):
    """The hand-made frames above, matched without the class (declared detections only):
    frame 1 the box on sphere C (0.95) takes C, the 0.90 box takes A, the box on B is don't
    care, the second box on A is a false alarm; frame 2 the pixel detection takes A; frame 3's
    sphere is missed."""
    s = json.loads((report / "summary.json").read_text())
    d = s["methods"]["dual"]
    assert d["operating"]["hits"] == 2 and d["operating"]["false_alarms"] == 2
    agn = d["operating_agnostic"]
    assert (agn["hits"], agn["present"], agn["false_alarms"]) == (3, 4, 1)
    c = d["confusion"]
    assert c["at"] == "declared" and c["classes"][:3] == ["box", "sphere", "truck"]
    assert c["matrix"][0][:3] == [2, 0, 0] and c["matrix"][1][:3] == [1, 0, 0]
    assert c["missed"][:3] == [0, 1, 0] and c["false_alarms"][:3] == [1, 0, 0]
    assert c["pd_class_correct"] == pytest.approx(0.5) and c["pd_class_agnostic"] == pytest.approx(0.75)
    # the best-scoring detection (0.95, the box on sphere C) is a false alarm: no threshold keeps a
    # hit without it, and 0.1 false alarms per frame over 3 frames allow none
    assert d["pd_at_fa"] == {"0.05": 0.0, "0.1": 0.0}
    md = (report / "summary.md").read_text()
    assert "| true \\ declared | box | sphere | truck | tank | tractor | missed |" in md


@pytest.mark.parametrize("shift_ns, ns, text", [(SEC // 2, "/uav1", "no detections message has the stamp"),
                                                (0, "/uav7", "no namespace in common")])
def test_bags_that_do_not_belong_together_are_refused(tmp_path, capsys, shift_ns, ns, text):
    """Detections of other frames (stamps half a second off) or of another UAV: refused, not Pd 0."""
    write_truth(str(tmp_path / "truth.mcap"))
    with BagWriter(str(tmp_path / "det.mcap")) as w:
        for k, d in DETECTIONS.items():
            t = k * SEC + shift_ns
            w.write(f"{ns}/atr/detections", records_to_pointcloud2(d, make_header(t, "map")), t)
    rc = evaluate_main(["--truth", str(tmp_path / "truth.mcap"), "--detections", str(tmp_path / "det.mcap"),
                        "-o", str(tmp_path / "r"), "--compare", "--quiet"])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert rc == 1 and len(err) == 1 and "det.mcap" in err[0] and text in err[0], err
    assert not (tmp_path / "r").exists()
