"""The evaluation report: ROC figures (matplotlib, Agg), and a one-page summary written twice from
the same blocks, as Markdown (figures linked) and as self-contained HTML (figures inline as
base64 PNG).

A summary is a list of blocks: ``("h1"|"h2", text)``, ``("p", text)`` (Markdown-style `code`
and **bold** are kept in the .md and rendered in the .html), ``("table", headers, rows)`` and
``("img", file name, caption)``.
"""
from __future__ import annotations

import base64
import html
import os
import re
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from atr_ros.core.evaluate import SweepPoint, best_pd_at, points_auc  # noqa: E402

#: line styles per curve label prefix (the same method looks the same in every figure)
COLOURS = {"dual": "tab:blue", "single": "tab:orange", "matchtemplate": "tab:green", "haar": "tab:red",
           "fused (final": "tab:brown", "fused_final": "tab:brown", "fused": "tab:purple",
           "t1": "tab:cyan", "t2": "tab:olive"}


def _colour(label: str):
    for key, c in COLOURS.items():
        if label.lower().startswith(key):
            return c
    return None


def roc_figure(path: str, curves: dict[str, Sequence[SweepPoint]], normalised: bool, x_max: float,
               operating: dict[str, SweepPoint] | None = None, title: str = "",
               aucs: dict[str, float] | None = None, xlabel: str | None = None) -> None:
    """Pd against false alarms per frame (or the normalised false-alarm rate): each curve as the
    best Pd reachable within a false-alarm budget (the staircase the ROC area integrates), its
    swept points as dots, and the operating points of the configured thresholds as stars."""
    fig, ax = plt.subplots(figsize=(6.4, 4.6), dpi=110)
    roc_axes(ax, curves, normalised, x_max, operating, title, aucs, xlabel)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def roc_axes(ax, curves: dict[str, Sequence[SweepPoint]], normalised: bool, x_max: float,
             operating: dict[str, SweepPoint] | None = None, title: str = "",
             aucs: dict[str, float] | None = None, xlabel: str | None = None, legend_size: float = 7,
             colours: dict[str, str] | None = None) -> None:
    """`roc_figure`'s plot, drawn into the matplotlib axes `ax`; `colours` (label -> colour)
    overrides the colours by label prefix."""
    colour = lambda label: (colours or {}).get(label) or _colour(label)
    styles = ("-", "--", "-.", ":")          # curves that coincide stay distinguishable
    for i, (label, pts) in enumerate(curves.items()):
        fa = [p.fa_rate if normalised else p.fa_per_frame for p in pts]
        pd = [p.pd for p in pts]
        xs = sorted({0.0, x_max, *[f for f in fa if f == f and f <= x_max]})
        ys = best_pd_at(fa, pd, xs)
        name = label if not aucs or label not in aucs else f"{label} (AUC {aucs[label]:.3f})"
        ax.step(xs, ys, where="post", color=colour(label), label=name, lw=2.6 - 0.4 * (i % 4),
                ls=styles[i % len(styles)])
        ax.plot([f for f in fa if f <= x_max], [p for f, p in zip(fa, pd) if f <= x_max], ".",
                color=colour(label), ms=3, alpha=0.5)
    for label, op in (operating or {}).items():
        f = op.fa_rate if normalised else op.fa_per_frame
        if f == f and op.pd == op.pd:
            ax.plot([min(f, x_max)], [op.pd], "*", ms=13, color=colour(label), mec="k",
                    label=f"{label} at its thresholds (Pd {op.pd:.2f}, {f:.3g})")
    ax.set_xlim(0, x_max)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel(xlabel or ("normalised false-alarm rate (false alarms / max possible)" if normalised
                             else "false alarms per frame"))
    ax.set_ylabel("probability of detection Pd")
    ax.grid(alpha=0.3)
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=legend_size, loc="lower right")


