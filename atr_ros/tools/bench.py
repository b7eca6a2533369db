"""`atr bench`: time the detector's two search modes against the FFT floor, on one core.

The benchmark is fixed: a 640 x 480 mono8 frame from a nadir camera (60 degree horizontal field of
view) 60 m above flat ground, three classes (a 2 x 2 x 1 m box, a sphere of radius 0.8 m, the
built-in truck) whose templates come from the TemplateBank at 10 degree azimuth steps (36
azimuths before the symmetry of box and sphere removes duplicates), and a scene with one target
of each class: bright silhouettes rendered through the same camera at off-grid azimuths, on
smoothly textured dark ground, with per-frame pixel noise. The silhouettes are rendered for the
templates' view geometry (the image centre), so they differ from the bank's only in azimuth.

Reported: the median per-frame time (mono8 in, candidates out; warm-up frame excluded) of mode
'fast' and mode 'exhaustive', their ratio, and the FFT floor = the time of one forward plus one
inverse real FFT per class at the frame size (timed between the fast frames, so under the same
machine load, same thread limits), with the fast mode's ratio to it. CPU time is shown beside
the wall time: on a loaded machine it is the steadier of the two. Everything runs on one thread (BLAS via threadpoolctl,
scipy.fft workers=1). It also checks what both modes declare: the fast mode must find what the
exhaustive one declares at the same place (+-1 px), and the three targets should be declared.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import statistics as stats
import sys
import time
from dataclasses import dataclass


WIDTH, HEIGHT, HFOV_DEG, ALTITUDE_M = 640, 480, 60.0, 60.0
AZIMUTH_STEP_DEG = 10.0
#: (class name, model spec, footprint pixel (u, v), world yaw in degrees)
TARGETS = (
    ("box", {"name": "box", "shape": "box", "size": [2.0, 2.0, 1.0]}, (170.0, 140.0), 23.0),
    ("sphere", {"name": "sphere", "shape": "sphere", "radius": 0.8}, (470.0, 110.0), 0.0),
    ("truck", {"name": "truck", "shape": "truck"}, (330.0, 340.0), 67.0),
)
GROUND_MEAN, GROUND_STD, TARGET_LEVEL, NOISE_STD = 0.22, 0.06, 0.92, 0.03


@dataclass
class Benchmark:
    camera: object
    pose: object
    classes: list
    frames: list          # uint8 H x W
    truth: list           # (class_id, row, col) of each target's footprint centre


def build_benchmark(n_frames: int, seed: int = 7) -> Benchmark:
    """The fixed benchmark: camera, templates, and `n_frames` noisy mono8 frames of one scene."""
    import numpy as np
    from scipy.ndimage import gaussian_filter
    from atr_ros.core.camera import CameraPose, PinholeCamera, ground_points
    from atr_ros.core.models import build_model
    from atr_ros.core.operators import window_centre
    from atr_ros.core.templates import TemplateBank

    camera = PinholeCamera.from_fov(WIDTH, HEIGHT, HFOV_DEG)
    pose = CameraPose.looking_down([0.0, 0.0, ALTITUDE_M], 90.0)
    models = [build_model(spec) for _, spec, _, _ in TARGETS]
    bank = TemplateBank(models, azimuth_step_deg=AZIMUTH_STEP_DEG)
    centre, _ = ground_points(camera, pose, np.array([[camera.cx, camera.cy]]))
    classes = bank.for_view(camera, pose, centre[0])

    rng = np.random.default_rng(seed)
    ground = gaussian_filter(rng.standard_normal((HEIGHT, WIDTH)), 4.0)
    ground = GROUND_MEAN + GROUND_STD * ground / ground.std()
    truth = []
    for class_id, (model, (_, _, uv, yaw)) in enumerate(zip(models, TARGETS)):
        # rendered for the templates' own view (the image centre) at an off-grid azimuth, so the
        # scene differs from the bank only by the azimuth step, not by the relief displacement
        # a nadir camera shows off-centre (the pipeline's range bands and view cache handle that)
        t = bank.silhouette(model, camera, pose, centre[0], math.radians(yaw))
        J, K = t.mask.shape
        cj, ck = window_centre(J, K)
        i, q = int(round(uv[1] - t.offset[0])), int(round(uv[0] - t.offset[1]))
        region = ground[i - cj:i - cj + J, q - ck:q - ck + K]
        region[t.mask > 0] = TARGET_LEVEL
        truth.append((class_id, uv[1], uv[0]))
    scene = gaussian_filter(ground, 0.6)          # a little optical blur
    frames = []
    for _ in range(n_frames):
        noisy = scene + NOISE_STD * rng.standard_normal(scene.shape)
        frames.append(np.clip(np.round(noisy * 255), 0, 255).astype(np.uint8))
    return Benchmark(camera, pose, classes, frames, truth)


def fft_floor(x: np.ndarray, inverses: int = 1) -> tuple[float, float, float]:
    """Wall seconds of one rfft2 of `x` (float32) and of `inverses` irfft2 of its spectrum, and
    CPU seconds of them all: the FFT floor both benchmarks compare the search with."""
    import scipy.fft as sfft
    c0, t0 = time.process_time(), time.perf_counter()
    spec = sfft.rfft2(x)
    t1 = time.perf_counter()
    for _ in range(inverses):
        sfft.irfft2(spec, s=x.shape)
    t2 = time.perf_counter()
    return t1 - t0, t2 - t1, time.process_time() - c0


def _run(frames, classes, config, floor_classes: int = 0):
    """Per-frame wall and CPU seconds (the first frame is a warm-up, excluded), the candidates of
    the last frame, and, with `floor_classes`, the FFT floor measured between the frames (so
    both see the same machine load): per frame, `floor_classes` forward + inverse pairs."""
    import numpy as np
    from atr_ros.core.detect import detect

    wall, cpu, fwd, inv, pair_cpu, cands = [], [], [], [], [], None
    x = np.random.default_rng(0).random(frames[0].shape, dtype=np.float32)
    for k, frame in enumerate([frames[0]] + list(frames)):
        c0, t0 = time.process_time(), time.perf_counter()
        gray = frame.astype(np.float32) * np.float32(1 / 255)
        cands = detect(gray, classes, config)
        dt, dc = time.perf_counter() - t0, time.process_time() - c0
        pc = 0.0
        for _ in range(floor_classes):
            f, i, c = fft_floor(x)
            pc += c
            if k:
                fwd.append(f)
                inv.append(i)
        if k and floor_classes:
            pair_cpu.append(pc)
        if k:
            wall.append(dt)
            cpu.append(dc)
    return wall, cpu, cands, fwd, inv, pair_cpu


def _matches(reference, other, tol: float = 1.0) -> tuple[int, int]:
    """(found, total): declared candidates of `reference` that `other` also declares, same class
    and polarity, footprint within `tol` px in row and column."""
    import numpy as np
    ref = reference[reference["declared"] == 1]
    oth = other[other["declared"] == 1]
    found = 0
    for c in ref:
        same = (oth["class_id"] == c["class_id"]) & (oth["polarity"] == c["polarity"]) & \
            (np.abs(oth["row"] - c["row"]) <= tol) & (np.abs(oth["col"] - c["col"]) <= tol)
        found += bool(same.any())
    return found, len(ref)


def _truth_found(cands, truth, tol: float = 3.0) -> int:
    import numpy as np
    dec = cands[cands["declared"] == 1]
    return sum(bool(((dec["class_id"] == c) & (np.hypot(dec["row"] - r, dec["col"] - q) <= tol)).any())
               for c, r, q in truth)


def run_benchmark(frames: int = 20, exhaustive_frames: int = 3, seed: int = 7) -> dict:
    """All the benchmark's numbers (see the module docstring), single-threaded."""
    import numpy as np
    import scipy.fft as sfft
    from threadpoolctl import threadpool_limits

    from atr_ros.core.detect import DetectorConfig, detect

    bench = build_benchmark(max(frames, exhaustive_frames), seed)
    n = len(bench.classes)
    with threadpool_limits(limits=1), sfft.set_workers(1):
        fast_t, fast_cpu, _, fwd, inv, floor_cpu = _run(bench.frames[:frames], bench.classes,
                                             DetectorConfig(mode="fast"), floor_classes=n)
        exh_t, exh_cpu, exh_c, _, _, _ = _run(bench.frames[:exhaustive_frames], bench.classes,
                                           DetectorConfig(mode="exhaustive"))
        # both modes on the same frame (the last exhaustive one) for the comparison
        gray = bench.frames[exhaustive_frames - 1].astype(np.float32) * np.float32(1 / 255)
        fast_same = detect(gray, bench.classes, DetectorConfig(mode="fast"))
    found, total = _matches(exh_c, fast_same)
    fast_s, exh_s = stats.median(fast_t), stats.median(exh_t)
    f, i = stats.median(fwd), stats.median(inv)
    floor = {"shape": [HEIGHT, WIDTH], "forward_s": f, "inverse_s": i, "floor_s": n * (f + i),
             "floor_cpu_s": stats.median(floor_cpu)}
    return {
        "frame": [WIDTH, HEIGHT],
        "classes": {c.name: len(c.templates) for c in bench.classes},
        "frames": {"fast": len(fast_t), "exhaustive": len(exh_t)},
        "fast_s": fast_s, "fast_fps": 1.0 / fast_s, "fast_cpu_s": stats.median(fast_cpu),
        "exhaustive_s": exh_s, "exhaustive_fps": 1.0 / exh_s, "exhaustive_cpu_s": stats.median(exh_cpu),
        "speedup": exh_s / fast_s,
        "fft": floor, "fast_over_floor": fast_s / floor["floor_s"],
        "fast_over_floor_cpu": stats.median(fast_cpu) / floor["floor_cpu_s"],
        "agreement": {"exhaustive_declared": total, "fast_found": found,
                      "fraction": found / total if total else 1.0},
        "targets": {"total": len(bench.truth), "fast_declared": _truth_found(fast_same, bench.truth),
                    "exhaustive_declared": _truth_found(exh_c, bench.truth)},
        "candidates": {"fast": int(len(fast_same)), "exhaustive": int(len(exh_c))},
        "load_average": [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else None,
    }


def format_table(r: dict) -> str:
    f = r["fft"]
    lines = [
        f"atr bench: {r['frame'][0]}x{r['frame'][1]} mono8, classes "
        + ", ".join(f"{k} ({v} templates)" for k, v in r["classes"].items()) + ", one thread",
        "",
        f"{'':<28}{'ms/frame':>10}{'frames/s':>10}{'cpu ms':>10}",
        f"{'fast':<28}{r['fast_s'] * 1e3:>10.2f}{r['fast_fps']:>10.1f}{r['fast_cpu_s'] * 1e3:>10.2f}",
        f"{'exhaustive':<28}{r['exhaustive_s'] * 1e3:>10.2f}{r['exhaustive_fps']:>10.1f}"
        f"{r['exhaustive_cpu_s'] * 1e3:>10.2f}",
        f"{'FFT floor (fwd+inv)/class':<28}{f['floor_s'] * 1e3:>10.2f}{'':>10}{f['floor_cpu_s'] * 1e3:>10.2f}",
        "",
        f"exhaustive / fast: {r['speedup']:.1f}x    fast / FFT floor: {r['fast_over_floor']:.2f}x"
        f" (cpu {r['fast_over_floor_cpu']:.2f}x)"
        f"    (rfft2 {f['forward_s'] * 1e3:.2f} ms + irfft2 {f['inverse_s'] * 1e3:.2f} ms at "
        f"{f['shape'][0]}x{f['shape'][1]}, x{len(r['classes'])} classes)",
        f"fast finds {r['agreement']['fast_found']}/{r['agreement']['exhaustive_declared']} of what exhaustive "
        f"declares (+-1 px); targets declared: fast {r['targets']['fast_declared']}/{r['targets']['total']}, "
        f"exhaustive {r['targets']['exhaustive_declared']}/{r['targets']['total']}",
        f"medians over {r['frames']['fast']} fast and {r['frames']['exhaustive']} exhaustive frames (warm-up "
        "excluded; the floor is timed between the fast frames)"
        + (f"; load average {r['load_average'][0]:.2f} on {os.cpu_count()} cores" if r.get("load_average") else ""),
    ]
    return "\n".join(lines)


#: The options each way of running the bench reads, and the defaults of those given none.
MODE_OPTIONS = {"fixed": ("frames", "exhaustive_frames", "seed"),
                "bag": ("frames", "params", "targets", "ns", "warmup", "threads", "repeat", "prepare", "quiet",
                        "output"),
                "live": ("params", "targets", "ns", "rate", "seconds", "yaw_rate", "climb_rate", "quiet")}
MODE_DEFAULTS = {"exhaustive_frames": 3, "seed": 7, "warmup": 1, "threads": 1, "repeat": 1, "rate": 10.0,
                 "seconds": 20.0, "yaw_rate": 0.0, "climb_rate": 0.0}
_MODE_NAMES = {"fixed": "the fixed benchmark (no --bag)", "bag": "--bag without --live", "live": "--live"}


def _options_outside_mode(args) -> str | None:
    """The line refusing options that the chosen way of running would silently ignore."""
    mode = "live" if args.live and args.bag is not None else "bag" if args.bag is not None else "fixed"
    if args.live and args.bag is None:
        return None                                 # refused below with its own line
    given = [o for os_ in MODE_OPTIONS.values() for o in os_ if getattr(args, o) not in (None, False)]
    outside = sorted({o for o in given if o not in MODE_OPTIONS[mode]}, key=given.index)
    if outside:
        names = ", ".join("--" + o.replace("_", "-") for o in outside)
        return f"{names} {'does' if len(outside) == 1 else 'do'} not apply to {_MODE_NAMES[mode]}"
    if mode == "live" and args.ns and len(args.ns) > 1:
        return "--live times one namespace: give one --ns"
    return None


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="atr bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, help="timed frames (fixed benchmark: of the fast mode, default 20; "
                    "--bag: at most this many after the warm-up, default all)")
    ap.add_argument("--exhaustive-frames", type=int,
                    help="timed frames of the exhaustive mode (default 3; it is slow)")
    ap.add_argument("--seed", type=int, help="scene and noise seed (default 7)")
    ap.add_argument("--bag", help="time the whole pipeline (atr detect's, the node's) on this bag's frames "
                    "instead, per stage (atr_ros.tools.bench_bag)")
    ap.add_argument("--params", help="with --bag: the detector's params file")
    ap.add_argument("--targets", help="with --bag: targets file (overrides the params file's)")
    ap.add_argument("--ns", nargs="+", metavar="NS", help="with --bag: only these namespaces (--live: one)")
    ap.add_argument("--warmup", type=int,
                    help="with --bag: first frames of each namespace timed apart (default 1)")
    ap.add_argument("--threads", type=int,
                    help="with --bag: CPUs, BLAS and FFT threads (default 1: one core)")
    ap.add_argument("--repeat", type=int,
                    help="with --bag: process each image this many times in turn, each timed as a frame: a "
                         "view held frame after frame, as in flight (default 1)")
    ap.add_argument("--prepare", action="store_true",
                    help="with --bag: prepare each namespace's first view from its pose before its first image, "
                         "timed apart, as the node does while no image comes (its prepare_idle)")
    ap.add_argument("--live", action="store_true",
                    help="with --bag: time a real detector process over DDS instead, image stamp to detections "
                         "received, one namespace's frames looped at --rate (atr_ros.tools.bench_live)")
    ap.add_argument("--rate", type=float, help="with --live: images per second (default 10)")
    ap.add_argument("--seconds", type=float,
                    help="with --live: seconds measured after the first detections (default 20)")
    ap.add_argument("--yaw-rate", type=float, metavar="DEG_S",
                    help="with --live: turn each published pose about the vertical by this many degrees a second "
                         "(the image unchanged): held views whose azimuth labels turn, as in flight (default 0)")
    ap.add_argument("--climb-rate", type=float, metavar="M_S",
                    help="with --live: raise each published pose by this many metres a second, up 40 m and down "
                         "again (the image unchanged): new views rendered and old ones let go, as over a long "
                         "flight (default 0)")
    ap.add_argument("--json", action="store_true", help="print the results as JSON")
    ap.add_argument("-o", "--output", metavar="DIR",
                    help="with --bag: also write every timed frame there (bench.json, frames.csv, frames.png)")
    ap.add_argument("--quiet", action="store_true", help="with --bag: no progress line")
    args = ap.parse_args(argv)
    bag_only = [o for o, v in (("--params", args.params), ("--targets", args.targets), ("--ns", args.ns))
                if v is not None]
    if args.bag is None and bag_only:
        print(f"atr bench: {', '.join(bag_only)} need --bag", file=sys.stderr)
        return 2
    refused = _options_outside_mode(args)
    if refused:
        print(f"atr bench: {refused}", file=sys.stderr)
        return 2
    for name, default in MODE_DEFAULTS.items():
        if getattr(args, name) is None:
            setattr(args, name, default)
    if args.frames is not None and args.frames < 1 or args.exhaustive_frames < 1 or args.warmup < 0 \
            or args.threads < 1 or args.repeat < 1:
        print("atr bench: --frames, --exhaustive-frames, --threads and --repeat must be at least 1, --warmup at "
              "least 0", file=sys.stderr)
        return 2
    if args.live:
        if args.bag is None:
            print("atr bench: --live needs --bag", file=sys.stderr)
            return 2
        from atr_ros.tools.bench_live import main_live
        return main_live(args)
    if args.bag is not None:
        from atr_ros.bag import BagError
        from atr_ros.tools import bench_bag
        from atr_ros.outputs import Stopped, check_output_dir, output_dir, signals_raise
        inputs = [args.bag, args.params, args.targets]
        try:
            with signals_raise():
                if args.output is not None:
                    check_output_dir(args.output, inputs, make_parents=True)      # before the work
                result = bench_bag.run_bag_benchmark(args.bag, args.params, args.targets, args.ns, args.frames,
                                                     args.warmup, args.threads, quiet=args.quiet, repeat=args.repeat,
                                                     prepare=args.prepare, per_frame=args.output is not None)
                if args.output is not None:
                    with output_dir(args.output, inputs, tool="atr bench", make_parents=True) as tmp:
                        bench_bag.write_frames(result, tmp)
        except Stopped as e:
            print(f"atr bench: {e}; nothing written", file=sys.stderr)
            return e.exit_status
        except (BagError, ValueError, OSError) as e:
            print(f"atr bench: {e}", file=sys.stderr)
            return 1
        if args.json:
            result.pop("per_frame", None)
        print(json.dumps(result, indent=2) if args.json else bench_bag.format_table(result))
        if args.output is not None:
            print(f"frames: {os.path.abspath(os.path.join(args.output, 'frames.png'))}")
        return 0
    result = run_benchmark(args.frames or 20, args.exhaustive_frames, args.seed)
    print(json.dumps(result, indent=2) if args.json else format_table(result))
    return 0
