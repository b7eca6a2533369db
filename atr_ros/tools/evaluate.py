"""`atr evaluate --truth BAG --detections BAG [--fused BAG] -o DIR`

Scores the detector's output against a simulated bag's ground truth (matching rules, sweeps and
ROC areas: `atr_ros.core.evaluate`), compares it on the same frames with the single decision
statistic S, OpenCV matchTemplate and (given a model) the Haar cascade, scores the fused output,
and writes DIR: ROC figures (PNG), points.csv (every swept point), table31.csv (per frame, as the
thesis' Table 3.1), summary.json, summary.md and summary.html (figures inline). DIR appears only
when the run succeeds.

DIR follows `atr_ros.outputs`' folder rule: it is new, empty, or an earlier report (then only
the report's own files are replaced); a folder holding anything else is refused unless
--force, and even then only the report's files are replaced, never the other files there
(the input bags, say). Truth and detection bags that share no frame (no namespace, or no
stamp in common) are refused.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from atr_ros.outputs import Stopped, check_output_dir, output_dir, signals_raise
from atr_ros.paths import config_path
from atr_ros.sim.progress import Progress

if TYPE_CHECKING:       # annotations only: the heavy modules load when a command runs
    from atr_ros.baselines.frames import Frame, TruthBag
    from atr_ros.core import evaluate as ev

COMPARISONS = ("single", "matchtemplate", "haar")
#: false-alarm budgets (per frame) at which each sweep's best Pd is reported
PD_AT_FA = (0.05, 0.1)
#: a method without declared detections has its confusion matrix at its best Pd within this budget
CONFUSION_FA = 0.1
DESCRIPTIONS = {
    "dual": "dual complementary statistic a*z1 + (1-a)*z2 (eqs. 2.4, 3.2-3.3), from the detections bag",
    "single": "single decision statistic S = C(X-hat, T-hat), normalised (S/JK+1)/2 (Figs. 3.1-3.2)",
    "matchtemplate": "OpenCV matchTemplate TM_CCOEFF_NORMED with the same templates",
    "haar": "Haar-feature boosted cascade run by cv2.CascadeClassifier (chapter 4)",
    "fused": "fused targets (chapter 5), every fused map (one per /atr/fused message)",
    "fused_final": "fused targets (chapter 5), the last fused map only",
}


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="atr evaluate", description=__doc__.split("\n\n")[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--truth", required=True, metavar="BAG", help="simulated bag with NS/ground_truth")
    p.add_argument("--detections", required=True, metavar="BAG", help="bag with NS/atr/detections (atr detect)")
    p.add_argument("--fused", metavar="BAG", help="bag with /atr/fused (atr fuse, or recorded)")
    p.add_argument("-o", "--output", required=True, metavar="DIR",
                   help="report folder: new, empty, or an earlier report (its files are replaced)")
    p.add_argument("--force", action="store_true",
                   help="write into a folder that holds other files too (only the report's files are replaced)")
    p.add_argument("--targets", help="targets file (default: the installed config/targets.yaml)")
    p.add_argument("--params", help="the detector's params file (thresholds, bands; default config/detector.yaml)")
    p.add_argument("--compare", nargs="*", default=None, metavar="METHOD",
                   help=f"comparisons to run on the truth bag's images: {', '.join(COMPARISONS)} "
                        "(default: single matchtemplate, and haar with --haar-model; none: no argument)")
    p.add_argument("--haar-model", metavar="DIR", help="model folder from atr train-baseline")
    p.add_argument("--ns", nargs="+", metavar="NS", help="only these namespaces")
    p.add_argument("--stride", type=int, default=1, help="score every k-th frame of each namespace (default 1)")
    p.add_argument("--pixel-gate", type=float, help="pixel gate for detections without world coordinates")
    p.add_argument("--spacing", type=float, help="fixed minimum spacing J+K in pixels for the normalised "
                                                 "false-alarm rate (default: from each frame's geometry)")
    p.add_argument("--fa-max", type=float, default=1.0, help="ROC area over [0, FA_MAX] false alarms per frame")
    p.add_argument("--fa-rate-max", type=float, default=0.01,
                   help="normalised ROC area over [0, FA_RATE_MAX] of the normalised false-alarm rate")
    p.add_argument("--steps", type=int, default=101, help="thresholds per sweep (default 101)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p.parse_args(argv)


@dataclass
class MethodResult:
    name: str
    points: list
    operating: ev.SweepPoint | None
    auc: float
    auc_norm: float
    unit: str = "frame"
    sweeps: dict = field(default_factory=dict)     # extra sweeps: label -> points
    per_source: dict = field(default_factory=dict)
    final: ev.SweepPoint | None = None             # fused: the last fused map alone
    pd_at_fa: dict = field(default_factory=dict)   # budget (FA/frame) -> best Pd of the score sweep
    agnostic: ev.SweepPoint | None = None          # class-agnostic matching at the confusion's selection
    confusion: ev.Confusion | None = None
    confusion_at: str = ""                         # which detections the confusion counts
    confusion_threshold: float | None = None


def _check_args(args) -> None:
    for name in ("fa_max", "fa_rate_max"):
        if not getattr(args, name) > 0:
            raise ValueError(f"--{name.replace('_', '-')} must be positive")
    if args.steps < 2 or args.stride < 1:
        raise ValueError("--steps must be at least 2 and --stride at least 1")
    if args.pixel_gate is not None and not args.pixel_gate > 0:
        raise ValueError("--pixel-gate must be positive")
    if args.spacing is not None and not args.spacing > 0:
        raise ValueError("--spacing must be positive")
    comp = args.compare
    if comp is None:
        comp = ["single", "matchtemplate"] + (["haar"] if args.haar_model else [])
    bad = set(comp) - set(COMPARISONS)
    if bad:
        raise ValueError(f"--compare: unknown method(s) {', '.join(sorted(bad))} (known: {', '.join(COMPARISONS)})")
    if "haar" in comp and not args.haar_model:
        raise ValueError("--compare haar needs --haar-model DIR (atr train-baseline builds one)")
    if args.haar_model and not os.path.isfile(os.path.join(args.haar_model, "model.json")):
        raise ValueError(f"{args.haar_model}: not a Haar baseline model folder (no model.json; "
                         "atr train-baseline builds one)")
    args.compare = list(dict.fromkeys(comp))


def _pipeline(args):
    """The detector pipeline `atr detect` would build (templates, bands and thresholds)."""
    from atr_ros.nodes.detector_step import step_from_params_file_values
    from atr_ros.core.params import load_params_file

    path = args.params or config_path("detector.yaml")
    # thresholds of classes the targets file lacks are ignored with a warning, as atr detect does
    if getattr(args, "quiet", False):
        def warn(text):
            pass
    else:
        def warn(text):
            print(f"atr evaluate: warning: {text}", file=sys.stderr)
    return step_from_params_file_values(load_params_file(path, "detector"), path, args.targets, warn=warn).pipeline


def _frame_gates(frames: list[Frame], models, args) -> list[tuple]:
    """Each frame's (ground gates, pixel gates, most false alarms) of its targets: the same for
    every method and matching rule scored on it."""
    from atr_ros.core import evaluate as ev
    return [(ev.ground_gates(fr.truth["class_id"], models),
             ev.pixel_gates(fr.truth, models, fr.camera, fr.pose, args.pixel_gate),
             ev.max_false_alarms(fr.camera, fr.pose, models, args.spacing)) for fr in frames]


def _score_frames(frames: list[Frame], gates: list[tuple], records: dict,
                  class_agnostic: bool = False) -> list[ev.ScoredFrame]:
    """The frames scored with their `_frame_gates`, against one method's records."""
    from atr_ros.core.records import DETECTION_DTYPE, empty
    from atr_ros.core import evaluate as ev
    out = []
    for fr, (ground, pixel, most) in zip(frames, gates):
        cands = records.get(fr.key)
        cands = empty(DETECTION_DTYPE, 0) if cands is None else cands
        out.append(ev.prepare_frame(fr.source, fr.stamp_ns, fr.truth, cands, ground, pixel, most,
                                    class_agnostic=class_agnostic))
    return out


