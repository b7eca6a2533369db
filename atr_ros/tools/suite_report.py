"""The report of `atr suite` (tools/suite.py): gathers each split x condition's `atr evaluate`
folders, explains the detector's misses and false alarms, and writes DIR/report.

Per condition: `SPLIT_CONDITION_roc.png` (every method's ROC on one plot, stars at the declared
operating points), `SPLIT_CONDITION_confusion.png`; per split `SPLIT_overview.png`,
`SPLIT_roc.png` (every condition's ROC side by side) and `SPLIT_confusion_VARIANT.png` (each
detector variant's confusion in every condition); and `summary.md`, `summary.html` (figures
inline) and `suite.json` (every number).

Failure modes (`failure_modes`), for each detector variant at its declared operating point, with
the evaluation's own matching (`atr_ros.core.evaluate`): a present target that no declared
detection of its class took is missed because

- ``declared as <class>``: a declared detection of another class sits on it (class confusion);
- ``z1 < t1`` / ``z2 < t2`` / ``z1 < t1 and z2 < t2``: its best candidate of its own class (within
  the gate) failed that threshold (values from the candidate);
- ``passes t1 and t2, not declared``: that candidate passes both thresholds yet was not declared
  (lost in clustering or the class competition);
- ``only other classes' candidates``: no candidate of its class, undeclared ones of other classes;
- ``no candidate``: nothing within the gate at all (below the detector's t1 floor, or not searched);

and a declared detection that matched no target is a ``duplicate`` (in the gate of a target of its
class already taken), ``wrong class on a <class>`` (in the gate of a present target of another
class), or ``clutter``.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile

import numpy as np

from atr_ros.core import evaluate as ev
from atr_ros.core.evaluate import SweepPoint
from atr_ros.outputs import publish_dir
from atr_ros.tools import report
from atr_ros.tools.evaluate import json_safe
from atr_ros.tools.suite import PROBE_VARIANT
from atr_ros.tools.thesis_report import read_score_sweeps

#: comparator curves of a comparators' evaluation folder, in drawing order
COMPARATORS = ("single", "matchtemplate", "haar")
#: colours of the detector's variants after the first (which keeps the dual statistic's blue)
VARIANT_COLOURS = ("tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan")


# --- failure modes ------------------------------------------------------------------------------

def failure_modes(truth_bag: str, detections_bag: str, models, thresholds, examples: int = 4,
                  probe_bag: str | None = None) -> dict:
    """Why each present target was missed and what each declared false alarm was (module
    docstring), per class: counts, the z1 / z2 of the candidates concerned, and the worst
    `examples` of each kind (misses with the highest z1, false alarms with the highest score).
    A missed target with no candidate in `detections_bag` is looked up in `probe_bag` (the same
    detector with lower thresholds): its candidate there gives the reason and z1 / z2."""
    from atr_ros.baselines.frames import TruthBag, read_detections
    from atr_ros.core.records import DETECTION_DTYPE, empty
    truth = TruthBag(truth_bag)
    dets = read_detections(detections_bag)
    probe = read_detections(probe_bag) if probe_bag else {}
    names = [m.name for m in models]
    t1 = np.array([t[0] for t in thresholds])
    t2 = np.array([t[1] for t in thresholds])
    misses: dict = {}
    fas: dict = {}
    miss_examples, fa_examples = [], []
    for fr in truth.sorted_frames():
        if fr.camera is None or fr.pose is None:
            continue
        cands = dets.get(fr.key)
        cands = empty(DETECTION_DTYPE, 0) if cands is None else cands
        gates = (ev.ground_gates(fr.truth["class_id"], models),
                 ev.pixel_gates(fr.truth, models, fr.camera, fr.pose))
        aware = ev.prepare_frame(fr.source, fr.stamp_ns, fr.truth, cands, *gates)
        agnostic = ev.prepare_frame(fr.source, fr.stamp_ns, fr.truth, cands, *gates, class_agnostic=True)
        declared = cands["declared"].astype(bool) if len(cands) else np.zeros(0, bool)
        out, took = ev.assign(aware, declared)
        _, took_any = ev.assign(agnostic, declared)
        found = np.zeros(len(fr.truth), bool)
        found[took[took >= 0]] = True
        where = {"frame": f"{fr.source} @ {fr.stamp_ns}"}
        for t in np.flatnonzero(aware.present & ~found):
            cls = names[int(fr.truth["class_id"][t])]
            on = [d for d in np.flatnonzero(took_any == t) if int(cands["class_id"][d]) != int(fr.truth["class_id"][t])]
            if on:
                reason, z, source = f"declared as {names[int(cands['class_id'][on[0]])]}", _z(cands, on[0]), "own"
            else:
                reason, z = _why(aware, agnostic, cands, t, t1, t2)
                source = "own"
                if reason == "no candidate" and fr.key in probe:
                    pc = probe[fr.key]
                    reason, z = _why(ev.prepare_frame(fr.source, fr.stamp_ns, fr.truth, pc, *gates),
                                     ev.prepare_frame(fr.source, fr.stamp_ns, fr.truth, pc, *gates, class_agnostic=True),
                                     pc, t, t1, t2)
                    source = "probe" if z["z1"] is not None else "own"
            _count(misses, cls, reason, z)
            miss_examples.append({**where, "class": cls, "reason": reason, **z, "from": source,
                                  "u": float(fr.truth["u"][t]), "v": float(fr.truth["v"][t]),
                                  "visible": float(fr.truth["visible"][t])})
        for d in np.flatnonzero(out == ev.FALSE_ALARM):
            cls = names[int(cands["class_id"][d])]
            same = aware.distance[d] < np.inf
            near = agnostic.distance[d] < np.inf
            if np.any(same):
                reason = "duplicate"
            elif np.any(near & aware.present):
                other = int(fr.truth["class_id"][np.flatnonzero(near & aware.present)[0]])
                reason = f"wrong class on a {names[other]}"
            else:
                reason = "clutter"
            z = _z(cands, d)
            _count(fas, cls, reason, z)
            fa_examples.append({**where, "class": cls, "reason": reason, **z, "score": float(cands["score"][d]),
                                "u": float(cands["u"][d]), "v": float(cands["v"][d])})
    miss_examples.sort(key=lambda e: -(e["z1"] if e["z1"] is not None else -1.0))
    fa_examples.sort(key=lambda e: -e["score"])
    return {"thresholds": {n: [float(a), float(b)] for n, a, b in zip(names, t1, t2)},
            "missed": _finish(misses), "false_alarms": _finish(fas),
            "missed_examples": miss_examples[:examples], "false_alarm_examples": fa_examples[:examples]}


def _why(aware, agnostic, cands, t: int, t1, t2) -> tuple[str, dict]:
    """The reason target t has no declared detection of its class among `cands` (not a
    class confusion), and the z1 / z2 of the candidate concerned."""
    own = np.flatnonzero(aware.can_match[:, t]) if len(cands) else np.zeros(0, int)
    if len(own):
        best = own[np.argmax(cands["score"][own])]
        c = int(cands["class_id"][best])
        low1, low2 = cands["z1"][best] < t1[c], cands["z2"][best] < t2[c]
        reason = ("z1 < t1 and z2 < t2" if low1 and low2 else "z1 < t1" if low1 else
                  "z2 < t2" if low2 else "passes t1 and t2, not declared")
        return reason, _z(cands, best)
    if t in ev.never_proposed(agnostic):
        return "no candidate", _z(cands, None)
    near = np.flatnonzero(agnostic.can_match[:, t])
    return "only other classes' candidates", _z(cands, near[np.argmax(cands["score"][near])])


def _z(cands, i) -> dict:
    if i is None:
        return {"z1": None, "z2": None}
    return {"z1": float(cands["z1"][i]), "z2": float(cands["z2"][i])}


def _count(table: dict, cls: str, reason: str, z: dict) -> None:
    e = table.setdefault(cls, {}).setdefault(reason, {"count": 0, "z1": [], "z2": []})
    e["count"] += 1
    if z["z1"] is not None:
        e["z1"].append(z["z1"])
        e["z2"].append(z["z2"])


def _finish(table: dict) -> dict:
    """Counts with the z1 / z2 ranges (min, median, max) instead of the value lists."""
    out = {}
    for cls, reasons in table.items():
        out[cls] = {}
        for reason, e in sorted(reasons.items(), key=lambda kv: -kv[1]["count"]):
            rng = lambda v: [float(np.min(v)), float(np.median(v)), float(np.max(v))] if v else None
            out[cls][reason] = {"count": e["count"], "z1": rng(e["z1"]), "z2": rng(e["z2"])}
    return out


# --- gathering ---------------------------------------------------------------------------------

def _read_json(path: str) -> dict:
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: no readable atr evaluate summary ({e})") from None


def _operating(d: dict | None, max_fa: float) -> SweepPoint | None:
    if not d:
        return None
    return SweepPoint(float("nan"), d["hits"], d["present"], d["false_alarms"], d["frames"], max_fa)


def _never_proposed(e: dict, present) -> str:
    """A detector variant's targets that no candidate came near (`atr evaluate`'s
    never_proposed), of the condition's present targets; empty for a comparator."""
    n = e.get("never_proposed")
    return "" if not n else f"{n['count']} / {present}"


