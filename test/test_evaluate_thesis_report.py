"""`atr thesis-report`'s pooling of several `atr evaluate` folders: summed counts at each threshold,
pooled and per-scenario ROC areas, the figure and the table; bad input is a clear error."""
from __future__ import annotations

import csv
import json

import pytest

from atr_ros.tools import thesis_report as tr

HEADER = ["method", "sweep", "threshold", "hits", "present", "false_alarms", "frames", "max_false_alarms",
          "pd", "fa_per_frame", "fa_rate"]


def write_eval(folder, sweeps: dict, frames: int, present: int, op=(1.0, 0.0)):
    """An evaluation folder: sweeps = curve name (thesis_report.CURVES) -> [(threshold, hits, false_alarms)]."""
    folder.mkdir(parents=True)
    with open(folder / "points.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(HEADER)
        for name, pts in sweeps.items():
            method, sweep = tr.CURVES[name]
            for t, h, fa in pts:
                w.writerow([method, sweep, t, h, present, fa, frames, 100.0, h / present, fa / frames, fa / 100.0])
        w.writerow(["dual", "t2 (t1 fixed)", 0.5, 0, present, 0, frames, 100.0, 0, 0, 0])   # not pooled
    summary = {"frames": frames, "present": present,
               "methods": {"dual": {"operating": {"pd": op[0], "fa_per_frame": op[1], "hits": round(op[0] * present),
                                                  "false_alarms": round(op[1] * frames)}},
                           "fused_final": {"auc": 0.5},
                           "fused": {"final_map": {"hits": 1, "present": 2, "false_alarms": 0}}}}
    (folder / "summary.json").write_text(json.dumps(summary))


def test_pooled_counts_and_areas(tmp_path):
    # scenario a: 2 frames, 4 targets; b: 2 frames, 2 targets; thresholds 0, 0.5, 1, above
    a = {"dual": [(0, 4, 4), (0.5, 4, 0), (1, 2, 0), (2, 0, 0)],
         "dual_t1": [(0, 4, 0), (0.5, 4, 0), (1, 2, 0), (2, 0, 0)],
         "single": [(0, 4, 6), (0.5, 2, 2), (1, 0, 0), (2, 0, 0)],
         "matchtemplate": [(-1, 4, 8), (0, 3, 1), (1, 0, 0), (2, 0, 0)]}
    b = {"dual": [(0, 2, 2), (0.5, 1, 1), (1, 0, 0), (1.5, 0, 0)],
         "dual_t1": [(0, 2, 0), (0.5, 2, 0), (1, 1, 0), (1.5, 0, 0)],
         "single": [(0, 2, 0), (0.5, 2, 0), (1, 1, 0), (1.7, 0, 0)],
         "matchtemplate": [(-1, 2, 2), (0, 2, 0), (1, 0, 0), (1.1, 0, 0)]}
    write_eval(tmp_path / "a" / "eval", a, 2, 4)
    write_eval(tmp_path / "b" / "eval", b, 2, 2, op=(0.5, 0.5))
    runs = [tr.ScenarioRun("a", "a", None, str(tmp_path / "a")),
            tr.ScenarioRun("b:sphere", "b", ["sphere"], str(tmp_path / "b"))]
    res = tr.collect(runs, fa_max=1.0)
    dual = res["pooled"]["dual"]
    assert [(p.hits, p.present, p.false_alarms, p.frames) for p in dual] == \
        [(6, 6, 6, 4), (5, 6, 1, 4), (2, 6, 0, 4), (0, 6, 0, 4)]
    # pooled dual: Pd 2/6 at 0 FA/frame, 5/6 from 0.25 FA/frame: area 0.25 * 1/3 + 0.75 * 5/6
    assert res["pooled_auc"]["dual"] == pytest.approx(0.25 / 3 + 0.75 * 5 / 6)
    assert res["pooled_auc"]["dual_t1"] == pytest.approx(1.0)     # (6 of 6, 0 FA) at t1 = 0
    # pooled single: (6, 6 FA), (4, 2 FA), (1, 0): Pd 1/6 at 0, 4/6 from 0.5 FA/frame
    assert res["pooled_auc"]["single"] == pytest.approx(0.5 / 6 + 0.5 * 4 / 6)
    ra, rb = res["scenarios"]
    assert ra["auc_dual"] == pytest.approx(1.0)           # a: Pd 1 at 0 FA
    assert ra["auc_single"] == pytest.approx(0.0)   # Pd 0 below 1 FA/frame (0.5 only at 1)
    assert rb["scenario"] == "b (sphere only)" and rb["auc_single"] == pytest.approx(1.0)
    assert rb["dual_pd"] == 0.5 and rb["dual_hits"] == 1 and rb["dual_false_alarms"] == 1
    assert ra["fused_final_hits"] == 1
    png = tmp_path / "fig.png"
    tr.draw(str(png), res)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20000
    md = tr.markdown(res, "fig.png")
    assert "| a | 2 | 4 | 1.000 | 1.000 | 0.000 |" in md and "**pooled** | 4 | 6 | **1.000** |" in md


def test_different_grids_cannot_be_pooled(tmp_path):
    a = {m: [(0, 1, 0), (0.5, 1, 0), (2, 0, 0)] for m in tr.METHODS}
    b = {m: [(0, 1, 0), (0.4, 1, 0), (2, 0, 0)] for m in tr.METHODS}
    write_eval(tmp_path / "a" / "eval", a, 1, 1)
    write_eval(tmp_path / "b" / "eval", b, 1, 1)
    runs = [tr.ScenarioRun(n, n, None, str(tmp_path / n)) for n in "ab"]
    with pytest.raises(ValueError, match="cannot pool"):
        tr.collect(runs, 1.0)


def test_missing_method_and_missing_folder_are_clear_errors(tmp_path, capsys):
    write_eval(tmp_path / "a" / "eval", {"dual": [(0, 1, 0), (2, 0, 0)]}, 1, 1)
    with pytest.raises(ValueError, match=r"no sweep of dual \(t1 \(t2 fixed\)\), single \(score\)"):
        tr.collect([tr.ScenarioRun("a", "a", None, str(tmp_path / "a"))], 1.0)
    assert tr.main(["-o", str(tmp_path / "out"), "--scenarios", "no_such_scenario"]) == 1
    assert "no scenario 'no_such_scenario'" in capsys.readouterr().err


def test_the_haar_cascade_joins_the_pooled_report(tmp_path):
    # with --haar-model the cascade is a fifth curve: pooled, in the figure and a column of its own
    base = {m: [(0, 2, 0), (0.5, 2, 0), (1, 1, 0), (2, 0, 0)] for m in tr.METHODS}
    a = {**base, "haar": [(-2, 2, 4), (0, 1, 2), (2, 0, 0)]}
    b = {**base, "haar": [(-2, 2, 2), (0, 2, 0), (2, 0, 0)]}
    write_eval(tmp_path / "a" / "eval", a, 2, 2)
    write_eval(tmp_path / "b" / "eval", b, 2, 2)
    runs = [tr.ScenarioRun(n, n, None, str(tmp_path / n)) for n in "ab"]
    with pytest.raises(ValueError, match="haar"):          # asked for, but not in the evaluations
        write_eval(tmp_path / "c" / "eval", base, 2, 2)
        tr.collect([tr.ScenarioRun("c", "c", None, str(tmp_path / "c"))], 1.0, tr.METHODS + ("haar",))
    res = tr.collect(runs, 1.0, tr.METHODS + ("haar",))
    assert [(p.hits, p.false_alarms) for p in res["pooled"]["haar"]] == [(4, 6), (3, 2), (0, 0)]
    # pooled: Pd 0 at 0 FA/frame (threshold 2), 3/4 from 0.5 FA/frame: area 0.5 * 0.75
    assert res["pooled_auc"]["haar"] == pytest.approx(0.375)
    assert res["scenarios"][1]["auc_haar"] == pytest.approx(1.0)      # b: 2 of 2 at 0 FA
    md = tr.markdown(res, None)
    assert "| Haar cascade |" in md and "| b | 2 | 2 | 1.000 | 1.000 | 1.000 | 1.000 | 1.000 |" in md
    png = tmp_path / "fig.png"
    tr.draw(str(png), res)
    assert png.stat().st_size > 20000
