"""`atr bench --bag BAG`: the detector's whole per-frame pipeline on the frames of a bag, timed.

Every namespace's messages go through the same `DetectorFrameStep` and input ordering as
`atr detect` (and the node): per image the decode, the view (camera_info, pose, geometry
checks), the pipeline's stages (`atr_ros.core.pipeline.STAGES`) and the output messages
(detections and markers built and serialized as the node publishes them). The first
`--warmup` frames of each namespace (templates rendered for new views) are timed apart. With
`--repeat N` each image is processed N times in turn, each time timed as a frame: a view held
frame after frame, as in flight, where a bag's namespaces of a few frames each would time mostly
a view's second frame.
Between the frames the FFT floor is measured under the same load and thread limits: one rfft2 of
the frame and one irfft2 per class, float32, at the frame size. The run is pinned to `--threads`
CPUs (the first ones this process may use) with as many BLAS and scipy.fft threads; with more
than one, the detector searches with as many worker threads too (its `threads` parameter).
With `-o DIR` the run also writes every timed frame: bench.json (the figures and each frame's),
frames.csv (a row a frame: namespace, stamp, ms, CPU ms, each stage's ms, candidates, declared)
and frames.png (each frame's stages stacked in processing order against the FFT floor, twice
it and a 30 Hz camera's period; each stage's median beside).
"""
from __future__ import annotations

import os
import statistics as stats
import sys
import tempfile
import time

import numpy as np

from atr_ros.tools.detect import DetectRun, parse_args as detect_args


def _percentile(values, q: float) -> float:
    return float(np.percentile(values, q)) if len(values) else float("nan")


class _BenchRun(DetectRun):
    """`atr detect`'s run with each frame timed and its messages serialized instead of written."""

    def __init__(self, args, warmup: int, max_frames: int | None, threads: int | None = None, repeat: int = 1,
                 prepare: bool = False):
        super().__init__(args)
        self.warmup, self.max_frames, self.threads, self.repeat = warmup, max_frames, threads, repeat
        self.prepare = prepare
        self.prepared: list[float] = []           # seconds of each namespace's first view prepared
        self._prepared_ns: set[str] = set()       # the namespaces whose first view was prepared
        self.frames: list[dict] = []              # timed frames (after each namespace's warm-up)
        self.first: list[dict] = []               # warm-up frames
        self.floor_s: list[float] = []
        self.floor_cpu_s: list[float] = []
        self._floor_input = None

    def _make_runs(self, bag_topics) -> None:
        super()._make_runs(bag_topics)
        if self.threads is not None:
            for run in self.runs.values():
                run.step.pipeline.set_workers(self.threads)

    def _process(self, writer, run, msg, log_time: int) -> None:
        for _ in range(self.repeat):
            if not self._process_once(run, msg):
                return

    def _process_once(self, run, msg) -> bool:
        """One timed processing of an image; False when it is not processed (skipped, or the
        frames to time are done)."""
        from rclpy.serialization import serialize_message
        from atr_ros.nodes.detector_step import SkipFrame
        if self.max_frames is not None and len(self.frames) >= self.max_frames:
            return False
        if self.prepare and run.processed == 0 and run.ns not in self._prepared_ns:
            self._prepared_ns.add(run.ns)       # the node prepares the view while no image comes
            t0 = time.perf_counter()
            if run.step.prepare_latest():
                self.prepared.append(time.perf_counter() - t0)
        c0, t0 = time.process_time(), time.perf_counter()
        try:
            result = run.step.process_image(msg)
        except SkipFrame as e:
            run.skipped[e.reason] = run.skipped.get(e.reason, 0) + 1
            return False
        t1 = time.perf_counter()
        serialize_message(run.step.detections_message(result))
        serialize_message(run.step.markers_message(result))
        t2 = time.perf_counter()
        frame = dict(result.stage_s, message=t2 - t1)
        frame["ns"], frame["stamp_ns"] = run.ns, msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        frame["total"] = t2 - t0
        frame["cpu"] = time.process_time() - c0
        frame["candidates"] = len(result.detections)
        frame["declared"] = int(result.detections["declared"].sum())
        frame["shape"] = result.gray.shape
        (self.first if run.processed < self.warmup else self.frames).append(frame)
        run.processed += 1
        self._floor(result.gray.shape, len(run.step.pipeline.models))
        self._progress()
        return True

    def _floor(self, shape, n_classes: int) -> None:
        from atr_ros.tools.bench import fft_floor
        if self._floor_input is None or self._floor_input.shape != shape:
            self._floor_input = np.random.default_rng(0).random(shape, dtype=np.float32)
        forward, inverse, cpu = fft_floor(self._floor_input, n_classes)
        self.floor_s.append(forward + inverse)
        self.floor_cpu_s.append(cpu)

    def _progress(self, final: bool = False) -> None:
        if self.args.quiet or final:
            return
        now = time.monotonic()
        if now - self._last_progress < 0.5:
            return
        self._last_progress = now
        done = len(self.frames) + len(self.first)
        print(f"\ratr bench: {done} frames ({done / max(now - self._started, 1e-6):.1f}/s)",
              end="", file=sys.stderr, flush=True)


