"""`atr fuse BAG ... -o OUT.mcap [--params FILE] [--method M]`

The fusion node's pipeline run offline over detection bags (from `atr detect`, or recorded from
the detectors): every `NS/atr/detections` topic is a UAV; its `NS/pose` and
`NS/camera/camera_info` copies give each frame's field of view. Frames go through the same fuser
the node runs (`atr_ros.core.fusion`), in stamp order; `/atr/fused` (and `/atr/fused_markers`)
are written at `publish_rate` in bag time, plus one final state after the last frame, to a
rosbag2-compatible MCAP. The params file is the one the node reads (config/fusion.yaml).

`atr fuse DET.mcap ... --fit-evidence --truth SIM.mcap ...` instead fits the evidence method's
calibration (evidence.z1_weight, score_offset, score_slope, p_detect) on the candidates of detection bags
labelled against the ground truth of the simulated bags they were detected from (in the same
order), and prints them as params-file lines; it writes no bag.
"""
from __future__ import annotations

import argparse
import contextlib
import sys
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from atr_ros.bag import BagError
from atr_ros.core.params import STANDARD_PARAMETERS, load_params_file
from atr_ros.outputs import Stopped, signals_raise
from atr_ros.paths import config_path

if TYPE_CHECKING:       # annotations only: the heavy modules load when a command runs
    import numpy as np

    from atr_ros.bag.reader import BagReader
    from atr_ros.bag.writer import BagWriter
    from atr_ros.core.footprint import FrameView
    from atr_ros.core.fusion import FusionParams
    from atr_ros.nodes.fusion import UavView

