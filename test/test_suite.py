"""`atr suite`: the suite file's checks, bad command lines, the content digests behind --reuse,
and a tiny split end to end through the real `atr` subprocesses."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import yaml

from atr_ros.paths import config_path
from atr_ros.tools import suite
from atr_ros.tools.suite import code_digest, load_config

TARGETS = config_path("suite_targets.yaml")


def write_config(tmp_path, **change):
    doc = {"targets_file": TARGETS, "frames_per_seed": 1, "conditions": ["thesis"],
           "image": {"width": 320, "height": 240}, "splits": {"tuning": [3], "evaluation": [9]}}
    doc.update(change)
    path = tmp_path / "suite.yaml"
    path.write_text(yaml.safe_dump(doc))
    return str(path)


def test_the_shipped_suite_file_keeps_tuning_and_evaluation_apart():
    cfg = load_config(config_path("suite.yaml"))
    assert set(cfg.seeds["tuning"]).isdisjoint(cfg.seeds["evaluation"])
    for split in ("tuning", "evaluation"):
        assert len(cfg.seeds[split]) * cfg.frames_per_seed >= 48
    assert cfg.conditions == ("thesis", "oblique", "cluttered", "dark", "textured")
    assert cfg.image == (640, 480) and os.path.samefile(cfg.targets_file, TARGETS)
    with open(config_path("suite.yaml")) as f:
        text = f.read()
    assert "Never look at evaluation results to choose" in text


@pytest.mark.parametrize("change,message", [
    ({"conditions": ["thesis", "foggy"]}, "suite.yaml: conditions must name distinct conditions among thesis"),
    ({"conditions": []}, "suite.yaml: conditions must be a non-empty list"),
    ({"frames_per_seed": 0}, "suite.yaml: frames_per_seed must be in [1, 100], got 0"),
    ({"splits": {"tuning": [3, 3], "evaluation": [9]}}, "suite.yaml: splits.tuning must not repeat a seed"),
    ({"splits": {"tuning": [3, 9], "evaluation": [9]}},
     "suite.yaml: splits tuning and evaluation must not share seeds, both have [9]"),
    ({"splits": {"tuning": [3]}}, "suite.yaml: splits.evaluation is required"),
    ({"splits": {"tuning": ["a"], "evaluation": [9]}}, "suite.yaml: splits.tuning[0] must be an integer >= 0, got 'a'"),
    ({"splits": {"tuning": [3], "evaluation": [9], "holdout": [5]}}, "suite.yaml: splits.holdout is not a known key"),
    ({"comparators": {"params": {"polarity": "sideways"}}}, "suite.yaml: comparators.params"),
    ({"comparators": {"params": [1]}}, "suite.yaml: comparators.params must be a mapping"),
    ({"haar": {"window": 4}}, "suite.yaml: haar: --window must be in [8, 64], got 4"),
    ({"haar": {"windw": 12}}, "suite.yaml: haar.windw is not a known key"),
    ({"probe": {"t1": 2}}, "suite.yaml: probe.t1 must be in [0, 1], got 2"),
    ({"image": {"width": 8}}, "suite.yaml: image.width must be in [32, 4096], got 8"),
    ({"targets_file": "nowhere.yaml"}, "suite.yaml: targets_file: "),
    ({"seeds": [1]}, "suite.yaml: seeds is not a known key"),
])
def test_bad_suite_files_are_refused_with_one_line(tmp_path, change, message):
    path = write_config(tmp_path, **change)
    with pytest.raises(ValueError) as e:
        load_config(path)
    text = str(e.value)
    assert text.startswith(str(tmp_path / message)) if message.startswith("suite.yaml") else message in text
    assert "\n" not in text


def test_unreadable_suite_files(tmp_path):
    with pytest.raises(ValueError, match="missing.yaml: suite file not found"):
        load_config(str(tmp_path / "missing.yaml"))
    bad = tmp_path / "bad.yaml"
    bad.write_text("splits: [1, 2\n")
    with pytest.raises(ValueError, match="bad.yaml: not valid YAML"):
        load_config(str(bad))


@pytest.mark.parametrize("argv,message", [
    (["--variant", "nope"], "--variant 'nope': must be NAME=PARAMS.yaml"),
    (["--variant", "x=/nowhere/p.yaml"], "/nowhere/p.yaml: params file not found (--variant x)"),
    (["--variant", "probe=CONFIG"], "the name 'probe' is taken"),
    (["--frames", "1000"], "split tuning has 1 frames per condition (1 seeds x 1), --frames asks for 1000"),
    (["--conditions", "foggy"], "--conditions: unknown condition(s) foggy"),
    (["--haar-model", "NOWHERE"], "not a Haar baseline model folder (no model.json"),
])
def test_bad_command_lines_print_one_line_and_leave_nothing(tmp_path, capsys, argv, message):
    cfg = write_config(tmp_path)
    argv = [a.replace("CONFIG", cfg).replace("NOWHERE", str(tmp_path / "none")) for a in argv]
    out = tmp_path / "out"
    assert suite.main(["-o", str(out), "--config", cfg, "--quiet", *argv]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("atr suite: ") and message in err[0], err
    assert not out.exists()


@pytest.mark.parametrize("text, words", [
    ("/**:\n  ros__parameters:\n    polarity: sideways\n", "polarity"),
    # parameters at the top level, or only another node's section: the variant would run the defaults
    ("polarity: dark\n", "'polarity' is not a node section"),
    ("fusion:\n  ros__parameters:\n    a: 0.5\n", "no section of this params file applies to the detector"),
])
def test_a_bad_variant_params_file_is_refused_before_any_work(tmp_path, capsys, text, words):
    params = tmp_path / "p.yaml"
    params.write_text(text)
    out = tmp_path / "out"
    assert suite.main(["-o", str(out), "--config", write_config(tmp_path), "--variant", f"x={params}"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(params) in err[0] and words in err[0]
    assert not out.exists()


def test_code_digest_ignores_comments_and_docstrings_not_code(tmp_path):
    (tmp_path / "pkg").mkdir()
    f = tmp_path / "pkg" / "m.py"
    f.write_text('"""Doc."""\ndef g(x):\n    """Doc."""\n    return x + 1  # why\n')
    a = code_digest(["pkg"], root=str(tmp_path))
    f.write_text('"""Other words."""\n\ndef g(x):\n    """Other."""\n    # a comment\n    return x + 1\n')
    assert code_digest(["pkg"], root=str(tmp_path)) == a
    f.write_text('def g(x):\n    return x + 2\n')
    assert code_digest(["pkg"], root=str(tmp_path)) != a


def test_tiny_split_end_to_end_and_reuse(tmp_path):
    """One thesis-like scene, one 320x240 frame: simulate, atr detect (no params file, and the
    probe), atr evaluate, the comparators, the report; again with --reuse, nothing is redone."""
    cfg = write_config(tmp_path)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "atr_ros.cli", "suite", "-o", str(out), "--config", cfg]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    run = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == str(out / "report" / "summary.html")
    assert "[1/6" in run.stderr and "tuning/thesis: detect, default" in run.stderr    # progress lines
    rep = out / "report"
    for name in ("summary.md", "summary.html", "suite.json", "tuning_overview.png", "tuning_thesis_roc.png",
                 "tuning_thesis_confusion.png"):
        assert (rep / name).stat().st_size > 0, name
    res = json.loads((rep / "suite.json").read_text())
    assert list(res["splits"]) == ["tuning"]                  # evaluation only when asked for
    cond = res["splits"]["tuning"]["conditions"]["thesis"]
    assert cond["frames"] == 1 and cond["present"] >= 2
    assert set(cond["methods"]) == {"dual: default", "dual: probe", "single", "matchtemplate"}
    for name, m in cond["methods"].items():
        assert 0 <= m["auc"] <= 1 and set(m["pd_at_fa"]) == {"0.05", "0.1"}, name
        c = m["confusion"]
        if c is not None:
            n = len(res["classes"])
            assert sum(map(sum, c["matrix"])) + sum(c["missed"]) == cond["present"] == sum(c["present"])
            assert len(c["matrix"]) == n and len(c["false_alarms"]) == n
            assert c["pd_class_correct"] <= c["pd_class_agnostic"]
    # the failure analysis and atr evaluate's operating point count the same misses and false alarms
    d = cond["methods"]["dual: default"]["declared"]
    fm = cond["failures"]["default"]
    assert sum(e["count"] for r in fm["missed"].values() for e in r.values()) == d["present"] - d["hits"]
    assert sum(e["count"] for r in fm["false_alarms"].values() for e in r.values()) == d["false_alarms"]
    from atr_ros.core.detector_params import SPECS
    # no params file: the detector's own defaults (the suite's targets file gives no thresholds)
    assert "probe" not in cond["failures"]
    assert fm["thresholds"]["box"] == [SPECS["default_t1"].default, SPECS["default_t2"].default]
    unproposed = cond["methods"]["dual: default"]["never_proposed"]
    assert 0 <= unproposed["count"] <= cond["present"] and unproposed["count"] == sum(unproposed["by_class"].values())
    md = (rep / "summary.md").read_text()
    assert "| thesis | dual: default |" in md and "tuning / thesis" in md
    assert f"| {unproposed['count']} / {cond['present']} |" in md
    again = subprocess.run(cmd + ["--reuse"], capture_output=True, text=True, env=env, timeout=60)
    assert again.returncode == 0, again.stderr
    assert "0 steps run, 6 kept" in again.stderr
    assert json.loads((rep / "suite.json").read_text())["splits"] == res["splits"]
