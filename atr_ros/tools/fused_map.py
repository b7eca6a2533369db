"""The fused map: what the swarm concluded, drawn over the truth, as one PNG (matplotlib, Agg).

The figure shows, in the world frame (ENU, metres, north up):

- the scenario's true targets as their footprints (length x width, turned by their yaw; a circle
  for classes of any yaw) in their class colour, dotted where no UAV ever saw them (visible
  >= 0.5), and circled with a dashed black ring (the match gate) where a processed frame saw
  them but no declared fused target matched them (missed);
- the fused targets of one `/atr/fused` message (normally the last): declared ones as filled
  circles with their track id, score and number of UAVs, tentative ones (declared = 0) hollow
  and faint, declared ones that match no target (false alarms) crossed out;
- each UAV's trajectory (the camera positions of the bag's `NS/pose`) and, faintly, the ground
  footprints of the frames it processed.

Matching is `atr evaluate`'s rule for fused maps (`atr_ros.core.evaluate.fused_frame` and
`match`): a declared target matches a seen true target of its class within half the target's
longer side + 1 m.

    python -m atr_ros.tools.fused_map --truth SIM.mcap --fused REC.mcap -o fused_map.png
"""
from __future__ import annotations

import argparse
import math
import os
import sys
from dataclasses import dataclass, field

import numpy as np

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Circle, Patch, Polygon  # noqa: E402

from atr_ros.core import evaluate as ev  # noqa: E402
from atr_ros.core.footprint import FrameView  # noqa: E402
from atr_ros.core.models import TargetModel  # noqa: E402

#: class colours (matplotlib tab10; the same as the fusion node's RViz markers)
CLASS_COLOURS = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown",
                 "tab:pink", "tab:gray", "tab:olive", "tab:cyan"]
#: UAV colours (trajectories and footprints), distinct from the class colours' solid fills
UAV_COLOURS = ["#222222", "#1f5fa0", "#a0521f", "#2f8f4f", "#7f3f9f", "#9f7f1f"]
#: metres of margin around the targets and trajectories
PAD_M = 12.0


@dataclass
class MapData:
    """Everything the fused map shows (see the module docstring)."""

    models: list[TargetModel]
    targets: list[ev.TruthTarget]          # the scenario's targets, with when they were first seen
    target_yaws: list[float]               # radians, per target (0 where unknown)
    fused: np.ndarray                      # FUSED_DTYPE: the fused map drawn
    stamp_ns: int                          # its stamp
    t0_ns: int                             # the bag's first stamp (times are shown relative to it)
    trajectories: dict[str, np.ndarray] = field(default_factory=dict)       # ns -> (N, 3)
    footprints: dict[str, list[np.ndarray]] = field(default_factory=dict)   # ns -> [(M, 2)]


@dataclass
class MapCounts:
    """What the figure found: the final map scored like `atr evaluate` scores fused maps."""

    present: int            # targets seen (visible >= 0.5) by some UAV at or before the map's stamp
    hits: int               # declared fused targets matching one of them
    false_alarms: int       # declared fused targets matching none
    tentative: int          # fused targets not (yet) declared
    unseen: int             # scenario targets no UAV saw by then


def _colour(palette: list[str], i: int) -> str:
    return palette[int(i) % len(palette)]


def map_data(truth, fused_maps: list[tuple[int, np.ndarray]], models: list[TargetModel],
             processed: set | None = None, ground_height: float = 0.0,
             max_range: float = 500.0) -> MapData:
    """MapData from a `TruthBag` (atr_ros.baselines.frames) and the `/atr/fused` messages of a
    run, (stamp, records) in stamp order, ties in publication order (as `read_fused` gives them):
    the last message stamped within the bag's frames; the scenario's targets (its
    `/scenario/targets`, else every target of the per-frame truth) with when a frame in
    `processed` ((ns, stamp) keys; None: every frame) first saw them; the UAVs' camera positions
    (every frame); and the ground footprints of the processed frames. ValueError when no fused
    message is stamped within the bag's frames."""
    frames = truth.sorted_frames()
    if not frames:
        raise ValueError(f"{truth.path}: no ground-truth frame to draw the map over")
    # A map stamped outside the bag's frames is not of this run's time line: a live fusion node
    # stamps the maps it publishes before its first frame with the wall clock.
    lo, hi = min(f.stamp_ns for f in frames), max(f.stamp_ns for f in frames)
    in_time = [p for p in fused_maps if lo <= p[0] <= hi]
    if not in_time:
        raise ValueError(f"{truth.path}: no fused map to draw (no /atr/fused message stamped within "
                         f"the bag's frames, of {len(fused_maps)})")
    # the latest stamp; of maps with that stamp (a fusion keeps its stamp while late frames are
    # still fused in) the last one published
    stamp, fused = max(reversed(in_time), key=lambda p: p[0])
    # a target counts as seen once a frame that was processed saw it, as `atr evaluate` scores it
    looked = [f for f in frames if processed is None or f.key in processed]
    targets = ev.truth_targets([(f.stamp_ns, f.truth) for f in looked], truth.scenario_targets)
    yaws = _target_yaws(targets, truth.scenario_targets, frames)
    trajectories: dict[str, list] = {}
    footprints: dict[str, list] = {}
    for f in frames:
        if f.pose is None:
            continue
        trajectories.setdefault(f.source, []).append(f.pose.t)
        if f.camera is not None and (processed is None or f.key in processed):
            poly = FrameView(f.camera, f.pose, ground_height, max_range).polygon()
            if len(poly):
                footprints.setdefault(f.source, []).append(poly)
    return MapData(models, targets, yaws, fused, int(stamp), int(lo),
                   {k: np.asarray(v, float) for k, v in trajectories.items()}, footprints)


