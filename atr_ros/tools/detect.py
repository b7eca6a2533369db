"""`atr detect BAG -o OUT.mcap [--params FILE] [--targets FILE] [--ns NS ...]`

The detector node's pipeline run offline: for each UAV namespace in the bag (a namespace is the
prefix of a `.../camera/image_raw` topic) the messages go, in log-time order, through the same
`DetectorFrameStep` the live node uses, and the output bag gets `NS/atr/detections` and
`NS/atr/markers` stamped (and logged) like the images, plus copies of `NS/pose` and
`NS/camera/camera_info` so the offline fusion knows every frame's view.

An image is processed once every message logged at or before its time has been read and a pose
at or after its stamp is in (or `pose_wait` seconds of bag time have passed): the node waits the
same way for a pose that an image overtook, so live and offline see the same inputs.

A bag cut short (a recorder that was killed) is read up to its last complete chunk, with a
warning saying how much was recovered. The output follows `atr_ros.outputs`' rule (a regular
file or absent, links followed, never an input) and appears only when the run succeeds; a
signal that stops the run (SIGTERM, SIGHUP, Ctrl-C, ...) removes the unfinished temporary file.
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from atr_ros.bag import BagError
from atr_ros.core.params import load_params_file, no_section_applies

if TYPE_CHECKING:       # annotations only: the heavy modules load when a command runs
    from atr_ros.bag.writer import BagWriter
    from atr_ros.nodes.detector_step import DetectorFrameStep
from atr_ros.outputs import Stopped, signals_raise

IMAGE_SUFFIX = "/camera/image_raw"
NODE_NAME = "detector"


@dataclass
class NamespaceRun:
    """One namespace's detector and its counts."""

    ns: str
    step: DetectorFrameStep
    pose_wait_ns: int
    pending: list = field(default_factory=list)          # (log_time_ns, Image), oldest first
    frames: int = 0
    processed: int = 0
    detections: int = 0
    declared: int = 0
    skipped: dict = field(default_factory=dict)
    rejected: dict = field(default_factory=dict)

    @property
    def topics(self) -> dict[str, str]:
        return {"image": self.ns + IMAGE_SUFFIX, "info": self.ns + "/camera/camera_info",
                "pose": self.ns + "/pose"}