def _class_figures(m: MethodResult, agnostic: list[ev.ScoredFrame], n_classes: int) -> None:
    """Class-agnostic Pd and the confusion matrix of a method: of its declared detections when it
    declares (an operating point), else of those above the threshold of its best Pd within
    CONFUSION_FA false alarms per frame."""
    from atr_ros.core import evaluate as ev
    import numpy as np
    if m.operating is not None:
        m.confusion_at, keep = "declared", (lambda fr: fr.candidates["declared"].astype(bool))
        m.agnostic = ev.operating_point(agnostic)
    else:
        best = ev.point_at(m.points, CONFUSION_FA)
        if best is None:
            return
        t = best.threshold
        m.confusion_at, m.confusion_threshold = f"score >= {t:.4g} (best Pd at <= {CONFUSION_FA:g} FA/frame)", t
        keep = lambda fr: np.asarray(fr.candidates["score"], float) >= t
        m.agnostic = ev.sweep(agnostic, ev.field_of("score"), [t])[0]
    m.confusion = ev.confusion(agnostic, n_classes, keep)


def _method(name, scored, args, lo=None, hi=None, operating=True, unit="frame") -> MethodResult:
    from atr_ros.core import evaluate as ev
    grid = ev.threshold_grid(scored, ev.field_of("score"), args.steps, lo, hi)
    pts = ev.sweep(scored, ev.field_of("score"), grid)
    op = ev.operating_point(scored) if operating else None
    per_source = {}
    if operating and unit == "frame":
        for src in sorted({f.source for f in scored}):
            per_source[src] = ev.operating_point([f for f in scored if f.source == src])
    return MethodResult(name, pts, op, ev.points_auc(pts, args.fa_max),
                        ev.points_auc(pts, args.fa_rate_max, normalised=True) if unit == "frame" else float("nan"),
                        unit, per_source=per_source, pd_at_fa={f: ev.pd_at(pts, f) for f in PD_AT_FA})