def _target_yaws(targets: list[ev.TruthTarget], scenario: np.ndarray | None, frames) -> list[float]:
    """Each target's yaw: from the scenario list (same order as `truth_targets` builds it),
    else from the nearest per-frame truth row of its class."""
    if scenario is not None and len(scenario) == len(targets):
        return [float(a) if math.isfinite(float(a)) else 0.0 for a in scenario["azimuth"][: len(targets)]]
    out = []
    for t in targets:
        best, bd = 0.0, 1.0
        for f in frames:
            for row in f.truth:
                d = math.hypot(float(row["x"]) - t.x, float(row["y"]) - t.y)
                if int(row["class_id"]) == t.class_id and d < bd:
                    best, bd = float(row["azimuth"]), d
        out.append(best if math.isfinite(best) else 0.0)
    return out


def score_map(data: MapData) -> tuple[MapCounts, np.ndarray, np.ndarray]:
    """(counts, outcome per fused target (ev.HIT / FALSE_ALARM / DONT_CARE / NOT_KEPT), found
    mask per true target) of the drawn map, by `atr evaluate`'s matching of fused maps."""
    frame = ev.fused_frame(data.stamp_ns, data.fused, data.targets, data.models)
    declared = data.fused["declared"] == 1
    outcome = ev.match(frame, keep=declared)
    hit = outcome == ev.HIT
    # a present target counts as found when a declared hit lies inside its gate
    found = frame.present & (frame.can_match[hit].any(axis=0) if hit.any() else np.zeros(len(data.targets), bool))
    counts = MapCounts(present=frame.n_present, hits=int(hit.sum()),
                       false_alarms=int((outcome == ev.FALSE_ALARM).sum()),
                       tentative=int((~declared).sum()),
                       unseen=sum(1 for t in data.targets
                                  if t.first_seen_ns is None or t.first_seen_ns > data.stamp_ns))
    return counts, outcome, found


def _footprint_patch(model: TargetModel, x: float, y: float, yaw: float, **style):
    length, width = model.footprint
    if model.symmetry == 0:                      # any yaw: draw its round footprint
        return Circle((x, y), max(length, width) / 2.0, **style)
    c, s = math.cos(yaw), math.sin(yaw)
    corners = np.array([[-length / 2, -width / 2], [length / 2, -width / 2],
                        [length / 2, width / 2], [-length / 2, width / 2]])
    return Polygon(corners @ np.array([[c, s], [-s, c]]) + [x, y], closed=True, **style)


def _extent(data: MapData) -> tuple[float, float, float, float]:
    pts = [np.array([[t.x, t.y] for t in data.targets])] if data.targets else []
    pts += [tr[:, :2] for tr in data.trajectories.values() if len(tr)]
    ok = np.isfinite(data.fused["x"]) & np.isfinite(data.fused["y"])
    if ok.any():
        pts.append(np.column_stack([data.fused["x"][ok], data.fused["y"][ok]]))
    allp = np.concatenate(pts) if pts else np.zeros((1, 2))
    lo, hi = allp.min(axis=0) - PAD_M, allp.max(axis=0) + PAD_M
    return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])