def _method_entry(summary: dict, name: str, sweeps: dict, curve: str) -> dict:
    m = summary["methods"][name]
    pts = sweeps[curve]
    conf = m.get("confusion")
    return {"auc": m["auc"], "pd_at_fa": m.get("pd_at_fa", {}),
            "declared": m.get("operating"), "agnostic": m.get("operating_agnostic"), "confusion": conf,
            "points": [[p.threshold, p.hits, p.false_alarms] for p in pts]}


def collect(suite) -> dict:
    from atr_ros.core.models import load_targets
    models = load_targets(suite.cfg.targets_file)
    out = {"config": suite.cfg.source, "targets_file": suite.cfg.targets_file,
           "classes": [m.name for m in models], "frames_per_seed": suite.cfg.frames_per_seed,
           "variants": {k: v for k, v in suite.variants.items()}, "comparator_params": suite.cfg.comparator_params,
           "haar_model": suite.haar_model, "haar": None, "probe": list(suite.cfg.probe), "splits": {}}
    if suite.haar_model:
        meta = _read_json(os.path.join(suite.haar_model, "model.json"))
        out["haar"] = {"train_seconds": meta.get("train_seconds"), "size_bytes": meta.get("size_bytes"),
                       "frames": meta.get("frames"), "window": meta.get("window"),
                       "classes": {n: {k: c.get(k) for k in ("stages", "stumps", "positives", "views", "hit_rate",
                                                             "pool_false_alarm", "false_alarms_per_frame", "stopped",
                                                             "cross_class_negatives", "train_seconds", "size_bytes")}
                                   for n, c in meta.get("classes", {}).items()}}
    curves: dict = {}
    for cell in suite.cells:
        split = out["splits"].setdefault(cell.split, {"seeds": list(cell.seeds), "conditions": {}})
        entry = {"frames": None, "present": None, "methods": {}, "failures": {}}
        for variant, folder in cell.evals.items():
            summary = _read_json(os.path.join(folder, "summary.json"))
            sweeps = read_score_sweeps(os.path.join(folder, "points.csv"))
            entry["frames"], entry["present"] = summary["frames"], summary["present"]
            name = f"dual: {variant}"
            e = entry["methods"][name] = _method_entry(summary, "dual", sweeps, "dual")
            e["thresholds"] = dict(zip(summary["classes"], summary["thresholds"]))
            e["never_proposed"] = summary.get("never_proposed")
            op = _operating(summary["methods"]["dual"]["operating"], summary["max_false_alarms"])
            if variant == PROBE_VARIANT:
                # diagnostic: its "declared" detections are every candidate above the lowered thresholds
                e["declared"] = e["agnostic"] = e["confusion"] = op = None
            curves[(cell.split, cell.condition, name)] = (sweeps["dual"], op)
            if variant != PROBE_VARIANT:
                entry["failures"][variant] = failure_modes(cell.sim, cell.det[variant], models, summary["thresholds"],
                                                           probe_bag=cell.det.get(PROBE_VARIANT))
        for folder in cell.compare.values():
            summary = _read_json(os.path.join(folder, "summary.json"))
            sweeps = read_score_sweeps(os.path.join(folder, "points.csv"))
            for name in COMPARATORS:
                if name in summary["methods"] and name in sweeps:
                    entry["methods"][name] = _method_entry(summary, name, sweeps, name)
                    curves[(cell.split, cell.condition, name)] = (sweeps[name], _operating(
                        summary["methods"][name]["operating"], summary["max_false_alarms"]))
        split["conditions"][cell.condition] = entry
    return out, curves