def _run_comparisons(truth: TruthBag, frames: list[Frame], pipeline, args, models,
                     notes: list[str]) -> dict[str, dict]:
    """Detections of every comparison method on the frames' images, keyed like the frames. A
    frame a method cannot search (e.g. no ground in view) counts as one with no detections,
    and is reported in `notes`."""
    from atr_ros.core.records import DETECTION_DTYPE, empty
    import numpy as np
    from atr_ros.baselines.correlation import CorrelationBaseline

    runners = {m: CorrelationBaseline(pipeline, m) for m in args.compare if m != "haar"}
    if "haar" in args.compare:
        from atr_ros.baselines.cascade import HaarBaseline
        runners["haar"] = HaarBaseline(args.haar_model, models, ground_height=pipeline.params.ground_height)
    out: dict[str, dict] = {m: {} for m in runners}
    refused: dict[str, list[str]] = {m: [] for m in runners}
    keys = [f.key for f in frames]
    bar = Progress(len(keys), "comparisons", enabled=not args.quiet)
    for frame, gray, raw in truth.images(keys):
        for name, runner in runners.items():
            img = raw if name == "haar" and raw.dtype == np.uint8 and raw.ndim == 2 else gray
            try:
                out[name][frame.key] = runner.process(img, frame.camera, frame.pose)
            except ValueError as e:      # e.g. a frame that sees no ground: nothing detected
                out[name][frame.key] = empty(DETECTION_DTYPE, 0)
                refused[name].append(str(e))
        bar.update()
    bar.close()
    for name, why in refused.items():
        if why:
            notes.append(f"{name}: {len(why)} frame(s) could not be searched and count as frames without "
                         f"detections (first: {why[0]})")
    missing = [m for m in runners if len(out[m]) < len(keys)]
    if missing:
        notes.append(f"{len(keys) - min(len(out[m]) for m in missing)} frame(s) have no image in "
                     f"{args.truth}: {', '.join(missing)} found nothing there")
    return out


