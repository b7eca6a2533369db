"""`atr simulate SCENARIO.yaml -o OUT.mcap [--seed N]`: render a scenario into a bag.

OUT follows `atr_ros.outputs`' rule: a regular file or absent (a FIFO or a device is refused),
links followed, never one of the inputs (the scenario, its mesh files); it appears only when
the run succeeds, and a signal that stops the run removes the unfinished temporary file.
"""
from __future__ import annotations

import argparse
import sys


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="atr simulate",
        description="Render a scenario (config/scenarios/*.yaml) into a rosbag2-compatible MCAP bag "
                    "with images, camera info, poses and per-frame ground truth for every UAV.")
    p.add_argument("scenario", help="scenario YAML file (see docs/scenarios.md)")
    p.add_argument("-o", "--output", required=True, help="output bag, e.g. out.mcap")
    p.add_argument("--seed", type=int, default=None,
                   help="random seed (default: the scenario's 'seed', else 0); same seed, same bytes")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    if args.seed is not None and args.seed < 0:
        print(f"atr simulate: --seed must be >= 0, got {args.seed}", file=sys.stderr)
        return 2
    # Imports here so `atr simulate --help` stays fast and works without ROS.
    from atr_ros.outputs import Stopped, output_file, signals_raise
    from atr_ros.sim.scenario import load_scenario
    try:
        with signals_raise():
            scenario = load_scenario(args.scenario)
            meshes = [m.params["mesh"] for m in scenario.models if "mesh" in m.params]
            output_file(args.output, [args.scenario, *meshes], what="bag")
            from atr_ros.sim.simulator import simulate
            summary = simulate(scenario, args.output, seed=args.seed, progress=not args.quiet)
    except Stopped as e:
        print(f"\natr simulate: {e}; no output written", file=sys.stderr)
        return e.exit_status
    except ValueError as e:  # ScenarioError, BagError and placement errors name the file
        print(f"atr simulate: {' '.join(str(e).split())}", file=sys.stderr)
        return 1
    except OSError as e:
        print(f"atr simulate: {args.output}: {e.strerror or e}", file=sys.stderr)
        return 1
    if not args.quiet:
        print(f"wrote {summary.path}: {summary.frames} frames from {len(summary.uavs)} UAV(s) "
              f"({', '.join(summary.uavs)}), {summary.messages} messages, {summary.targets} targets, "
              f"{summary.seconds:.1f} s", file=sys.stderr)
    return 0
