"""Render frames of a scenario to PNG, without writing a bag (for docs and for looking).

    python -m atr_ros.sim.preview config/scenarios/ch5_four_frames.yaml -o ch5.png --frames 0 1 2 3
    python -m atr_ros.sim.preview config/scenarios/swarm3.yaml -o swarm.png --annotate

Each selected UAV's frames are laid side by side (one row per UAV). With --annotate the
ground truth is drawn: a cross at each target's (u, v), its class name and visible fraction.
"""
from __future__ import annotations

import argparse
import os
import sys

import cv2
import numpy as np


def annotate(image: np.ndarray, truth: np.ndarray, class_names: list[str]) -> np.ndarray:
    """A BGR copy of the frame with the ground truth drawn on it."""
    out = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image[..., ::-1].copy()
    scale = max(1.0, out.shape[1] / 640.0)
    for rec in truth:
        u, v = float(rec["u"]), float(rec["v"])
        if not (np.isfinite(u) and np.isfinite(v)):
            continue
        p = (int(round(u)), int(round(v)))
        color = (60, 220, 60) if rec["visible"] >= 0.5 else (40, 160, 255)
        cv2.drawMarker(out, p, color, cv2.MARKER_CROSS, int(10 * scale), 1)
        name = class_names[int(rec["class_id"])] if int(rec["class_id"]) < len(class_names) else "?"
        cv2.putText(out, f"{name} {rec['visible']:.2f}", (p[0] + 6, p[1] - 6),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.35 * scale, color, 1, cv2.LINE_AA)
    return out


def render_sheet(scenario, seed: int | None, frames: list[int], uavs: list[str] | None,
                 annotated: bool, gap: int = 4) -> np.ndarray:
    """One row per UAV, one column per frame index, as a BGR (or grey) image."""
    from atr_ros.sim.frames import Simulator
    sim = Simulator(scenario, seed)
    names = [m.name for m in scenario.models]
    rows = []
    for ui, uav in enumerate(scenario.uavs):
        if uavs and uav.name not in uavs:
            continue
        n = scenario.frame_count(uav)
        tiles = []
        for k in frames:
            if k >= n:
                raise ValueError(f"{scenario.source}: {uav.name} has {n} frames, no frame {k}")
            f = sim.frame(ui, k)
            img = annotate(f.image, f.ground_truth, names) if annotated else \
                (f.image if f.image.ndim == 2 else f.image[..., ::-1])
            if img.ndim == 2:
                img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
            tiles.append(img)
        rows.append(tiles)
    if not rows:
        raise ValueError(f"{scenario.source}: no UAV named {', '.join(uavs or [])}")
    h = max(t.shape[0] for r in rows for t in r)
    w = max(t.shape[1] for r in rows for t in r)
    ncol = max(len(r) for r in rows)
    sheet = np.full((len(rows) * h + (len(rows) - 1) * gap, ncol * w + (ncol - 1) * gap, 3), 255, np.uint8)
    for i, r in enumerate(rows):
        for j, t in enumerate(r):
            y, x = i * (h + gap), j * (w + gap)
            sheet[y:y + t.shape[0], x:x + t.shape[1]] = t
    return sheet


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m atr_ros.sim.preview", description=__doc__.split("\n")[0])
    p.add_argument("scenario")
    p.add_argument("-o", "--output", required=True, help="PNG file to write")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--frames", type=int, nargs="+", default=[0], help="frame indices (default 0)")
    p.add_argument("--uav", nargs="+", default=None, help="UAV names (default all)")
    p.add_argument("--annotate", action="store_true", help="draw the ground truth")
    p.add_argument("--scale", type=float, default=1.0, help="resize the sheet by this factor")
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    from atr_ros.sim.scenario import load_scenario
    try:
        scenario = load_scenario(args.scenario)
        sheet = render_sheet(scenario, args.seed, args.frames, args.uav, args.annotate)
        if not 0.05 <= args.scale <= 4:
            raise ValueError(f"--scale must be in [0.05, 4], got {args.scale}")
        if args.scale != 1.0:
            sheet = cv2.resize(sheet, None, fx=args.scale, fy=args.scale, interpolation=cv2.INTER_AREA)
        if np.array_equal(sheet[..., 0], sheet[..., 1]) and np.array_equal(sheet[..., 0], sheet[..., 2]):
            sheet = sheet[..., 0]           # grey frames: a one-channel PNG, a third the size
        out_dir = os.path.dirname(os.path.abspath(args.output))
        if not os.path.isdir(out_dir):
            raise ValueError(f"{args.output}: folder {out_dir} does not exist")
        ok, buf = cv2.imencode(".png", sheet)
        if not ok:
            raise ValueError(f"{args.output}: PNG encoding failed")
        with open(args.output, "wb") as f:
            f.write(buf.tobytes())
    except ValueError as e:
        print(f"preview: {' '.join(str(e).split())}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