def _table31(scored: list[ev.ScoredFrame], t1s, t2s, t0: int) -> tuple[list[dict], dict]:
    from atr_ros.core import evaluate as ev
    rows = []
    common = {"t1": (0.0, 1.0), "t2": (0.0, 1.0)}
    for fr in scored:
        r1 = ev.threshold_range(fr, ev.field_of("z1"), ev.fixed_threshold("z2", t2s))
        r2 = ev.threshold_range(fr, ev.field_of("z2"), ev.fixed_threshold("z1", t1s))
        rows.append({"source": fr.source, "stamp_ns": fr.stamp_ns, "time_s": (fr.stamp_ns - t0) * 1e-9,
                     "targets": fr.n_present, "dont_care": int(len(fr.truth) - fr.n_present),
                     "candidates": int(len(fr.candidates)),
                     "t1_min": r1[0] if r1 else None, "t1_max": r1[1] if r1 else None,
                     "t2_min": r2[0] if r2 else None, "t2_max": r2[1] if r2 else None})
        for key, r in (("t1", r1), ("t2", r2)):
            c = common[key]
            common[key] = None if r is None or c is None or max(c[0], r[0]) > min(c[1], r[1]) else \
                (max(c[0], r[0]), min(c[1], r[1]))
    return rows, common


def evaluate(args) -> dict:
    """Everything the report shows, as plain data (also written as summary.json)."""
    import numpy as np

    from atr_ros.baselines.frames import TruthBag, read_detections, read_fused
    from atr_ros.core import evaluate as ev
    from atr_ros.core.models import load_targets
    _check_args(args)
    targets = args.targets or config_path("targets.yaml")
    models = load_targets(targets)
    pipeline = _pipeline(args)
    if [m.name for m in pipeline.models] != [m.name for m in models]:
        raise ValueError(f"{targets}: the params file's targets_file lists other classes; pass --targets")
    thresholds = pipeline.class_thresholds()
    t1s, t2s = [t[0] for t in thresholds], [t[1] for t in thresholds]
    truth = TruthBag(args.truth, args.ns, progress=not args.quiet)
    detections = read_detections(args.detections, progress=not args.quiet)
    sources = sorted({k[0] for k in detections} & set(truth.namespaces))
    if not sources:
        raise ValueError(f"{args.detections}: no namespace in common with the ground truth of {args.truth} "
                         f"(detections: {', '.join(sorted({k[0] for k in detections}))}; "
                         f"truth: {', '.join(truth.namespaces)})")
    frames, skipped_views = [], 0
    for src in sources:
        own = [f for f in truth.sorted_frames() if f.source == src][:: args.stride]
        for f in own:
            if f.camera is None or f.pose is None:
                skipped_views += 1
            else:
                frames.append(f)
    if not frames:
        raise ValueError(f"{args.truth}: no frame with ground truth, camera_info and pose to score")
    notes = []
    if skipped_views:
        notes.append(f"{skipped_views} frame(s) without camera_info or pose in the truth bag were not scored")
    missing = sum(1 for f in frames if f.key not in detections)
    if missing == len(frames):
        stamps = sorted(k[1] for k in detections if k[0] in sources)
        truth_stamps = sorted(f.stamp_ns for f in frames)
        raise ValueError(f"{args.detections}: no detections message has the stamp of a ground-truth frame of "
                         f"{args.truth} ({len(stamps)} messages stamped {stamps[0] / 1e9:.3f}-{stamps[-1] / 1e9:.3f} s, "
                         f"{len(frames)} truth frames {truth_stamps[0] / 1e9:.3f}-{truth_stamps[-1] / 1e9:.3f} s): "
                         "the bags do not belong together")
    if missing:
        notes.append(f"{missing} scored frame(s) have no detections message (the detector skipped them): "
                     "their targets count as missed")
    extra = sum(1 for k in detections if k[0] in sources and k not in truth.frames)
    if extra:
        notes.append(f"{extra} detections message(s) have no ground-truth frame with their stamp and were ignored")

    methods: dict[str, MethodResult] = {}
    gates = _frame_gates(frames, models, args)
    dual = _score_frames(frames, gates, detections)
    methods["dual"] = _method("dual", dual, args, 0.0, 1.0)
    agnostic = _score_frames(frames, gates, detections, class_agnostic=True)
    _class_figures(methods["dual"], agnostic, len(models))
    unproposed = _never_proposed(truth, frames, agnostic, [m.name for m in models])
    grid = np.append(np.linspace(0, 1, args.steps), np.inf)
    methods["dual"].sweeps = {
        "t1 (t2 fixed)": ev.sweep(dual, ev.field_of("z1"), grid, base_keep=ev.fixed_threshold("z2", t2s)),
        "t2 (t1 fixed)": ev.sweep(dual, ev.field_of("z2"), grid, base_keep=ev.fixed_threshold("z1", t1s)),
    }
    floor = min((float(f.candidates["z1"].min()) for f in dual if len(f.candidates)), default=float("nan"))
    if args.compare:
        found = _run_comparisons(truth, frames, pipeline, args, models, notes)
        for name, recs in found.items():
            scored = _score_frames(frames, gates, recs)
            # fixed ranges, so that sweeps of different bags can be pooled threshold by threshold
            # (atr thesis-report); the cascade's score (last-stage sum - threshold) / vote is in [-2, 2]
            lo_hi = {"single": (0.0, 1.0), "matchtemplate": (-1.0, 1.0), "haar": (-2.0, 2.0)}[name]
            methods[name] = _method(name, scored, args, *lo_hi, operating=(name == "haar"))
            _class_figures(methods[name], _score_frames(frames, gates, recs, class_agnostic=True),
                           len(models))
    haar_meta = None
    if "haar" in methods:
        with open(os.path.join(args.haar_model, "model.json")) as f:
            haar_meta = json.load(f)
    if args.fused:
        snaps = read_fused(args.fused)
        all_truth = [(f.stamp_ns, f.truth) for f in truth.frames.values()]
        targets_list = ev.truth_targets(all_truth, truth.scenario_targets)
        fused = [ev.fused_frame(s, recs, targets_list, models) for s, recs in snaps]
        methods["fused"] = _method("fused", fused, args, 0.0, 1.0, unit="fused map")
        methods["fused"].final = ev.operating_point(fused[-1:]) if fused else None
        if fused:
            methods["fused_final"] = _method("fused_final", fused[-1:], args, 0.0, 1.0, unit="fused map")
    t0 = min(f.stamp_ns for f in frames)
    table, common = _table31(dual, t1s, t2s, t0)
    return {"inputs": {"truth": os.path.abspath(args.truth), "detections": os.path.abspath(args.detections),
                       "fused": os.path.abspath(args.fused) if args.fused else None,
                       "targets": os.path.abspath(targets), "haar_model": args.haar_model},
            "classes": [m.name for m in models], "thresholds": thresholds, "a": pipeline.params.a,
            "frames": len(frames), "sources": sources, "present": sum(f.n_present for f in dual),
            "dont_care": sum(len(f.truth) - f.n_present for f in dual),
            "max_false_alarms": float(np.sum([f.n_max_fa for f in dual])),
            "fa_max": args.fa_max, "fa_rate_max": args.fa_rate_max, "spacing": args.spacing,
            "dual_z1_floor": floor, "methods": methods, "table31": table, "common": common,
            "haar": haar_meta, "notes": notes, "never_proposed": unproposed}