NODE_NAME = "fusion"
FUSED_TOPIC = "/atr/fused"
MARKERS_TOPIC = "/atr/fused_markers"


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="atr fuse", description=__doc__.split("\n\n")[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bags", nargs="+", metavar="BAG", help="detection bags (rosbag2 MCAP) with NS/atr/detections")
    p.add_argument("-o", "--output", help="output bag (MCAP); written only if the run succeeds (required "
                   "unless --fit-evidence)")
    p.add_argument("--params", help="the fusion node's params file (e.g. config/fusion.yaml)")
    p.add_argument("--method", choices=("evidence", "geometric", "relative"),
                   help="override the params file's method")
    p.add_argument("--no-markers", action="store_true", help="do not write /atr/fused_markers")
    p.add_argument("--quiet", action="store_true", help="no summary")
    p.add_argument("--fit-evidence", action="store_true",
                   help="fit the evidence calibration on the bags' candidates against --truth; print it")
    p.add_argument("--truth", nargs="+", metavar="SIM", default=[],
                   help="with --fit-evidence: the simulated bags (NS/ground_truth) of the BAGs, in order")
    args = p.parse_args(argv)
    if not args.fit_evidence and not args.output:
        p.error("the following arguments are required: -o/--output")
    if args.fit_evidence and len(args.truth) != len(args.bags):
        p.error(f"--fit-evidence needs one --truth bag per BAG ({len(args.bags)} BAGs, {len(args.truth)} truth bags)")
    return args


def params_from_file(path: str | None, method: str | None = None) -> FusionParams:
    """FusionParams from a params file (the node's), validated as the node validates them."""
    from atr_ros.core.fusion import FusionParams
    values = {}
    if path:
        values = {k: v for k, v in load_params_file(path, NODE_NAME).items() if k not in STANDARD_PARAMETERS}
    if method:
        values["method"] = method
    try:
        return FusionParams.from_ros(values)
    except ValueError as e:
        raise ValueError(f"{path}: {e}" if path else str(e)) from None


@dataclass(order=True)
class DetectionFrame:
    """One detection message of a bag, with the field of view of its stamp (None: unknown)."""

    stamp_ns: int
    log_time_ns: int
    order: int
    ns: str = field(compare=False, default="")
    records: np.ndarray = field(compare=False, default=None)
    view: FrameView | None = field(compare=False, default=None)
    no_view_reason: str = field(compare=False, default="")


def _detection_topics(readers: list[BagReader], params: FusionParams, warn=None) -> set[str]:
    """The detection topics to fuse: input_topics, or every one in the namespaces uav_namespaces
    allows (the others are left out, with a warning)."""
    from atr_ros.core.fusion import namespace_allowed
    from atr_ros.nodes.fusion import DETECTIONS_SUFFIX, POINTCLOUD2, namespace_of
    found = {t for r in readers for t, ty in r.topics.items() if t.endswith(DETECTIONS_SUFFIX) and ty == POINTCLOUD2}
    bags = ", ".join(str(r.path) for r in readers)
    if params.input_topics:
        wanted = {"/" + t.lstrip("/") for t in params.input_topics}
        missing = sorted(wanted - found)
        if missing:
            raise ValueError(f"{bags}: no topic {', '.join(missing)} "
                             f"(input_topics); the bags have: {', '.join(sorted(found)) or 'none'}")
        return wanted
    if not found:
        raise ValueError(f"{bags}: no '<ns>{DETECTIONS_SUFFIX}' topic of type {POINTCLOUD2}")
    allowed = {t for t in found if namespace_allowed(namespace_of(t), params.uav_namespaces)}
    if not allowed:
        raise ValueError(f"{bags}: no detection topic in the namespaces uav_namespaces allows "
                         f"({', '.join(params.uav_namespaces)}); the bags have: {', '.join(sorted(found))}")
    if allowed != found and warn is not None:
        warn(f"left out {', '.join(sorted(found - allowed))}: not in uav_namespaces ({', '.join(params.uav_namespaces)})")
    return allowed


def _load_views(readers: list[BagReader], namespaces: set[str], params: FusionParams,
                rejected: dict[str, int]) -> dict[str, UavView]:
    """Every pose and camera_info of the UAVs, read before any detection: a frame's view is then
    known whatever the order in which the bag logged the detection and its pose."""
    from atr_ros.nodes.fusion import UavView
    views = {}
    for ns in namespaces:
        n = sum(r.message_count(f"{ns}/pose") for r in readers if f"{ns}/pose" in r.topics)
        if any(f"{ns}/pose" in r.topics or f"{ns}/camera/camera_info" in r.topics for r in readers):
            views[ns] = UavView(params.world_frame, pose_capacity=max(2, n), camera_mount=params.camera_mount)
    for r in readers:
        for ns, view in views.items():
            topics = [t for t in (f"{ns}/pose", f"{ns}/camera/camera_info") if t in r.topics]
            if not topics:
                continue
            for topic, msg, _ in r.decoded(topics=topics):
                try:
                    if topic.endswith("/pose"):
                        view.add_pose(msg)
                    else:
                        view.add_camera_info(msg)
                except ValueError:
                    key = f"{ns} {topic.rsplit('/', 1)[-1]}"
                    rejected[key] = rejected.get(key, 0) + 1
    return views


def _warn(text: str) -> None:
    print(f"atr fuse: warning: {text}", file=sys.stderr)


def load_detection_frames(bags: list[str], params: FusionParams,
                          rejected: dict[str, int] | None = None, warn=_warn) -> list[DetectionFrame]:
    """Every detection frame of the bags (the UAVs of `params.input_topics`, or all), in stamp
    order, each with its FrameView. A bag cut short is read up to its last complete chunk
    (`warn` says how much was recovered). BagError / ValueError naming the bag and the problem."""
    from atr_ros.bag.reader import open_recovering
    from atr_ros.nodes.fusion import detections_from_message, namespace_of
    rejected = {} if rejected is None else rejected
    with contextlib.ExitStack() as stack:
        readers = [stack.enter_context(open_recovering(b, warn)) for b in bags]
        topics = _detection_topics(readers, params, warn)
        views = _load_views(readers, {namespace_of(t) for t in topics}, params, rejected)
        frames = []
        for r in readers:
            mine = sorted(topics & set(r.topics))
            if not mine:
                continue
            for topic, msg, log_time in r.decoded(topics=mine):
                try:
                    stamp, recs = detections_from_message(msg, params.world_frame)
                except ValueError as e:
                    raise BagError(f"{r.path}: {topic} at log time {log_time}: {e}") from None
                ns = namespace_of(topic)
                view, why = views[ns].view_at(stamp, params) if ns in views else (None, "no_pose_or_camera_info_topic")
                frames.append(DetectionFrame(stamp, log_time, len(frames), ns, recs, view, why))
    if not frames:
        raise ValueError(f"{', '.join(bags)}: the detection topics hold no messages")
    frames.sort()
    return frames


class FuseRun:
    def __init__(self, args: argparse.Namespace):
        from atr_ros.core.fusion import make_fuser
        from atr_ros.nodes.fusion import load_classes
        self.args = args
        self.params = params_from_file(args.params, args.method)
        self.classes, self.class_names, self.sizes = load_classes(self.params)
        self.fuser = make_fuser(self.params.method, self.params, self.classes)
        self.rejected: dict[str, int] = {}
        self.no_view: dict[str, int] = {}
        self.written = 0
        self.final = None

    def _write(self, writer: BagWriter, stamp_ns: int) -> None:
        from atr_ros.interfaces.convert import make_header
        from atr_ros.nodes.fusion import fused_markers, fused_message
        recs = self.fuser.fused(stamp_ns)
        writer.write(FUSED_TOPIC, fused_message(recs, stamp_ns, self.params.world_frame), stamp_ns)
        if not self.args.no_markers:
            header = make_header(stamp_ns, self.params.world_frame)
            writer.write(MARKERS_TOPIC, fused_markers(recs, header, self.class_names, self.sizes), stamp_ns)
        self.written += 1
        self.final = recs

    def run(self) -> int:
        from atr_ros.bag.writer import BagWriter
        from atr_ros.core.fusion import Refused
        frames = load_detection_frames(self.args.bags, self.params, self.rejected)
        period = int(round(1e9 / self.params.publish_rate))
        tick = frames[0].stamp_ns
        with BagWriter(self.args.output, inputs=[*self.args.bags, self.args.params]) as writer:
            for f in frames:
                while tick < f.stamp_ns:
                    self._write(writer, tick)
                    tick += period
                try:     # the log time is the fusion's clock offline: when the frame arrived
                    self.fuser.add_frame(f.ns, f.stamp_ns, f.records, f.view, clock_ns=f.log_time_ns)
                except Refused as e:
                    key = f"{f.ns} frames ({e.reason})"
                    self.rejected[key] = self.rejected.get(key, 0) + 1
                    continue
                if f.view is None:
                    self.no_view[f.no_view_reason] = self.no_view.get(f.no_view_reason, 0) + 1
            self.fuser.flush()
            self._write(writer, max(tick, frames[-1].stamp_ns))
        self._summary()
        return 0

    def _summary(self) -> None:
        if self.args.quiet:
            return
        st = self.fuser.stats()
        for ns, s in sorted(self.fuser.sources.items()):
            print(f"atr fuse: {ns}: {s.frames} frames, {s.detections} candidates, {s.no_view} without a view, "
                  f"{s.duplicates} duplicates, {s.late} late, {s.dropped_late} dropped late", file=sys.stderr)
        extra = "".join(f", {n} without view ({k})" for k, n in sorted(self.no_view.items()))
        extra += "".join(f", rejected {n} {k}" for k, n in sorted(self.rejected.items()))
        print(f"atr fuse: method {self.params.method}: {st['tracks']} targets, {st['declared']} declared"
              f"{extra}", file=sys.stderr)
        for r in self.final:
            if r["declared"]:
                name = self.class_names[int(r["class_id"])] if int(r["class_id"]) < len(self.class_names) else "?"
                print(f"  #{int(r['track_id'])} {name} at ({float(r['x']):.2f}, {float(r['y']):.2f}) "
                      f"score {float(r['score']):.3f}, {int(r['n_obs'])} detections, {int(r['n_uavs'])} UAVs",
                      file=sys.stderr)
        print(f"atr fuse: wrote {self.written} fused messages to {self.args.output}", file=sys.stderr)


def fit_evidence_main(args: argparse.Namespace) -> int:
    """Print the evidence calibration fitted on the BAGs' candidates against their --truth."""
    from atr_ros.baselines.frames import TruthBag
    from atr_ros.core.fusion.calibrate import fit_evidence
    from atr_ros.core.models import load_targets
    params = params_from_file(args.params, args.method)
    models = load_targets(params.targets_file or config_path("targets.yaml"))
    samples = []
    for det, sim in zip(args.bags, args.truth):
        truth = {key: frame.truth for key, frame in TruthBag(sim).frames.items()}
        for f in load_detection_frames([det], params):
            gt = truth.get((f.ns, f.stamp_ns))
            if gt is not None and f.view is not None:
                samples.append((gt, f.records, f.view.camera, f.view.pose))
    if not samples:
        raise ValueError("no detection frame matches a ground-truth frame (stamp and namespace) with a known view")
    fit = fit_evidence(samples, models, params.evidence_statistic)
    print(f"# fitted by atr fuse --fit-evidence on {len(samples)} frames: {fit['candidates']} candidates "
          f"({fit['hits']} hits, {fit['false_alarms']} false alarms), {fit['present']} present targets")
    print("    evidence:")
    for k in ("evidence.statistic", "evidence.z1_weight", "evidence.score_offset", "evidence.score_slope",
              "evidence.p_detect"):
        if k in fit:
            print(f"      {k.split('.', 1)[1]}: {fit[k]}")
    if "evidence.resolution_px" in fit:
        # the size curve is only worth shipping where the data show one (2 nats over a constant rate)
        gain, smallest = fit["resolution_gain"], fit["smallest_px"]
        if gain >= 2.0:
            print(f"      # detection rate against apparent size: {gain} nats better than a constant rate")
            for k in ("evidence.resolution_px", "evidence.resolution_slope"):
                print(f"      {k.split('.', 1)[1]}: {fit[k]}")
        else:
            print(f"      # no size dependence in these frames (gain {gain} nats, smallest target {smallest} px):"
                  " keep resolution_px / resolution_slope as a prior below that size")
    return 0


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    try:
        with signals_raise():
            if args.fit_evidence:
                return fit_evidence_main(args)
            return FuseRun(args).run()
    except Stopped as e:
        print(f"atr fuse: {e}; no output written", file=sys.stderr)
        return e.exit_status
    except (BagError, ValueError) as e:
        print(f"atr fuse: {e}".replace("\n", " "), file=sys.stderr)
        return 1