def _pin(threads: int) -> list[int]:
    """Pin this process to `threads` of the CPUs it may use (the lowest numbered); the CPUs."""
    if not hasattr(os, "sched_getaffinity"):
        return []
    allowed = sorted(os.sched_getaffinity(0))
    chosen = allowed[:threads]
    os.sched_setaffinity(0, chosen)
    return chosen


def run_bag_benchmark(bag: str, params: str | None = None, targets: str | None = None,
                      namespaces: list[str] | None = None, frames: int | None = None, warmup: int = 1,
                      threads: int = 1, quiet: bool = True, repeat: int = 1, prepare: bool = False,
                      per_frame: bool = False) -> dict:
    """The numbers of `atr bench --bag` (see the module docstring); with `per_frame` each timed
    frame's too (`per_frame`: namespace, stamp, ms, CPU ms, stages' ms, candidates, declared).
    Raises BagError or ValueError for a bag, params or targets file the detector refuses."""
    import scipy.fft as sfft
    from threadpoolctl import threadpool_limits
    from atr_ros.core.pipeline import STAGES

    cpus = _pin(threads)
    with tempfile.TemporaryDirectory() as tmp:
        argv = [bag, "-o", os.path.join(tmp, "out.mcap")] + (["--params", params] if params else []) \
            + (["--targets", targets] if targets else []) + (["--ns", *namespaces] if namespaces else []) \
            + (["--quiet"] if quiet else [])
        run = _BenchRun(detect_args(argv), warmup, frames, threads if threads > 1 else None, repeat, prepare)
        with threadpool_limits(limits=threads), sfft.set_workers(threads):
            run.run()
    if not quiet:
        print(file=sys.stderr)
    timed = run.frames
    if not timed:
        raise ValueError(f"{bag}: no frame was processed after the warm-up of {warmup} per namespace "
                         f"({len(run.first)} warm-up frames)")
    names = ("decode", "view") + STAGES + ("message",)
    totals = [f["total"] for f in timed]
    mean_total = float(np.mean(totals))
    floor = stats.median(run.floor_s)
    stages = {k: {"median_ms": 1e3 * stats.median(f[k] for f in timed),
                  "mean_ms": 1e3 * float(np.mean([f[k] for f in timed])),
                  "share": float(np.mean([f[k] for f in timed])) / mean_total} for k in names}
    median = stats.median(totals)
    result = {
        "bag": str(bag), "params": params, "threads": threads, "cpus": cpus, "repeat": repeat,
        "namespaces": sorted(run.runs), "frame": list(timed[0]["shape"][::-1]),
        "classes": [m.name for m in next(iter(run.runs.values())).step.pipeline.models],
        "search_workers": next(iter(run.runs.values())).step.pipeline.workers,
        "frames": len(timed), "warmup_frames": len(run.first),
        "skipped": {ns: r.skipped for ns, r in run.runs.items() if r.skipped},
        "frame_ms": {"median": 1e3 * median, "mean": 1e3 * mean_total, "p95": 1e3 * _percentile(totals, 95),
                     "max": 1e3 * max(totals)},
        "cpu_ms": {"median": 1e3 * stats.median(f["cpu"] for f in timed)},
        "fps": 1.0 / median,
        "warmup_ms": {"median": 1e3 * stats.median(f["total"] for f in run.first),
                      "max": 1e3 * max(f["total"] for f in run.first)} if run.first else None,
        "prepare_ms": {"views": len(run.prepared), "median": 1e3 * stats.median(run.prepared),
                       "max": 1e3 * max(run.prepared)} if run.prepared else None,
        "stages": stages,
        "fft_floor_ms": 1e3 * floor, "fft_floor_cpu_ms": 1e3 * stats.median(run.floor_cpu_s),
        "over_floor": median / floor, "p95_over_floor": _percentile(totals, 95) / floor,
        "candidates_per_frame": float(np.mean([f["candidates"] for f in timed])),
        "declared_per_frame": float(np.mean([f["declared"] for f in timed])),
        "load_average": [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else None,
    }
    if per_frame:
        result["per_frame"] = [{"ns": f["ns"], "stamp_ns": f["stamp_ns"], "ms": 1e3 * f["total"],
                                "cpu_ms": 1e3 * f["cpu"], "stages_ms": {k: 1e3 * f[k] for k in names},
                                "candidates": f["candidates"], "declared": f["declared"]} for f in timed]
    return result


#: A camera's frame period the frames are drawn against (30 Hz).
CAMERA_PERIOD_MS = 1e3 / 30


def write_frames(result: dict, folder: str) -> None:
    """bench.json, frames.csv and frames.png of a `run_bag_benchmark(per_frame=True)` result
    into `folder` (module docstring)."""
    import csv
    import json
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    frames, names = result["per_frame"], list(result["stages"])
    with open(os.path.join(folder, "bench.json"), "w") as f:
        json.dump(result, f, indent=1)
    with open(os.path.join(folder, "frames.csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["ns", "stamp_ns", "ms", "cpu_ms", *(f"{n}_ms" for n in names), "candidates", "declared"])
        for fr in frames:
            w.writerow([fr["ns"], fr["stamp_ns"], f"{fr['ms']:.3f}", f"{fr['cpu_ms']:.3f}",
                        *(f"{fr['stages_ms'][n]:.3f}" for n in names), fr["candidates"], fr["declared"]])
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(13, 4.8), gridspec_kw={"width_ratios": [3.2, 1]})
    x = np.arange(len(frames))
    bottom = np.zeros(len(frames))
    colours = plt.get_cmap("tab20").colors
    for i, n in enumerate(names):
        v = np.array([fr["stages_ms"][n] for fr in frames])
        if v.any():
            ax.bar(x, v, bottom=bottom, width=1.0, color=colours[i % len(colours)], label=n, linewidth=0)
        bottom += v
    floor = result["fft_floor_ms"]
    for y, style, label in ((floor, "--", f"FFT floor {floor:.1f} ms"), (2 * floor, ":", "2x the floor"),
                            (CAMERA_PERIOD_MS, "-", "30 Hz")):
        ax.axhline(y, color="k", linestyle=style, linewidth=1, label=label, zorder=3)
    fm = result["frame_ms"]
    bag = os.path.join(*os.path.normpath(result["bag"]).split(os.sep)[-2:])      # its folder and name
    ax.set(xlabel="timed frame (processing order)", ylabel="ms", xlim=(-0.5, len(frames) - 0.5),
           title=f"{bag}: median {fm['median']:.1f} ms ({result['over_floor']:.1f}x the floor), p95 "
                 f"{fm['p95']:.1f} ms, {len(result['classes'])} classes, {result['threads']} thread(s)")
    ax.legend(fontsize=7, ncol=2, loc="upper right")
    med = [result["stages"][n]["median_ms"] for n in names]
    bx.barh(names[::-1], med[::-1], color=[colours[i % len(colours)] for i in range(len(names))][::-1])
    bx.set(xlabel="median ms", title="per stage")
    fig.tight_layout()
    fig.savefig(os.path.join(folder, "frames.png"), dpi=110)
    plt.close(fig)


def format_table(r: dict) -> str:
    w, h = r["frame"]
    held = f", each image {r['repeat']} times" if r.get("repeat", 1) > 1 else ""
    lines = [f"atr bench --bag {r['bag']}: {r['frames']} frames of {w}x{h}{held} ({', '.join(r['namespaces'])}), "
             f"classes {', '.join(r['classes'])}, params {r['params'] or '(defaults)'}, "
             f"{r['threads']} thread(s) on CPU {','.join(map(str, r['cpus'])) or '?'}, "
             f"{r['search_workers']} search worker(s)",
             "", f"{'stage':<16}{'median ms':>11}{'mean ms':>10}{'share':>8}"]
    for name, s in r["stages"].items():
        lines.append(f"{name:<16}{s['median_ms']:>11.2f}{s['mean_ms']:>10.2f}{100 * s['share']:>7.1f}%")
    f = r["frame_ms"]
    lines += ["", f"{'frame':<16}{f['median']:>11.2f}{f['mean']:>10.2f}    p95 {f['p95']:.2f}, max {f['max']:.2f} ms,"
                  f" cpu {r['cpu_ms']['median']:.2f} ms",
              f"frames/s {r['fps']:.1f}; FFT floor (1 rfft2 + {len(r['classes'])} irfft2 at {w}x{h}) "
              f"{r['fft_floor_ms']:.2f} ms: frame / floor {r['over_floor']:.2f}x (p95 {r['p95_over_floor']:.2f}x)"]
    if r.get("prepare_ms"):
        p = r["prepare_ms"]
        lines.append(f"views prepared before their first image (--prepare, {p['views']}): median {p['median']:.1f} "
                     f"ms, max {p['max']:.1f} ms")
    if r["warmup_ms"]:
        what = "their views prepared" if r.get("prepare_ms") else "templates for new views"
        lines.append(f"warm-up ({r['warmup_frames']} frames, {what}): median "
                     f"{r['warmup_ms']['median']:.1f} ms, max {r['warmup_ms']['max']:.1f} ms")
    lines.append(f"{r['candidates_per_frame']:.1f} candidates, {r['declared_per_frame']:.2f} declared per frame"
                 + "".join(f"; {ns} skipped {s}" for ns, s in r["skipped"].items())
                 + (f"; load average {r['load_average'][0]:.2f} on {os.cpu_count()} cores" if r["load_average"] else ""))
    return "\n".join(lines)