def draw_fused_map(path: str, data: MapData, title: str = "") -> MapCounts:
    """Write the fused map (see the module docstring) to `path` (PNG); returns its counts."""
    counts, outcome, found = score_map(data)
    names = [m.name for m in data.models]
    fig, ax = plt.subplots(figsize=(9.6, 8.0), dpi=110)
    x0, x1, y0, y1 = _extent(data)

    for k, (ns, polys) in enumerate(sorted(data.footprints.items())):
        for poly in polys:
            ax.add_patch(Polygon(poly, closed=True, facecolor=_colour(UAV_COLOURS, k), edgecolor="none",
                                 alpha=min(0.05, 0.6 / max(len(polys), 1)), zorder=0))
    for k, (ns, traj) in enumerate(sorted(data.trajectories.items())):
        col = _colour(UAV_COLOURS, k)
        ax.plot(traj[:, 0], traj[:, 1], "-", color=col, lw=1.4, alpha=0.8, zorder=2)
        ax.plot(traj[:1, 0], traj[:1, 1], "o", color=col, ms=5, zorder=2)
        if len(traj) > 1:
            ax.annotate("", xy=traj[-1, :2], xytext=traj[-2, :2], zorder=2,
                        arrowprops=dict(arrowstyle="-|>", color=col, lw=1.4))
        ax.annotate(ns.lstrip("/"), traj[0, :2], textcoords="offset points", xytext=(4, 4),
                    fontsize=8, color=col, zorder=2)

    for i, t in enumerate(data.targets):
        model = data.models[t.class_id] if 0 <= t.class_id < len(data.models) else None
        col = _colour(CLASS_COLOURS, t.class_id)
        seen = t.first_seen_ns is not None and t.first_seen_ns <= data.stamp_ns
        if model is not None:
            ax.add_patch(_footprint_patch(model, t.x, t.y, data.target_yaws[i], fill=False, edgecolor=col,
                                          lw=2.0, ls="-" if seen else ":", zorder=3))
        if seen and not found[i]:
            r = 0.5 * (model.longer_side if model is not None else 2.0) + ev.GROUND_GATE_MARGIN_M
            ax.add_patch(Circle((t.x, t.y), r, fill=False, edgecolor="k", lw=1.0, ls="--", zorder=3))

    f = data.fused
    ok = np.isfinite(f["x"]) & np.isfinite(f["y"])
    for i in np.flatnonzero(ok):
        col = _colour(CLASS_COLOURS, f["class_id"][i])
        x, y = float(f["x"][i]), float(f["y"][i])
        if f["declared"][i]:
            ax.plot([x], [y], "o", ms=8, mfc=col, mec="k", mew=1.0, zorder=5)
            n = int(f["n_uavs"][i])
            ax.annotate(f"#{int(f['track_id'][i])} {float(f['score'][i]):.2f} ({n} UAV{'s' if n != 1 else ''})",
                        (x, y), textcoords="offset points", xytext=(6, -3), fontsize=7, zorder=6,
                        bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.7))
            if outcome[i] == ev.FALSE_ALARM:
                ax.plot([x], [y], "x", ms=13, mew=2.2, color="k", zorder=6)
        else:
            ax.plot([x], [y], "o", ms=6, mfc="none", mec=col, mew=1.0,
                    alpha=0.3 + 0.5 * float(np.clip(f["score"][i], 0, 1)), zorder=4)

    used = sorted({t.class_id for t in data.targets} | {int(c) for c in f["class_id"]})
    handles = [Patch(facecolor="none", edgecolor=_colour(CLASS_COLOURS, c), lw=2,
                     label=f"true {names[c] if c < len(names) else f'class {c}'}") for c in used]
    handles += [
        Line2D([], [], ls="", marker="o", ms=8, mfc="0.5", mec="k", label="fused, declared: #track score (UAVs)"),
        Line2D([], [], ls="", marker="o", ms=6, mfc="none", mec="0.4", label="fused, tentative (not declared)"),
        Line2D([], [], ls="", marker="x", ms=10, mew=2, color="k", label="declared false alarm"),
        Line2D([], [], ls="--", color="k", lw=1.2, label="seen but missed (dashed: its match gate)"),
        Line2D([], [], ls=":", color="0.4", lw=2, label="never seen (dotted outline)"),
    ]
    handles += [Line2D([], [], color=_colour(UAV_COLOURS, k), lw=1.4, label=f"{ns.lstrip('/')} trajectory")
                for k, ns in enumerate(sorted(data.trajectories))]
    ax.legend(handles=handles, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("east x (m)")
    ax.set_ylabel("north y (m)")
    ax.grid(alpha=0.25)
    t_rel = (data.stamp_ns - data.t0_ns) / 1e9
    ax.set_title((title + "\n" if title else "") +
                 f"fused map at t = {t_rel:.1f} s: {counts.hits} of {counts.present} seen targets found, "
                 f"{counts.false_alarms} false alarm{'s' if counts.false_alarms != 1 else ''}, "
                 f"{counts.tentative} tentative", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, bbox_inches="tight")      # equal aspect leaves margins: crop them
    plt.close(fig)
    return counts


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m atr_ros.tools.fused_map",
                                description="Draw the last fused map of a bag over a simulated bag's truth.")
    p.add_argument("--truth", required=True, metavar="BAG", help="simulated bag (NS/ground_truth, NS/pose)")
    p.add_argument("--fused", required=True, metavar="BAG", help="bag with /atr/fused (recorded, or atr fuse)")
    p.add_argument("-o", "--output", required=True, metavar="PNG")
    p.add_argument("--targets", help="targets file (default: the installed config/targets.yaml)")
    p.add_argument("--title", default="")
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    from atr_ros.baselines.frames import TruthBag, read_fused
    from atr_ros.core.models import load_targets
    from atr_ros.paths import config_path
    tmp = f"{args.output}.{os.getpid()}.tmp.png"
    try:
        models = load_targets(args.targets or config_path("targets.yaml"))
        data = map_data(TruthBag(args.truth), read_fused(args.fused), models)
        counts = draw_fused_map(tmp, data, args.title)
        os.replace(tmp, args.output)
    except (ValueError, OSError) as e:
        print(f"fused_map: {e}", file=sys.stderr)
        return 1
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    print(f"{args.output}: {counts.hits} of {counts.present} seen targets found, "
          f"{counts.false_alarms} false alarms, {counts.tentative} tentative")
    return 0


if __name__ == "__main__":
    sys.exit(main())