# --- writing -------------------------------------------------------------------------------------

def _f(v, fmt=".2f") -> str:
    return "–" if v is None or v != v else format(v, fmt)


def _declared(m: dict) -> str:
    d = m.get("declared")
    return "–" if not d else f"{d['pd']:.2f} / {d['fa_per_frame']:.2f}"


def _class_pd(m: dict) -> str:
    c = m.get("confusion")
    return "–" if not c else f"{c['pd_class_correct']:.2f} / {c['pd_class_agnostic']:.2f}"


def overview_figure(path: str, split: str, conds: dict, methods: list[str]) -> None:
    import matplotlib.pyplot as plt
    names = list(conds)
    fig, axes = plt.subplots(1, 2, figsize=(12, 3.8), dpi=100)
    width = 0.8 / max(1, len(methods))
    for k, m in enumerate(methods):
        x = np.arange(len(names)) + (k - (len(methods) - 1) / 2) * width
        soft = [conds[c]["methods"].get(m, {}).get("pd_at_fa", {}).get("0.05") for c in names]
        axes[0].bar(x, [v or 0 for v in soft], width, label=m, color=report._colour(m), alpha=0.55 + 0.45 * (k % 2))
        dec = [(conds[c]["methods"].get(m) or {}).get("declared") for c in names]
        if any(dec):
            axes[1].bar(x, [d["pd"] if d else 0 for d in dec], width, label=m, color=report._colour(m),
                        alpha=0.55 + 0.45 * (k % 2))
            for xi, d in zip(x, dec):
                if d:
                    axes[1].text(xi, d["pd"] + 0.02, f"{d['fa_per_frame']:.2g}", ha="center", fontsize=6, rotation=90)
    axes[0].set_title(f"{split}: best Pd at <= 0.05 false alarms per frame (score swept)", fontsize=9)
    axes[1].set_title(f"{split}: Pd at the declared operating point (numbers: FA per frame)", fontsize=9)
    for ax in axes:
        ax.set_xticks(range(len(names)), names, fontsize=8)
        ax.set_ylim(0, 1.1)
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _colours(methods) -> dict:
    duals = [m for m in methods if m.startswith("dual: ")]
    out = {m: c for m, c in zip([d for d in duals[1:] if d != f"dual: {PROBE_VARIANT}"], VARIANT_COLOURS)}
    out[f"dual: {PROBE_VARIANT}"] = "tab:gray"
    return out