#: `never_proposed.png` shows at most this many of the targets no candidate came near.
NEVER_PROPOSED_SHOWN = 24
#: Half the side (pixels) of each target's crop in `never_proposed.png`.
NEVER_PROPOSED_HALF = 32


def _never_proposed(truth, frames, agnostic, classes: list[str]) -> dict:
    """The present targets no candidate of any class came near, on the ground or in the image
    (`core.evaluate.never_proposed` in the image too): their count by class, each one's frame
    and pixel, and crops of the first NEVER_PROPOSED_SHOWN from the truth bag's images (`crops`:
    (title, uint8 crop) pairs; none when it has no images); and how many more a candidate lies on
    in the image that the frame's pose registers outside the ground gate (`registered_off`)."""
    import numpy as np

    from atr_ros.core import evaluate as ev
    targets, registered_off = [], 0
    for f in agnostic:
        for t in ev.never_proposed(f, in_image=True):
            g = f.truth[t]
            targets.append({"source": f.source, "stamp_ns": f.stamp_ns, "class": classes[int(g["class_id"])],
                            "u": float(g["u"]), "v": float(g["v"]), "visible": float(g["visible"])})
        registered_off += len(ev.registered_off(f))
    by_class = {c: sum(1 for t in targets if t["class"] == c) for c in classes}
    shown = targets[:NEVER_PROPOSED_SHOWN]
    wanted: dict = {}
    for t in shown:
        wanted.setdefault((t["source"], t["stamp_ns"]), []).append(t)
    crops = {}
    if wanted:
        t0 = min(f.stamp_ns for f in frames)
        for fr, gray, _ in truth.images(wanted):
            h = NEVER_PROPOSED_HALF
            padded = np.pad(np.clip(gray * 255.0 + 0.5, 0, 255).astype(np.uint8), h)
            for t in wanted[fr.key]:
                u, v = int(round(t["u"])), int(round(t["v"]))
                if 0 <= u < gray.shape[1] and 0 <= v < gray.shape[0]:
                    crops[id(t)] = (f"{t['class']} {t['source']} {(t['stamp_ns'] - t0) / 1e9:.1f} s",
                                    padded[v:v + 2 * h, u:u + 2 * h])
    return {"count": len(targets), "by_class": by_class, "targets": targets, "registered_off": registered_off,
            "crops": [crops[id(t)] for t in shown if id(t) in crops]}