def threshold_figure(path: str, sweeps: dict[str, Sequence[SweepPoint]], title: str = "") -> None:
    """Pd (solid) and false alarms per frame (dashed) against each swept threshold."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=110)
    ax2 = ax.twinx()
    for label, pts in sweeps.items():
        t = [p.threshold for p in pts[:-1]]         # the last point sits above every value
        ax.plot(t, [p.pd for p in pts[:-1]], "-", color=_colour(label), label=f"Pd, {label}")
        ax2.plot(t, [p.fa_per_frame for p in pts[:-1]], "--", color=_colour(label), label=f"FA/frame, {label}")
    ax.set_xlabel("threshold")
    ax.set_ylabel("Pd (solid)")
    ax2.set_ylabel("false alarms per frame (dashed)")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.set_title(title, fontsize=10)
    lines = ax.get_legend_handles_labels()
    lines2 = ax2.get_legend_handles_labels()
    ax.legend(lines[0] + lines2[0], lines[1] + lines2[1], fontsize=7, loc="center right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def confusion_grid(matrix, missed, false_alarms) -> "np.ndarray":
    """The confusion as one (n + 1) x (n + 1) table: rows the true classes then 'false alarm',
    columns the declared classes then 'missed'; the corner is empty (0)."""
    import numpy as np
    m = np.asarray(matrix, dtype=np.int64)
    n = len(m)
    grid = np.zeros((n + 1, n + 1), np.int64)
    grid[:n, :n] = m
    grid[:n, n] = np.asarray(missed, np.int64)
    grid[n, :n] = np.asarray(false_alarms, np.int64)
    return grid


def crops_figure(path: str, crops: list[tuple[str, object]], title: str = "", per_row: int = 6) -> None:
    """Image crops (title, uint8 2-D array) in a grid, grey levels as they are (no stretch), a
    cross at each crop's centre."""
    n = max(1, len(crops))
    rows = -(-n // per_row)
    cols = min(n, per_row)
    fig, axes = plt.subplots(rows, cols, figsize=(1.7 * cols, 1.85 * rows + 0.3), dpi=110, squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, (label, crop) in zip(axes.ravel(), crops):
        ax.imshow(crop, cmap="gray", vmin=0, vmax=255, interpolation="nearest")
        h, w = crop.shape
        ax.plot([w / 2 - 0.5], [h / 2 - 0.5], "+", color="tab:red", markersize=8, markeredgewidth=0.8)
        ax.set_title(label, fontsize=6)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def confusion_figure(path: str, panels: list[tuple[str, dict]], title: str = "") -> None:
    """One panel per (label, confusion) -- a confusion as atr evaluate's summary.json writes it
    (classes, matrix, missed, false_alarms): true class (rows) against declared class (columns),
    plus the missed targets and the false alarms; colour = share of the row."""
    import numpy as np
    n = max(1, len(panels))
    fig, axes = plt.subplots(1, n, figsize=(3.3 * n + 0.4, 3.6), dpi=110, squeeze=False)
    for ax, (label, c) in zip(axes[0], panels):
        grid = confusion_grid(c["matrix"], c["missed"], c["false_alarms"])
        k = len(c["classes"])
        rows = grid.sum(axis=1, keepdims=True)
        share = np.where(rows > 0, grid / np.maximum(rows, 1), 0.0)
        ax.imshow(share, cmap="Blues", vmin=0, vmax=1)
        for (i, j), v in np.ndenumerate(grid):
            if i == k and j == k:
                continue
            ax.text(j, i, str(v), ha="center", va="center", fontsize=8,
                    color="white" if share[i, j] > 0.6 else "black")
        ax.set_xticks(range(k + 1), list(c["classes"]) + ["missed"], rotation=35, ha="right", fontsize=7)
        ax.set_yticks(range(k + 1), list(c["classes"]) + ["false alarm"], fontsize=7)
        ax.set_xlabel("declared class", fontsize=8)
        ax.set_ylabel("true class", fontsize=8)
        pc, pa = c.get("pd_class_correct"), c.get("pd_class_agnostic")
        sub = f"Pd {pc:.2f} class-correct, {pa:.2f} any class" if pc is not None and pa is not None else ""
        ax.set_title(f"{label}\n{sub}", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def confusion_table(c: dict) -> tuple[list[str], list[list]]:
    """Headers and rows of a confusion (summary.json layout) as a Markdown table."""
    grid = confusion_grid(c["matrix"], c["missed"], c["false_alarms"])
    k = len(c["classes"])
    headers = ["true \\ declared"] + list(c["classes"]) + ["missed"]
    rows = [[name] + [str(v) for v in grid[i]] for i, name in enumerate(c["classes"])]
    rows.append(["false alarm"] + [str(v) for v in grid[k, :k]] + [""])
    return headers, rows


# --- the summary -------------------------------------------------------------------------------

def _md_cell(v) -> str:
    return str(v).replace("|", "\\|").replace("\n", " ")


def to_markdown(blocks: list[tuple]) -> str:
    out = []
    for b in blocks:
        kind = b[0]
        if kind == "h1":
            out.append(f"# {b[1]}\n")
        elif kind == "h2":
            out.append(f"## {b[1]}\n")
        elif kind == "p":
            out.append(f"{b[1]}\n")
        elif kind == "table":
            headers, rows = b[1], b[2]
            out.append("| " + " | ".join(_md_cell(h) for h in headers) + " |")
            out.append("|" + "---|" * len(headers))
            out.extend("| " + " | ".join(_md_cell(c) for c in r) + " |" for r in rows)
            out.append("")
        elif kind == "img":
            out.append(f"![{b[2]}]({b[1]})\n\n*{b[2]}*\n")
        else:
            raise ValueError(f"unknown summary block {kind!r}")
    return "\n".join(out) + "\n"


def _inline(text: str) -> str:
    t = html.escape(text)
    t = re.sub(r"`([^`]+)`", r"<code>\1</code>", t)
    return re.sub(r"\*\*([^*]+)\*\*", r"<b>\1</b>", t)


def to_html(blocks: list[tuple], folder: str, title: str) -> str:
    """Self-contained HTML: images read from `folder` and inlined as data: URIs."""
    body = []
    for b in blocks:
        kind = b[0]
        if kind in ("h1", "h2"):
            body.append(f"<{kind}>{_inline(b[1])}</{kind}>")
        elif kind == "p":
            body.append(f"<p>{_inline(b[1])}</p>")
        elif kind == "table":
            head = "".join(f"<th>{_inline(str(h))}</th>" for h in b[1])
            rows = "".join("<tr>" + "".join(f"<td>{_inline(str(c))}</td>" for c in r) + "</tr>" for r in b[2])
            body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>")
        elif kind == "img":
            with open(os.path.join(folder, b[1]), "rb") as f:
                data = base64.b64encode(f.read()).decode("ascii")
            body.append(f'<figure><img alt="{html.escape(b[2])}" src="data:image/png;base64,{data}">'
                        f"<figcaption>{_inline(b[2])}</figcaption></figure>")
    style = ("body{font-family:sans-serif;max-width:60em;margin:2em auto;line-height:1.4}"
             "table{border-collapse:collapse;margin:1em 0;font-size:90%}"
             "td,th{border:1px solid #bbb;padding:2px 8px;text-align:right}th{background:#eee}"
             "img{max-width:100%}figure{margin:1em 0}figcaption{font-style:italic;font-size:90%}")
    return (f"<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>{html.escape(title)}</title>"
            f"<style>{style}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")


def write_summary(folder: str, blocks: list[tuple], title: str) -> tuple[str, str]:
    """summary.md and summary.html in `folder`; returns their paths."""
    md, page = os.path.join(folder, "summary.md"), os.path.join(folder, "summary.html")
    with open(md, "w") as f:
        f.write(to_markdown(blocks))
    with open(page, "w") as f:
        f.write(to_html(blocks, folder, title))
    return md, page


# --- the evaluation summary ----------------------------------------------------------------------

def _f(v, fmt=".3f") -> str:
    return "N/A" if v is None or v != v else format(v, fmt)


def _range(lo, hi) -> str:
    return "N/A" if lo is None else f"{lo:.3f} – {hi:.3f}"


def summary_blocks(res: dict, descriptions: dict) -> list[tuple]:
    """The one-page summary of an `atr evaluate` result (see tools/evaluate.py)."""
    m = res["methods"]
    th = ", ".join(f"{c} ({t1:.2f}, {t2:.2f})" for c, (t1, t2) in zip(res["classes"], res["thresholds"]))
    blocks: list[tuple] = [
        ("h1", "ATR evaluation"),
        ("p", f"Truth `{os.path.basename(res['inputs']['truth'])}`, detections "
              f"`{os.path.basename(res['inputs']['detections'])}`"
              + (f", fused `{os.path.basename(res['inputs']['fused'])}`" if res["inputs"]["fused"] else "")
              + f". **{res['frames']} frames** from {', '.join(res['sources'])}; **{res['present']} targets "
              f"present** (visible ≥ 0.5), {res['dont_care']} partly hidden (don't care). "
              f"Classes and thresholds (t1, t2): {th}; a = {res['a']:.2f}."),
        ("h2", "Detection performance"),
        ("table", ["method", "what", f"ROC area (≤ {res['fa_max']:g} FA/frame)",
                   f"normalised ROC area (rate ≤ {res['fa_rate_max']:g})", "Pd at thresholds",
                   "FA/frame at thresholds", "FA rate at thresholds"],
         [[n, descriptions.get(n, ""), _f(r.auc), _f(r.auc_norm),
           _f(r.operating.pd if r.operating else None), _f(r.operating.fa_per_frame if r.operating else None),
           _f(r.operating.fa_rate if r.operating else None, ".2e")] for n, r in m.items()]),
        ("img", "roc.png", "Pd against false alarms per frame; stars: the configured thresholds"),
        ("img", "roc_normalised.png", "Pd against the thesis' normalised false-alarm rate"),
    ]
    budgets = sorted({f for r in m.values() for f in r.pd_at_fa})
    confused = {n: r for n, r in m.items() if r.confusion is not None}
    blocks += [
        ("h2", "Within a false-alarm budget, and by class"),
        ("p", "Best Pd of each method's score sweep with at most the given false alarms per frame; Pd with "
              "class-agnostic matching (a detection of any class may take a target) against the class-correct "
              "Pd, and the class confusion, for the declared detections (dual, haar) or, for a method that "
              "declares nothing, for those above the threshold of its best Pd within the larger budget."),
        ("table", ["method"] + [f"Pd at ≤ {f:g} FA/frame" for f in budgets]
         + ["counted at", "Pd class-correct", "Pd any class", "FA/frame"],
         [[n] + [_f(r.pd_at_fa.get(f)) for f in budgets]
          + [r.confusion_at or "N/A", _f(r.confusion.pd_class_correct if r.confusion else None),
             _f(r.agnostic.pd if r.agnostic else None), _f(r.agnostic.fa_per_frame if r.agnostic else None)]
          for n, r in m.items() if r.unit == "frame"]),
    ]
    for n, r in confused.items():
        c = res.get("confusion", {}).get(n)
        if c is None:
            continue
        blocks += [("p", f"**{n}** confusion ({r.confusion_at}): rows the true class, columns the declared "
                         "class; 'missed' = present targets nothing matched, 'false alarm' = detections that "
                         "matched no target."),
                   ("table", *confusion_table(c))]
    if confused:
        blocks.append(("img", "confusion.png", "Class confusion: true class against declared class"))
    unproposed = res.get("never_proposed")
    if unproposed is not None:
        by_class = ", ".join(f"{c} {n}" for c, n in unproposed["by_class"].items() if n)
        off = unproposed.get("registered_off", 0)
        blocks += [("h2", "Targets never proposed"),
                   ("p", f"{unproposed['count']} of the {res['present']} present targets have no candidate of any "
                         "class near them, on the ground (their gate) or in the image (their pixel gate), at any "
                         "score: no threshold finds them"
                         + (f" ({by_class})" if by_class else "") + ". Every one is listed in "
                         "`never_proposed.csv` (namespace, stamp, class, pixel)"
                         + (f"; the first {len(unproposed['crops'])} are shown, 64 x 64 pixels around each."
                            if unproposed["crops"] else ".")
                         + (f" {off} more have a candidate on them in the image that the frame's pose registers "
                            "outside their ground gate: scored as missed, an error of the pose, not of the search."
                            if off else ""))]
        if unproposed["crops"]:
            blocks.append(("img", "never_proposed.png", "Targets no candidate came near: the image around each"))
    blocks += [
        ("h2", "Dual statistic: one threshold varied, the other fixed"),
        ("p", "As in the thesis (section 3.4): t1 swept with each class's t2 fixed, and t2 swept with t1 "
              "fixed, next to the sweep over the dual score. The detections bag holds only candidates "
              f"that passed the detector's t1 (lowest z1 recorded: {_f(res['dual_z1_floor'])}), so t1 "
              "sweeps below that floor cannot add detections; the curves then stay flat."),
        ("table", ["sweep", f"ROC area (≤ {res['fa_max']:g} FA/frame)"],
         [["score", _f(m["dual"].auc)]] + [[k, _f(points_auc(v, res["fa_max"]))] for k, v in m["dual"].sweeps.items()]),
        ("img", "roc_thresholds.png", "ROC of each threshold sweep (thesis Fig. 3.16)"),
        ("img", "thresholds.png", "Pd and false alarms per frame against each threshold"),
    ]
    if "fused" in m:
        fu = m["fused"]
        rows = [[f"single frame, {s}", _f(p.pd), _f(p.fa_per_frame), str(p.frames)]
                for s, p in m["dual"].per_source.items()]
        op = m["dual"].operating
        rows.append(["single frame, all UAVs", _f(op.pd), _f(op.fa_per_frame), str(op.frames)])
        if fu.operating is not None:
            rows.append(["fused, every fused map", _f(fu.operating.pd), _f(fu.operating.fa_per_frame),
                         str(fu.operating.frames)])
        if fu.final is not None:
            rows.append(["fused, final map", _f(fu.final.pd), _f(fu.final.fa_per_frame), "1"])
        blocks += [
            ("h2", "Single frame against fused (chapter 5)"),
            ("p", "A fused map is scored like a frame: a scenario target counts as present once some UAV "
                  "frame has seen it (visible ≥ 0.5) at or before the map's stamp; fused targets carry "
                  "world positions, matched by the ground gate. Declared flags give the operating points; "
                  f"ROC areas: single frame {_f(m['dual'].auc)}, fused over every map {_f(fu.auc)}"
                  + (f", final map {_f(m['fused_final'].auc)}" if "fused_final" in m else "") + "."),
            ("table", ["output", "Pd", "false alarms per frame / per map", "frames / maps"], rows),
            ("img", "roc_fused.png", "Single-frame detections against the fused maps"),
        ]
    if res.get("haar"):
        h = res["haar"]
        rows = [[n, c["stages"], c["stumps"], c["positives"], f"{c['train_seconds']:.1f}", c["size_bytes"],
                 _f(c["hit_rate"]), _f(c["pool_false_alarm"], ".2e")] for n, c in h["classes"].items()]
        blocks += [
            ("h2", "Training-based baseline (chapter 4)"),
            ("p", f"Haar-like features (scikit-image types plus Lienhart's upright line and centre-surround "
                  f"features), AdaBoost stumps per stage, {h['window']}x{h['window']} window; trained on "
                  f"{h['frames']} frames ({h['negatives']} negative windows) in {h['train_seconds']:.1f} s; "
                  f"{h['size_bytes']} bytes of OpenCV cascade XML in all."),
            ("table", ["class", "stages", "stumps", "positives", "train s", "XML bytes", "train hit rate",
                       "pool false alarm"], rows),
        ]
    t = res["table31"]
    ok = sum(1 for r in t if r["t1_min"] is not None)
    shown = t[:25]
    common = res["common"]
    blocks += [
        ("h2", "Per-frame threshold ranges (thesis Table 3.1)"),
        ("p", f"For each frame, the range of t1 (t2 fixed) and of t2 (t1 fixed) that finds every present "
              f"target with no false alarm; N/A where none does. {ok} of {len(t)} frames have a t1 range. "
              f"Range common to every frame: t1 {_range(*common['t1']) if common['t1'] else 'N/A'}, "
              f"t2 {_range(*common['t2']) if common['t2'] else 'N/A'}. "
              + (f"First {len(shown)} frames shown; all in `table31.csv`." if len(t) > len(shown) else "")),
        ("table", ["frame", "time s", "targets", "don't care", "T1 range", "T2 range"],
         [[r["source"], f"{r['time_s']:.2f}", r["targets"], r["dont_care"], _range(r["t1_min"], r["t1_max"]),
           _range(r["t2_min"], r["t2_max"])] for r in shown]),
        ("h2", "Definitions"),
        ("p", "A target is present when its visible fraction is ≥ 0.5; partly hidden ones are don't care "
              "(a detection there is neither hit nor false alarm). A detection matches a target of its class "
              "within half the target's longer side + 1 m on the ground (or, without world coordinates, half "
              "its template size in pixels); detections are matched greedily by score, one per target; "
              "duplicates and wrong-class detections are false alarms."),
        ("p", "Normalised false-alarm rate = false alarms / N_max, with N_max the most detections the "
              "frames can hold given the minimum spacing s = J + K between detections: "
              + (f"N_max = W·H / s² per frame, s = {res['spacing']:g} px. " if res["spacing"] else
                 "N_max = Σ over pixels seeing the ground of 1 / s(p)², s(p) = min over classes of "
                 "(length + width)·f / depth(p) (the smallest template's J + K there). ")
              + f"Here N_max = {res['max_false_alarms']:.4g} over all frames."),
        ("p", "ROC area: the best Pd reachable with at most f false alarms, integrated over f in "
              f"[0, {res['fa_max']:g}] false alarms per frame (or [0, {res['fa_rate_max']:g}] of the normalised "
              "rate) and divided by the range: 1 = every target at no false alarm. Thresholds are swept "
              "uniformly; a candidate is kept when its value is ≥ the threshold."),
    ]
    if res["notes"]:
        blocks += [("h2", "Notes")] + [("p", n) for n in res["notes"]]
    return blocks