def roc_grid(path: str, split: str, conds: dict, curves: dict) -> None:
    """Every condition's ROC (all methods) side by side."""
    import matplotlib.pyplot as plt
    names = list(conds)
    cols = min(3, len(names))
    rows = -(-len(names) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 3.7 * rows), dpi=80, squeeze=False)
    for ax, name in zip(axes.flat, names):
        c = conds[name]
        own = {m: curves[(split, name, m)] for m in c["methods"]}
        report.roc_axes(ax, {m: pts for m, (pts, _) in own.items()}, False, 1.0,
                        {m: op for m, (_, op) in own.items() if op is not None},
                        f"{split} / {name} ({c['frames']} frames, {c['present']} targets)",
                        {m: e["auc"] for m, e in c["methods"].items()}, legend_size=5.5,
                        colours=_colours(c["methods"]))
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _blocks(res: dict) -> list[tuple]:
    variants = ", ".join(f"`{k}` ({'no params file' if v is None else os.path.basename(v)})"
                         for k, v in res["variants"].items() if k != PROBE_VARIANT)
    if PROBE_VARIANT in res["variants"]:
        variants += (f"; and `{PROBE_VARIANT}`, a diagnostic run with the default parameters and every class's "
                     f"thresholds lowered to t1 {res['probe'][0]:g}, t2 {res['probe'][1]:g}: its score-swept ROC "
                     "shows how well the dual statistic ranks targets above clutter when the thresholds let "
                     "nearly every candidate through (it has no operating point of its own)")
    blocks: list[tuple] = [
        ("h1", "atr suite: the detector's robustness suite"),
        ("p", f"Suite `{res['config']}`, classes {', '.join(res['classes'])} (`{os.path.basename(res['targets_file'])}`, "
              f"no thresholds), {res['frames_per_seed']} frames per seed. Detector variants: {variants}. "
              f"Comparators with detector parameters {res['comparator_params']}"
              + (f"; Haar cascade `{res['haar_model']}`" if res["haar_model"] else "") + ". "
              "Evaluation seeds are for reporting only: never choose anything by them."),
        ("p", "Columns: **declared** = Pd / false alarms per frame of the detections the method declares "
              "(the detector's thresholds, the cascade's trained stages); **Pd ≤ 0.05**, **Pd ≤ 0.1** = best Pd "
              "of the score sweep within that many false alarms per frame; **ROC area** over 0-1 false alarms "
              "per frame; **class-correct / any class** = Pd with the class required, and with any class "
              "accepted, of the declared detections (for S and matchTemplate: above the threshold of their "
              "best Pd within 0.1 FA/frame)."),
    ]
    if res["haar"]:
        h = res["haar"]
        rows = [[n, c["stages"], c["stumps"], c["positives"], c["cross_class_negatives"], _f(c["hit_rate"], ".3f"),
                 _f(c["false_alarms_per_frame"]), c["stopped"] or "all stages", _f(c["train_seconds"], ".0f")]
                for n, c in h["classes"].items()]
        blocks += [("h2", "Haar cascade"),
                   ("p", f"{h['window']} px window, trained on {h['frames']} frames in {_f(h['train_seconds'], '.0f')} s, "
                         f"{h['size_bytes']} bytes of OpenCV XML."),
                   ("table", ["class", "stages", "stumps", "positives", "other-class negatives", "train hit rate",
                              "background windows / frame", "stopped", "s"], rows)]
    for split, sd in res["splits"].items():
        conds = sd["conditions"]
        methods = list(dict.fromkeys(m for c in conds.values() for m in c["methods"]))
        rows = []
        for cname, c in conds.items():
            for m in methods:
                e = c["methods"].get(m)
                if e:
                    rows.append([cname, m, _declared(e), _f(e["pd_at_fa"].get("0.05")), _f(e["pd_at_fa"].get("0.1")),
                                 _f(e["auc"], ".3f"), _class_pd(e), _never_proposed(e, c["present"])])
        n_frames = {c["frames"] for c in conds.values()}
        blocks += [("h2", f"{split} split"),
                   ("p", f"Seeds {sd['seeds'][0]}-{sd['seeds'][-1]} ({len(sd['seeds'])} seeds), "
                         f"{'/'.join(str(n) for n in sorted(n_frames))} frames per condition."),
                   ("table", ["condition", "method", "declared Pd / FA per frame", "Pd ≤ 0.05", "Pd ≤ 0.1",
                              "ROC area", "Pd class-correct / any class", "never proposed / present"], rows),
                   ("img", f"{split}_overview.png", f"{split}: every condition at a glance"),
                   ("img", f"{split}_roc.png", f"{split}: every condition's ROC")]
        blocks += [("img", f"{split}_confusion_{m.split(': ')[1]}.png", f"{split}: {m}, class confusion in every condition")
                   for m in methods if m.startswith("dual: ") and m != f"dual: {PROBE_VARIANT}"]
        for cname, c in conds.items():
            blocks += [("h2", f"{split} / {cname}"),
                       ("p", f"{c['frames']} frames, {c['present']} targets present (visible ≥ 0.5)."),
                       ("img", f"{split}_{cname}_roc.png", f"{split} / {cname}: ROC of every method"),
                       ("img", f"{split}_{cname}_confusion.png", f"{split} / {cname}: class confusion")]
            if split == "evaluation":
                blocks.append(("p", "The evaluation split is for reporting: its failure modes are left out here "
                                    "(diagnose on the tuning split; suite.json keeps the counts)."))
                continue
            for variant, fm in c["failures"].items():
                rows = [[cls, r, e["count"], _rng(e["z1"]), _rng(e["z2"])]
                        for cls, reasons in fm["missed"].items() for r, e in reasons.items()]
                rows += [[cls, f"false alarm: {r}", e["count"], _rng(e["z1"]), _rng(e["z2"])]
                         for cls, reasons in fm["false_alarms"].items() for r, e in reasons.items()]
                th = ", ".join(f"{k} {a:.2f}/{b:.2f}" for k, (a, b) in fm["thresholds"].items())
                blocks += [("p", f"**dual: {variant}**: misses and false alarms at the declared point "
                                 f"(t1/t2: {th}); z1, z2 as min / median / max of the candidates concerned "
                                 "(for a target with no candidate of its own, those of the probe run, "
                                 "whose thresholds are lower).")]
                if rows:
                    blocks.append(("table", ["class", "why", "count", "z1", "z2"], rows))
                ex = [[e["frame"], e["class"], ("missed: " if "from" in e else "false alarm: ") + e["reason"],
                       _f(e["z1"]), _f(e["z2"]), e.get("from", "own"), f"{e['u']:.0f}, {e['v']:.0f}"]
                      for e in fm["missed_examples"] + fm["false_alarm_examples"]]
                if ex:
                    blocks.append(("table", ["frame", "class", "what", "z1", "z2", "z from", "u, v"], ex))
    return blocks