# --- output -------------------------------------------------------------------------------------

def _point_dict(p: ev.SweepPoint | None) -> dict | None:
    if p is None:
        return None
    return {"threshold": p.threshold, "hits": p.hits, "present": p.present, "false_alarms": p.false_alarms,
            "frames": p.frames, "pd": p.pd, "fa_per_frame": p.fa_per_frame, "fa_rate": p.fa_rate}


def json_safe(v):
    """JSON-safe copy: NaN and infinities as null, numpy scalars as Python numbers."""
    import numpy as np
    if isinstance(v, dict):
        return {str(k): json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_safe(x) for x in v]
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v) if np.isfinite(v) else None
    return v


def _confusion_dict(m: MethodResult, classes: list[str]) -> dict | None:
    c = m.confusion
    if c is None:
        return None
    return {"at": m.confusion_at, "threshold": m.confusion_threshold, "classes": list(classes),
            "matrix": c.matrix.tolist(), "missed": c.missed.tolist(), "false_alarms": c.false_alarms.tolist(),
            "present": c.present.tolist(), "frames": c.frames, "pd_class_correct": c.pd_class_correct,
            "pd_class_agnostic": c.pd_class_agnostic, "fa_per_frame": c.fa_per_frame}


def write_report(res: dict, folder: str) -> None:
    from atr_ros.core import evaluate as ev
    from atr_ros.tools import report
    methods: dict[str, MethodResult] = res["methods"]
    with open(os.path.join(folder, "points.csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["method", "sweep", "threshold", "hits", "present", "false_alarms", "frames",
                    "max_false_alarms", "pd", "fa_per_frame", "fa_rate"])
        for m in methods.values():
            for label, pts in [("score", m.points)] + list(m.sweeps.items()):
                for p in pts:
                    w.writerow([m.name, label, f"{p.threshold:.6g}", p.hits, p.present, p.false_alarms,
                                p.frames, f"{p.max_false_alarms:.6g}", f"{p.pd:.6g}", f"{p.fa_per_frame:.6g}",
                                f"{p.fa_rate:.6g}"])
    with open(os.path.join(folder, "table31.csv"), "w", newline="") as f:
        cols = list(res["table31"][0].keys()) if res["table31"] else ["source"]
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        w.writerows(res["table31"])
    curves = {n: m.points for n, m in methods.items() if m.unit == "frame"}
    ops = {n: m.operating for n, m in methods.items() if m.operating is not None and m.unit == "frame"}
    aucs = {n: m.auc for n, m in methods.items()}
    report.roc_figure(os.path.join(folder, "roc.png"), curves, False, res["fa_max"], ops,
                      "ROC: Pd against false alarms per frame", aucs)
    report.roc_figure(os.path.join(folder, "roc_normalised.png"), curves, True, res["fa_rate_max"], ops,
                      "ROC: Pd against the normalised false-alarm rate",
                      {n: m.auc_norm for n, m in methods.items()})
    dual = methods["dual"]
    report.roc_figure(os.path.join(folder, "roc_thresholds.png"), {"dual: score": dual.points, **dual.sweeps},
                      False, res["fa_max"], {"dual": dual.operating},
                      "Dual statistic: one threshold varied, the other fixed (thesis Fig. 3.16)",
                      {"dual: score": dual.auc, **{k: ev.points_auc(v, res["fa_max"]) for k, v in dual.sweeps.items()}})
    report.threshold_figure(os.path.join(folder, "thresholds.png"), {"score": dual.points, **dual.sweeps},
                            "Dual statistic: Pd and false alarms against each threshold")
    if "fused" in methods:
        fu, fin = methods["fused"], methods.get("fused_final")
        curves = {"dual (single frame)": dual.points, "fused (every map)": fu.points}
        ops = {"dual (single frame)": dual.operating, "fused (every map)": fu.operating}
        aucs = {"dual (single frame)": dual.auc, "fused (every map)": fu.auc}
        if fin is not None:
            curves["fused (final map)"], ops["fused (final map)"] = fin.points, fin.operating
            aucs["fused (final map)"] = fin.auc
        report.roc_figure(os.path.join(folder, "roc_fused.png"), curves, False, res["fa_max"], ops,
                          "Single frame against fused", aucs,
                          xlabel="false alarms per frame (fused: per fused map)")
    res["confusion"] = {n: _confusion_dict(m, res["classes"]) for n, m in methods.items() if m.confusion is not None}
    if res["confusion"]:
        report.confusion_figure(os.path.join(folder, "confusion.png"),
                                [(f"{n} ({methods[n].confusion_at.split(' (')[0]})", c)
                                 for n, c in res["confusion"].items()])
    unproposed = res["never_proposed"]
    with open(os.path.join(folder, "never_proposed.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["source", "stamp_ns", "class", "u", "v", "visible"])
        w.writeheader()
        w.writerows(unproposed["targets"])
    if unproposed["crops"]:
        report.crops_figure(os.path.join(folder, "never_proposed.png"), unproposed["crops"],
                            "Targets no candidate came near (any class, any score)")
    summary = {k: v for k, v in res.items() if k not in ("methods", "confusion", "never_proposed")}
    summary["never_proposed"] = {"count": unproposed["count"], "by_class": unproposed["by_class"],
                                 "shown": len(unproposed["crops"]), "registered_off": unproposed["registered_off"]}
    summary["methods"] = {n: {"auc": m.auc, "auc_normalised": m.auc_norm, "unit": m.unit,
                              "operating": _point_dict(m.operating),
                              "per_source": {s: _point_dict(p) for s, p in m.per_source.items()},
                              "sweep_aucs": {k: ev.points_auc(v, res["fa_max"]) for k, v in m.sweeps.items()},
                              "final_map": _point_dict(getattr(m, "final", None)),
                              "pd_at_fa": {f"{f:g}": v for f, v in m.pd_at_fa.items()},
                              "operating_agnostic": _point_dict(m.agnostic),
                              "confusion": _confusion_dict(m, res["classes"])}
                          for n, m in methods.items()}
    with open(os.path.join(folder, "summary.json"), "w") as f:
        json.dump(json_safe(summary), f, indent=1, allow_nan=False)
    report.write_summary(folder, report.summary_blocks(res, DESCRIPTIONS), "atr evaluate")


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    inputs = [args.truth, args.detections, args.fused, args.targets, args.params, args.haar_model]
    try:
        with signals_raise():
            check_output_dir(args.output, inputs, args.force, make_parents=True)   # before the work
            res = evaluate(args)
            with output_dir(args.output, inputs, args.force, tool="atr evaluate", make_parents=True) as tmp:
                write_report(res, tmp)
    except Stopped as e:
        print(f"atr evaluate: {e}; no report written", file=sys.stderr)
        return e.exit_status
    except (ValueError, OSError) as e:
        print(f"atr evaluate: {e}", file=sys.stderr)
        return 1
    m = res["methods"]
    parts = [f"{n}: AUC {r.auc:.3f}" for n, r in m.items()]
    op = m["dual"].operating
    print(f"{res['frames']} frames, {res['present']} targets present; " + ", ".join(parts))
    print(f"dual at its thresholds: Pd {op.pd:.3f}, {op.fa_per_frame:.3f} false alarms/frame")
    print(f"report: {os.path.abspath(os.path.join(args.output, 'summary.html'))}")
    return 0