def namespaces_of(topics: dict[str, str]) -> list[str]:
    return sorted(t[: -len(IMAGE_SUFFIX)] for t, ty in topics.items()
                  if t.endswith(IMAGE_SUFFIX) and ty == "sensor_msgs/msg/Image" and len(t) > len(IMAGE_SUFFIX))


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="atr detect", description=__doc__.split("\n\n")[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bag", help="input bag (rosbag2 MCAP) with NS/camera/image_raw, NS/camera/camera_info, NS/pose")
    p.add_argument("-o", "--output", required=True, help="output bag (MCAP); written only if the run succeeds")
    p.add_argument("--params", help="the detector node's params file (e.g. config/detector.yaml)")
    p.add_argument("--targets", help="targets file (overrides the params file's targets_file)")
    p.add_argument("--ns", nargs="+", metavar="NS", help="only these namespaces (default: every one in the bag)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    return p.parse_args(argv)


class DetectRun:
    """The offline run over one bag (see the module docstring)."""

    def __init__(self, args: argparse.Namespace):
        self.args = args
        self.runs: dict[str, NamespaceRun] = {}
        self._last_progress = 0.0
        self._warned: set[str] = set()
        self._started = time.monotonic()

    def _warn_once(self, text: str) -> None:
        if text not in self._warned:
            self._warned.add(text)
            print(f"atr detect: warning: {text}", file=sys.stderr)

    def _make_runs(self, bag_topics: dict[str, str]) -> None:
        from atr_ros.nodes.detector_step import step_from_params_file_values
        available = namespaces_of(bag_topics)
        if not available:
            raise ValueError(f"{self.args.bag}: no '<ns>{IMAGE_SUFFIX}' topic of type sensor_msgs/msg/Image")
        wanted = available
        if self.args.ns:
            wanted = ["/" + n.strip("/") for n in self.args.ns]
            missing = [n for n in wanted if n not in available]
            if missing:
                raise ValueError(f"{self.args.bag}: no namespace {', '.join(missing)} "
                                 f"(the bag has: {', '.join(available)})")
        for ns in wanted:
            given = load_params_file(self.args.params, NODE_NAME, ns) if self.args.params else {}
            if self.args.params and not given:
                self._warn_once(no_section_applies(self.args.params, f"{ns.rstrip('/')}/{NODE_NAME}") +
                                ": the detector's defaults")
            where = self.args.params or "parameters"
            step = step_from_params_file_values(given, where, self.args.targets, warn=self._warn_once)
            pose_wait = given.get("pose_wait", 0.1)
            self.runs[ns] = NamespaceRun(ns, step, int(float(pose_wait) * 1e9))

    def run(self) -> int:
        from atr_ros.bag.reader import open_recovering
        from atr_ros.bag.writer import BagWriter
        from atr_ros.nodes.detector_step import RejectedInput
        with open_recovering(self.args.bag, self._warn_once) as reader:
            bag_topics = reader.topics
            self._make_runs(bag_topics)
            route = {}
            for run in self.runs.values():
                for kind, topic in run.topics.items():
                    if topic in bag_topics:
                        route[topic] = (run, kind)
            inputs = [self.args.bag, self.args.params, self.args.targets]
            with BagWriter(self.args.output, inputs=inputs) as writer:
                for topic, msg, log_time in reader.decoded(topics=list(route)):
                    self._flush(writer, log_time)
                    run, kind = route[topic]
                    if kind == "image":
                        run.frames += 1
                        run.pending.append((log_time, msg))
                        continue
                    writer.write(topic, msg, log_time, qos=reader.offered_qos(topic))
                    try:
                        if kind == "info":
                            run.step.add_camera_info(msg)
                        else:
                            run.step.add_pose(msg)
                    except RejectedInput as e:
                        run.rejected[e.what] = run.rejected.get(e.what, 0) + 1
                self._flush(writer, None)
        self._progress(final=True)
        return 0

    def _flush(self, writer: BagWriter, now_ns: int | None) -> None:
        """Process the pending images that are ready at bag time `now_ns` (all at the end)."""
        from atr_ros.interfaces.convert import stamp_to_ns
        for run in self.runs.values():
            while run.pending:
                log_time, msg = run.pending[0]
                stamp = stamp_to_ns(msg.header.stamp)
                if now_ns is not None:
                    if now_ns <= log_time:
                        break
                    if not run.step.wait_inputs(stamp, 0.0) and now_ns <= log_time + run.pose_wait_ns:
                        break
                run.pending.pop(0)
                self._process(writer, run, msg, log_time)

    def _process(self, writer: BagWriter, run: NamespaceRun, msg, log_time: int) -> None:
        from atr_ros.nodes.detector_step import SkipFrame
        try:
            result = run.step.process_image(msg)
        except SkipFrame as e:
            run.skipped[e.reason] = run.skipped.get(e.reason, 0) + 1
            return
        run.processed += 1
        run.detections += len(result.detections)
        run.declared += int(result.detections["declared"].sum())
        writer.write(run.ns + "/atr/detections", run.step.detections_message(result), log_time)
        writer.write(run.ns + "/atr/markers", run.step.markers_message(result), log_time)
        self._progress()

    def _progress(self, final: bool = False) -> None:
        if self.args.quiet:
            return
        now = time.monotonic()
        if not final and now - self._last_progress < 0.5:
            return
        self._last_progress = now
        done = sum(r.processed + sum(r.skipped.values()) for r in self.runs.values())
        rate = done / max(now - self._started, 1e-6)
        print(f"\ratr detect: {done} frames ({rate:.1f}/s)", end="", file=sys.stderr, flush=True)
        if final:
            print(file=sys.stderr)
            for r in self.runs.values():
                extra = "".join(f", skipped {n} ({k})" for k, n in sorted(r.skipped.items()))
                extra += "".join(f", rejected {n} {k}" for k, n in sorted(r.rejected.items()))
                print(f"atr detect: {r.ns}: {r.frames} frames, {r.processed} processed, "
                      f"{r.detections} candidates, {r.declared} declared{extra}", file=sys.stderr)
            print(f"atr detect: wrote {self.args.output}", file=sys.stderr)


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    try:
        with signals_raise():
            return DetectRun(args).run()
    except Stopped as e:
        print(f"\natr detect: {e}; no output written", file=sys.stderr)
        return e.exit_status
    except (BagError, ValueError) as e:
        print(f"\natr detect: {e}".replace("\n", " ").strip(), file=sys.stderr)
        return 1