def _rng(v) -> str:
    return "–" if not v else f"{v[0]:.2f} / {v[1]:.2f} / {v[2]:.2f}"


def write(suite) -> str:
    """Write DIR/report (replaced whole when complete); returns the path of its summary.html."""
    res, curves = collect(suite)
    target = os.path.join(suite.out, "report")
    tmp = tempfile.mkdtemp(prefix=".report-", dir=suite.out)
    try:
        for split, sd in res["splits"].items():
            conds = sd["conditions"]
            methods = list(dict.fromkeys(m for c in conds.values() for m in c["methods"]))
            overview_figure(os.path.join(tmp, f"{split}_overview.png"), split, conds, methods)
            roc_grid(os.path.join(tmp, f"{split}_roc.png"), split, conds, curves)
            for m in methods:
                if m.startswith("dual: ") and m != f"dual: {PROBE_VARIANT}":
                    report.confusion_figure(os.path.join(tmp, f"{split}_confusion_{m.split(': ')[1]}.png"),
                                            [(name, c["methods"][m]["confusion"]) for name, c in conds.items()
                                             if c["methods"].get(m, {}).get("confusion")], f"{split}: {m}")
            for cname, c in conds.items():
                own = {m: curves[(split, cname, m)] for m in c["methods"]}
                import matplotlib.pyplot as plt
                fig, ax = plt.subplots(figsize=(6.4, 4.6), dpi=110)
                report.roc_axes(ax, {m: pts for m, (pts, _) in own.items()}, False, 1.0,
                                {m: op for m, (_, op) in own.items() if op is not None},
                                f"{split} / {cname}: {c['frames']} frames, {c['present']} targets",
                                {m: e["auc"] for m, e in c["methods"].items()}, colours=_colours(c["methods"]))
                fig.tight_layout()
                fig.savefig(os.path.join(tmp, f"{split}_{cname}_roc.png"))
                plt.close(fig)
                panels = [(m, e["confusion"]) for m, e in c["methods"].items() if e.get("confusion")]
                report.confusion_figure(os.path.join(tmp, f"{split}_{cname}_confusion.png"), panels,
                                        f"{split} / {cname}")
        with open(os.path.join(tmp, "suite.json"), "w") as f:
            json.dump(json_safe(res), f, indent=1, allow_nan=False)
        report.write_summary(tmp, _blocks(res), "atr suite")
        publish_dir(tmp, target)
        tmp = None
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    return os.path.join(target, "summary.html")
