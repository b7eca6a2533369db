"""`atr`: the command-line tool.

Each subcommand lives in the module that owns the work and exposes ``main(argv) -> int``; this
file only dispatches, so importing `atr` stays cheap (ROS and heavy modules load on demand).
"""
from __future__ import annotations

import importlib
import sys

SUBCOMMANDS = {
    "simulate": ("atr_ros.sim.cli", "render a scenario YAML into a rosbag2 MCAP bag with ground truth"),
    "play": ("atr_ros.bag.play", "publish a bag over DDS with its timing"),
    "record": ("atr_ros.bag.record", "record DDS topics into a rosbag2 MCAP bag"),
    "detect": ("atr_ros.tools.detect", "run the detector pipeline offline over a bag"),
    "fuse": ("atr_ros.tools.fuse", "run the fusion pipeline offline over detection bags"),
    "evaluate": ("atr_ros.tools.evaluate", "ROC curves, tables and a summary against ground truth"),
    "thesis-report": ("atr_ros.tools.thesis_report", "dual vs single statistic vs matchTemplate over the thesis scenarios"),
    "suite": ("atr_ros.tools.suite", "the detector's robustness suite: randomised conditions, every method, one report"),
    "train-baseline": ("atr_ros.baselines.train", "train the Haar-feature boosted cascade baseline"),
    "bench": ("atr_ros.tools.bench", "time the detector's search modes against the FFT floor"),
    "launch": ("atr_ros.tools.launch", "run an atr_ros XML launch file (launch/*.launch.xml) without ros2 launch"),
    "demo": ("atr_ros.tools.demo", "the main job: simulated 3-UAV swarm over DDS, end to end, with a report"),
    "soak": ("atr_ros.tools.soak", "long-run check: detector and fusion fed for minutes with bad and future-stamped input"),
}


def usage() -> str:
    lines = ["usage: atr COMMAND [ARGS ...]", "", "commands:"]
    for name, (_, text) in SUBCOMMANDS.items():
        lines.append(f"  {name:<15} {text}")
    lines.append("")
    lines.append("`atr COMMAND --help` describes each command's options.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in SUBCOMMANDS:
        print(f"atr: unknown command '{name}'\n\n{usage()}", file=sys.stderr)
        return 2
    module = importlib.import_module(SUBCOMMANDS[name][0])
    try:
        return int(module.main(rest) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
