"""`atr thesis-report`: the thesis' comparison over its own scenarios, in one figure and one table.

    atr thesis-report -o DIR [--scenarios NAME[:CLASS,...] ...] [--params FILE] [--reuse]
                      [--figure PNG] [--no-fuse] [--haar-model MODEL_DIR] [--quiet]

For each scenario (default: single_box, boxes_stripe, spheres_truck, tank_tree and
ch5_four_frames searched for spheres only, the simulated versions of the thesis' Figs. 3.5-3.15
and chapter 5) it runs, into DIR/NAME/:
`atr simulate config/scenarios/NAME.yaml` (sim.mcap), `atr detect --params` (det.mcap),
`atr fuse` (fused.mcap) and `atr evaluate --compare single matchtemplate` on every frame (eval/),
with `--haar-model` also the Haar cascade of `atr train-baseline` (chapter 4's comparator).
`NAME:sphere` searches only the listed classes (as the thesis does in chapter 5, where only
spheres are the objects of interest): the scenario is simulated with a targets file holding just
those classes (the rendered scene is the same, other classes' objects stay in the picture as
clutter, absent from the ground truth) and the detector and the evaluation use that file.

Then the sweeps of each method (points.csv, the same uniform thresholds in every scenario: the
dual detector's t1 with each class's t2 fixed, as in Fig. 3.16, and its weighted score; the single
statistic's and matchTemplate's score) are pooled, hits, targets, false alarms and frames summed at each threshold, as the
thesis pools its test images into one ROC (footnote to section 3): DIR/thesis_roc.png (pooled
ROC against false alarms per frame, and each scenario's ROC area per method), DIR/thesis_report.md
(the table) and DIR/thesis_report.json (every number). `--reuse` keeps the outputs of a
previous run that exist (a finished eval/ folder, bags), so the figure can be redrawn alone.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from dataclasses import dataclass

import yaml

from atr_ros.paths import config_path
from atr_ros.tools.procs import run_logged, venv_bin

DEFAULT_SCENARIOS = ("single_box", "boxes_stripe", "spheres_truck", "tank_tree", "ch5_four_frames:sphere")
#: the curves compared: name -> (method, sweep) in atr evaluate's points.csv. The thesis' dual
#: detector is a two-threshold rule, its ROC (Fig. 3.16) one threshold swept with the other fixed
#: (`dual_t1`: t1 swept, each class's t2 fixed at the params file's); `dual` sweeps the weighted
#: score a*z1 + (1-a)*z2 alone (eq. 2.4), a one-number summary of the same candidates
CURVES = {"dual_t1": ("dual", "t1 (t2 fixed)"), "dual": ("dual", "score"),
          "single": ("single", "score"), "matchtemplate": ("matchtemplate", "score"),
          "haar": ("haar", "score")}
#: the curves of every report; "haar" joins them with --haar-model (the chapter 4 comparator)
METHODS = ("dual_t1", "dual", "single", "matchtemplate")
LABELS = {"dual_t1": "dual, two thresholds (t1 swept, t2 fixed)", "dual": "dual, score a z1 + (1-a) z2 swept",
          "single": "single statistic S", "matchtemplate": "OpenCV matchTemplate",
          "haar": "Haar cascade (trained, ch. 4)"}
COLOURS = {"dual_t1": "tab:blue", "dual": "tab:cyan", "single": "tab:orange", "matchtemplate": "tab:green",
           "haar": "tab:red"}


@dataclass
class ScenarioRun:
    spec: str                        # as given: NAME or NAME:CLASS,...
    name: str
    classes: list[str] | None        # only these classes searched (None: the targets file's)
    folder: str

    @property
    def label(self) -> str:
        return self.name + (f" ({', '.join(self.classes)} only)" if self.classes else "")


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="atr thesis-report", description=__doc__.split("\n\n")[2],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="work and report folder")
    p.add_argument("--scenarios", nargs="+", default=list(DEFAULT_SCENARIOS), metavar="NAME[:CLASS,...]",
                   help="scenario names in config/scenarios (default: the five thesis scenarios, chapter 5's "
                        "searched for spheres only); NAME:sphere searches only spheres")
    p.add_argument("--params", help="the detector's params file (default config/detector.yaml)")
    p.add_argument("--figure", metavar="PNG", help="where the figure goes (default DIR/thesis_roc.png)")
    p.add_argument("--fa-max", type=float, default=1.0, help="ROC area over [0, FA_MAX] false alarms per frame")
    p.add_argument("--no-fuse", action="store_true", help="skip atr fuse (no fused row)")
    p.add_argument("--fuse-method", choices=("evidence", "geometric", "relative"),
                   help="atr fuse --method (default: config/fusion.yaml's)")
    p.add_argument("--haar-model", metavar="DIR", help="also compare the Haar cascade of atr train-baseline "
                   "(train it on other seeds than these scenarios' own)")
    p.add_argument("--reuse", action="store_true", help="keep existing bags and evaluations in DIR")
    p.add_argument("--quiet", action="store_true", help="no step lines")
    args = p.parse_args(argv)
    if not args.fa_max > 0:
        p.error("--fa-max must be positive")
    return args


def scenario_runs(args) -> list[ScenarioRun]:
    runs = []
    for spec in args.scenarios:
        name, _, cls = spec.partition(":")
        classes = [c for c in cls.split(",") if c] if cls else None
        if not os.path.isfile(config_path("scenarios", f"{name}.yaml")):
            raise ValueError(f"--scenarios: no scenario {name!r} in {config_path('scenarios')}")
        folder = os.path.join(args.output, name + (f"_{'_'.join(classes)}" if classes else ""))
        runs.append(ScenarioRun(spec, name, classes, folder))
    return runs


def _subset_targets(classes: list[str], out_path: str) -> str:
    """A targets file with only `classes` of the installed one (their order kept)."""
    src = config_path("targets.yaml")
    with open(src) as f:
        doc = yaml.safe_load(f)
    have = [t["name"] for t in doc["targets"]]
    unknown = [c for c in classes if c not in have]
    if unknown:
        raise ValueError(f"{src}: no class {', '.join(unknown)} (classes: {', '.join(have)})")
    doc["targets"] = [t for t in doc["targets"] if t["name"] in classes]
    with open(out_path, "w") as f:
        yaml.safe_dump(doc, f, sort_keys=False)
    return out_path


def run_scenario(run: ScenarioRun, args, say) -> dict[str, float]:
    """simulate, detect, fuse, evaluate into run.folder (skipping what exists with --reuse);
    returns the wall seconds of each step run."""
    os.makedirs(run.folder, exist_ok=True)
    atr = venv_bin("atr")
    sim, det, fused = (os.path.join(run.folder, n) for n in ("sim.mcap", "det.mcap", "fused.mcap"))
    evaluation = os.path.join(run.folder, "eval")
    # atr detect without --params would run the built-in defaults, not the shipped file
    params = ["--params", args.params or config_path("detector.yaml")]
    targets: list[str] = []
    scenario = config_path("scenarios", f"{run.name}.yaml")
    if run.classes:
        tfile = _subset_targets(run.classes, os.path.join(run.folder, "targets.yaml"))
        with open(scenario) as f:
            doc = yaml.safe_load(f)
        doc.pop("classes", None)
        doc["targets_file"] = os.path.abspath(tfile)
        scenario = os.path.join(run.folder, "scenario.yaml")
        with open(scenario, "w") as f:
            yaml.safe_dump(doc, f, sort_keys=False)
        targets = ["--targets", tfile]
    steps = [("simulate", sim, [atr, "simulate", scenario, "-o", sim]),
             ("detect", det, [atr, "detect", sim, "-o", det, *params, *targets, "--quiet"])]
    if not args.no_fuse:
        steps.append(("fuse", fused, [atr, "fuse", det, "-o", fused, "--quiet"]
                      + (["--method", args.fuse_method] if args.fuse_method else [])))
    haar = ["haar", "--haar-model", args.haar_model] if args.haar_model else []
    steps.append(("evaluate", os.path.join(evaluation, "summary.json"),
                  [atr, "evaluate", "--truth", sim, "--detections", det, "-o", evaluation, *params, *targets,
                   "--compare", "single", "matchtemplate", *haar, "--fa-max", f"{args.fa_max:g}", "--quiet"]
                  + ([] if args.no_fuse else ["--fused", fused])))
    times = {}
    for name, product, cmd in steps:
        if args.reuse and os.path.exists(product) and not times:
            continue           # kept, unless an earlier step was just redone (its input changed)
        t = time.monotonic()
        say(f"{run.label}: {name}")
        run_logged(cmd, os.path.join(run.folder, f"{name}.log"))
        times[name] = time.monotonic() - t
    return times


def read_score_sweeps(points_csv: str) -> dict[str, list[SweepPoint]]:
    """The sweeps of CURVES (name -> points) in an `atr evaluate` points.csv."""
    from atr_ros.core.evaluate import SweepPoint
    wanted = {v: k for k, v in CURVES.items()}
    out: dict[str, list[SweepPoint]] = {}
    try:
        with open(points_csv, newline="") as f:
            for row in csv.DictReader(f):
                name = wanted.get((row["method"], row["sweep"]))
                if name is None:
                    continue
                out.setdefault(name, []).append(SweepPoint(
                    float(row["threshold"]), int(row["hits"]), int(row["present"]), int(row["false_alarms"]),
                    int(row["frames"]), float(row["max_false_alarms"])))
    except (KeyError, ValueError) as e:
        raise ValueError(f"{points_csv}: not an atr evaluate points.csv ({e})") from None
    return out


def pool(sweeps: list[list[SweepPoint]]) -> list[SweepPoint]:
    """Sum the points of sweeps made at the same thresholds (threshold k of each sweep: `atr
    evaluate` spreads a method's thresholds uniformly over the same fixed range in every run; the
    last point, above every value, finds nothing in any)."""
    from atr_ros.core.evaluate import SweepPoint
    n = {len(s) for s in sweeps}
    if len(n) != 1:
        raise ValueError(f"sweeps of different lengths {sorted(n)} cannot be pooled (use the same --steps)")
    out = []
    for pts in zip(*sweeps):
        out.append(SweepPoint(pts[0].threshold, sum(p.hits for p in pts), sum(p.present for p in pts),
                              sum(p.false_alarms for p in pts), sum(p.frames for p in pts),
                              sum(p.max_false_alarms for p in pts)))
    return out


def _check_grids(name: str, sweeps: list[list[SweepPoint]], labels: list[str]) -> None:
    ref = sweeps[0]
    for s, lab in zip(sweeps[1:], labels[1:]):
        if len(s) != len(ref) or any(abs(a.threshold - b.threshold) > 1e-6 for a, b in zip(s[:-1], ref[:-1])):
            raise ValueError(f"{name}: the thresholds swept in {lab} differ from {labels[0]}'s; "
                             "cannot pool them (run every evaluation with the same --steps)")


def collect(runs: list[ScenarioRun], fa_max: float, methods: tuple = METHODS) -> dict:
    from atr_ros.core.evaluate import points_auc
    rows, per_method = [], {m: [] for m in methods}
    labels = []
    for run in runs:
        folder = os.path.join(run.folder, "eval")
        try:
            with open(os.path.join(folder, "summary.json")) as f:
                summary = json.load(f)
        except (OSError, ValueError) as e:
            raise ValueError(f"{folder}: no readable atr evaluate summary.json ({e})") from None
        sweeps = read_score_sweeps(os.path.join(folder, "points.csv"))
        missing = [f"{CURVES[m][0]} ({CURVES[m][1]})" for m in methods if m not in sweeps]
        if missing:
            raise ValueError(f"{folder}: no sweep of {', '.join(missing)} (run atr evaluate --compare "
                             "single matchtemplate)")
        for m in methods:
            per_method[m].append(sweeps[m])
        labels.append(folder)
        ms = summary["methods"]
        op = ms["dual"]["operating"]
        fin = (ms.get("fused") or {}).get("final_map")
        rows.append({"scenario": run.label, "frames": summary["frames"], "present": summary["present"],
                     **{f"auc_{m}": points_auc(sweeps[m], fa_max) for m in methods},
                     "dual_pd": op["pd"], "dual_fa_per_frame": op["fa_per_frame"],
                     "dual_hits": op.get("hits"), "dual_false_alarms": op.get("false_alarms"),
                     "fused_auc_final": (ms.get("fused_final") or {}).get("auc"),
                     "fused_final_hits": fin["hits"] if fin else None,
                     "fused_final_present": fin["present"] if fin else None,
                     "fused_final_fa": fin["false_alarms"] if fin else None})
    pooled = {}
    for m in methods:
        _check_grids(m, per_method[m], labels)
        pooled[m] = pool(per_method[m])
    return {"scenarios": rows, "pooled": pooled, "fa_max": fa_max, "methods": list(methods),
            "pooled_auc": {m: points_auc(pooled[m], fa_max) for m in methods},
            "pooled_auc_normalised_0.01": {m: points_auc(pooled[m], 0.01, normalised=True) for m in methods}}


def draw(path: str, res: dict) -> None:
    """Left: the pooled ROC of each method; right: each scenario's ROC area per method."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from atr_ros.core.evaluate import best_pd_at

    fa_max = res["fa_max"]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12.5, 4.9), dpi=110, gridspec_kw={"width_ratios": [1, 1.25]})
    methods = res["methods"]
    styles = ("-", "-.", "--", ":", (0, (5, 1, 1, 1)))
    frames = sum(r["frames"] for r in res["scenarios"])
    present = sum(r["present"] for r in res["scenarios"])
    for i, m in enumerate(methods):
        pts = res["pooled"][m]
        fa = [p.fa_per_frame for p in pts]
        pd = [p.pd for p in pts]
        xs = sorted({0.0, fa_max, *[f for f in fa if f <= fa_max]})
        ax.step(xs, best_pd_at(fa, pd, xs), where="post", color=COLOURS[m], ls=styles[i], lw=3.2 - 0.5 * i,
                label=f"{LABELS[m]} (AUC {res['pooled_auc'][m]:.3f})")
    if all(r.get("dual_hits") is not None for r in res["scenarios"]):
        hits = sum(r["dual_hits"] for r in res["scenarios"])
        fas = sum(r["dual_false_alarms"] for r in res["scenarios"])
        ax.plot([min(fas / frames, fa_max)], [hits / present], "*", ms=14, color=COLOURS["dual_t1"], mec="k",
                label=f"dual at its configured thresholds (Pd {hits / present:.2f}, {fas / frames:.2f} FA/frame)")
    ax.set_xlim(0, fa_max)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("false alarms per frame")
    ax.set_ylabel("probability of detection Pd")
    ax.set_title(f"Pooled ROC, {len(res['scenarios'])} thesis scenarios ({frames} frames, "
                 f"{present} targets)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    rows = res["scenarios"]
    x = np.arange(len(rows))
    w = 0.8 / len(methods)
    for i, m in enumerate(methods):
        vals = [r[f"auc_{m}"] for r in rows]
        bars = bx.bar(x + (i - (len(methods) - 1) / 2) * w, vals, w, color=COLOURS[m], label=LABELS[m])
        for b, v in zip(bars, vals):
            bx.text(b.get_x() + b.get_width() / 2, v + 0.01, f"{v:.2f}", ha="center", va="bottom", fontsize=6,
                    rotation=90)
    bx.set_xticks(x)
    bx.set_xticklabels([r["scenario"].replace(" (", "\n(") for r in rows], fontsize=8)
    bx.set_ylim(0, 1.38)
    bx.set_ylabel(f"ROC area (FA/frame in [0, {fa_max:g}])")
    bx.set_title("ROC area per scenario", fontsize=10)
    bx.grid(axis="y", alpha=0.3)
    bx.legend(fontsize=7, loc="upper center", ncol=2)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def markdown(res: dict, figure: str | None) -> str:
    f = lambda v, d=3: "n/a" if v is None else f"{v:.{d}f}"   # noqa: E731
    haar = "haar" in res.get("methods", METHODS)
    out = ["| scenario | frames | targets | dual, t1 swept | dual, score swept | single S | matchTemplate | "
           + ("Haar cascade | " if haar else "") +
           "dual Pd / FA per frame at its thresholds | fused final map: declared hits / targets, FA | "
           "fused final map: ROC area |", "|---|---|---|---|---|---|---|---|---|---|" + ("---|" if haar else "")]
    for r in res["scenarios"]:
        fused = "n/a" if r["fused_final_hits"] is None else \
            f"{r['fused_final_hits']} / {r['fused_final_present']}, {r['fused_final_fa']}"
        out.append(f"| {r['scenario']} | {r['frames']} | {r['present']} | {f(r['auc_dual_t1'])} | {f(r['auc_dual'])} | "
                   f"{f(r['auc_single'])} | {f(r['auc_matchtemplate'])} | "
                   + (f"{f(r['auc_haar'])} | " if haar else "") + f"{f(r['dual_pd'], 2)} / "
                   f"{f(r['dual_fa_per_frame'], 2)} | {fused} | {f(r['fused_auc_final'])} |")
    pa = res["pooled_auc"]
    out.append(f"| **pooled** | {sum(r['frames'] for r in res['scenarios'])} | "
               f"{sum(r['present'] for r in res['scenarios'])} | **{f(pa['dual_t1'])}** | {f(pa['dual'])} | "
               f"{f(pa['single'])} | {f(pa['matchtemplate'])} | " + (f"{f(pa['haar'])} | " if haar else "")
               + "| | |")
    text = "\n".join(out) + "\n\nROC areas over 0 to {:g} false alarms per frame (1 = every target at no false " \
        "alarm); pooled: every scenario's hits, targets and false alarms summed at each threshold.\n".format(res["fa_max"])
    if figure:
        text = f"![ROC of the thesis scenarios]({figure})\n\n" + text
    return text


def _plain(res: dict) -> dict:
    out = {k: v for k, v in res.items() if k != "pooled"}
    out["pooled"] = {m: [p.__dict__ | {"pd": p.pd, "fa_per_frame": p.fa_per_frame} for p in pts]
                     for m, pts in res["pooled"].items()}
    return out


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    say = (lambda s: None) if args.quiet else (lambda s: print(f"[atr thesis-report] {s}", flush=True))
    try:
        runs = scenario_runs(args)
        os.makedirs(args.output, exist_ok=True)
        times = {}
        for run in runs:
            times[run.label] = run_scenario(run, args, say)
        res = collect(runs, args.fa_max, METHODS + (("haar",) if args.haar_model else ()))
        res["step_seconds"] = times
        figure = args.figure or os.path.join(args.output, "thesis_roc.png")
        os.makedirs(os.path.dirname(os.path.abspath(figure)), exist_ok=True)
        draw(figure, res)
        md = markdown(res, os.path.relpath(figure, args.output))
        with open(os.path.join(args.output, "thesis_report.md"), "w") as f:
            f.write(md)
        with open(os.path.join(args.output, "thesis_report.json"), "w") as f:
            json.dump(_plain(res), f, indent=1, default=lambda v: None)
    except (ValueError, OSError) as e:
        print(f"atr thesis-report: {e}", file=sys.stderr)
        return 1
    print(md)
    print(f"figure: {os.path.abspath(figure)}")
    return 0
