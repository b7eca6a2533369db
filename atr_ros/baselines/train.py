"""`atr train-baseline --bags BAG ... -o MODEL_DIR`: train the Haar-feature boosted cascade of
the thesis' chapter 4, one cascade per target class, from simulated bags.

Positives are crops around the ground-truth targets of `--bags` (rotated, contrast-varied,
mirrored: `atr_ros.baselines.samples`); negatives come from the same frames away from every
target, from the target-free scenes of `--negatives`, and, for each class, the other classes'
positives (so that a cascade learns its class, not "a target"). From the second stage on, hard
negatives are mined: the windows the cascade so far accepts in the training frames away from the
class's own targets (other classes' targets included). With `--max-false-alarms-per-frame` stages are
added until at most that many false alarms per frame get through. Each class with enough positives gets
a cascade (`atr_ros.baselines.haar.train_cascade`), written as OpenCV cascade XML
(MODEL_DIR/<class>.xml, loadable by cv2.CascadeClassifier) with MODEL_DIR/model.json (classes,
window, training time and size, per-stage statistics). Use bags simulated with other seeds than
the ones you evaluate on.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time


from atr_ros.bag import BagError
from atr_ros.paths import config_path
from atr_ros.sim.progress import Progress
from atr_ros.outputs import publish_dir

#: a class needs this many distinct target views (before augmentation) to get a cascade
MIN_VIEWS = 5


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="atr train-baseline", description=__doc__.split("\n\n")[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bags", nargs="+", required=True, metavar="BAG", help="simulated bags with ground truth")
    p.add_argument("--negatives", nargs="*", default=[], metavar="BAG", help="bags of target-free scenes")
    p.add_argument("-o", "--output", required=True, metavar="MODEL_DIR", help="model folder to write")
    p.add_argument("--targets", help="targets file (default: the installed config/targets.yaml)")
    p.add_argument("--classes", nargs="+", metavar="NAME", help="only these classes")
    p.add_argument("--window", type=int, default=20, help="cascade window side, pixels (default 20)")
    p.add_argument("--stages", type=int, default=12, help="most stages per cascade (default 12)")
    p.add_argument("--max-false-alarms-per-frame", type=float, default=None, metavar="F",
                   help="stop adding stages once the cascade declares at most F false alarms per training "
                        "frame (distinct windows of a plausible size away from the class's targets; default: "
                        "train all --stages)")
    p.add_argument("--min-hit-rate", type=float, default=0.995, help="per stage (default 0.995)")
    p.add_argument("--max-false-alarm", type=float, default=0.5, help="per stage (default 0.5)")
    p.add_argument("--max-weak", type=int, default=40, help="most stumps per stage (default 40)")
    p.add_argument("--features", type=int, default=4000, help="Haar features drawn for each cascade (default 4000)")
    p.add_argument("--augment", type=int, default=8, help="positives per target view (default 8)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true", help="no progress output")
    return p.parse_args(argv)


def check_args(args) -> None:
    for name, v, lo, hi in (("--window", args.window, 8, 64), ("--stages", args.stages, 1, 50),
                            ("--max-weak", args.max_weak, 1, 1000), ("--features", args.features, 10, 10 ** 6),
                            ("--augment", args.augment, 1, 100)):
        if not lo <= v <= hi:
            raise ValueError(f"{name} must be in [{lo}, {hi}], got {v}")
    if not 0 < args.min_hit_rate <= 1 or not 0 < args.max_false_alarm < 1:
        raise ValueError("--min-hit-rate must be in (0, 1] and --max-false-alarm in (0, 1)")
    if args.max_false_alarms_per_frame is not None and not args.max_false_alarms_per_frame >= 0:
        raise ValueError(f"--max-false-alarms-per-frame must be >= 0, got {args.max_false_alarms_per_frame}")


def _negative_images(path: str):
    """Every mono8 camera image of a bag (no ground truth needed)."""
    from atr_ros.bag.reader import BagReader
    from atr_ros.baselines.frames import IMAGE_SUFFIX
    from atr_ros.interfaces.convert import image_to_array
    with BagReader(path) as bag:
        topics = [t for t, ty in bag.topics.items() if t.endswith(IMAGE_SUFFIX) and ty == "sensor_msgs/msg/Image"]
        if not topics:
            raise BagError(f"{path}: no NS{IMAGE_SUFFIX} topic to take negatives from")
        for topic, msg, _ in bag.decoded(topics):
            try:
                yield image_to_array(msg)
            except ValueError as e:
                raise BagError(f"{path}: {topic}: {e}") from None


def collect(args, models) -> tuple:
    import numpy as np
    from atr_ros.baselines.frames import IMAGE_SUFFIX, TruthBag
    from atr_ros.baselines.samples import SampleCollector
    collector = SampleCollector(models, window=args.window, augment=args.augment, seed=args.seed)
    frames = 0
    for path in args.bags:
        truth = TruthBag(path)
        bar = Progress(len(truth.frames), f"samples from {os.path.basename(path)}", enabled=not args.quiet)
        for frame, _, img in truth.images():
            bar.update()
            if img.dtype != np.uint8 or img.ndim != 2:
                raise BagError(f"{path}: {frame.source}{IMAGE_SUFFIX} must be mono8 for training")
            collector.add(frame.truth, frame.camera, frame.pose, img)
            frames += 1
        bar.close()
    for path in args.negatives:
        for img in _negative_images(path):
            if img.dtype == np.uint8 and img.ndim == 2:
                collector.add_background(img)
                frames += 1
    return collector.result(), frames


def train(args) -> dict:
    import numpy as np
    from atr_ros.baselines.cascade import MODEL_FORMAT
    from atr_ros.baselines.haar import train_cascade
    from atr_ros.baselines.samples import BackgroundMiner, MARGIN
    from atr_ros.core.models import load_targets
    check_args(args)
    targets = args.targets or config_path("targets.yaml")
    models = load_targets(targets)
    if args.classes:
        unknown = set(args.classes) - {m.name for m in models}
        if unknown:
            raise ValueError(f"{targets}: no class {', '.join(sorted(unknown))} "
                             f"(classes: {', '.join(m.name for m in models)})")
    t0 = time.perf_counter()
    samples, frames = collect(args, models)
    t_samples = time.perf_counter() - t0
    if len(samples.negatives) < 50:
        raise ValueError(f"only {len(samples.negatives)} negative windows found in the bags: need at least 50")
    out_parent = os.path.dirname(os.path.abspath(args.output))
    os.makedirs(out_parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=".train-", dir=out_parent)
    try:
        meta = {"format": MODEL_FORMAT, "window": args.window, "margin": MARGIN,
                "targets_file": os.path.abspath(targets), "bags": [os.path.abspath(b) for b in args.bags],
                "negative_bags": [os.path.abspath(b) for b in args.negatives], "frames": frames,
                "negatives": int(len(samples.negatives)), "sample_seconds": t_samples, "classes": {},
                "skipped": {}}
        for cid, m in enumerate(models):
            if args.classes and m.name not in args.classes:
                continue
            views = len(samples.sizes[m.name])
            if views < MIN_VIEWS:
                meta["skipped"][m.name] = f"{views} target views (need {MIN_VIEWS})"
                continue
            if not args.quiet:
                print(f"training {m.name}: {len(samples.positives[m.name])} positives "
                      f"({views} views), {len(samples.negatives)} negatives", file=sys.stderr)
            report = (lambda k, s: print(f"  stage {k}: {s['weak']} stumps, hit {s['hit_rate']:.3f}, "
                                         f"false alarm {s['false_alarm']:.3f}, false alarms per "
                                         f"training frame before it {s.get('false_alarms_per_frame', float('nan')):.1f}",
                                         file=sys.stderr)) if not args.quiet else None
            sizes = np.asarray(samples.sizes[m.name]) * MARGIN
            miner = BackgroundMiner(samples.backgrounds, args.window, (0.8 * sizes.min(), 1.25 * sizes.max()),
                                    seed=args.seed, class_id=cid, longer_side=m.longer_side)
            others = [samples.positives[o.name] for o in models if o.name != m.name and len(samples.positives[o.name])]
            pool = np.concatenate([samples.negatives, *others]) if others else samples.negatives
            c = train_cascade(samples.positives[m.name], pool, n_stages=args.stages,
                              min_hit_rate=args.min_hit_rate, max_false_alarm=args.max_false_alarm,
                              max_weak=args.max_weak, n_features=args.features, seed=args.seed,
                              progress=report, miner=miner, max_false_alarms_per_frame=args.max_false_alarms_per_frame)
            xml = f"{m.name}.xml"
            c.to_xml(os.path.join(tmp, xml))
            meta["classes"][m.name] = {
                "xml": xml, "stages": len(c.stages), "stumps": sum(len(s.stumps) for s in c.stages),
                "positives": int(len(samples.positives[m.name])), "views": views,
                "train_seconds": c.meta["train_seconds"], "hit_rate": c.meta["hit_rate"],
                "pool_false_alarm": c.meta["pool_false_alarm"], "stopped": c.meta.get("stopped", ""),
                "cross_class_negatives": int(sum(len(o) for o in others)),
                "false_alarms_per_frame": c.meta.get("false_alarms_per_frame"),
                "size_bytes": os.path.getsize(os.path.join(tmp, xml)),
                "stage_stats": [s.stats for s in c.stages]}
        if not meta["classes"]:
            raise ValueError("no class has enough target views to train a cascade: "
                             + "; ".join(f"{k}: {v}" for k, v in meta["skipped"].items()))
        meta["train_seconds"] = time.perf_counter() - t0
        meta["size_bytes"] = sum(c["size_bytes"] for c in meta["classes"].values())
        with open(os.path.join(tmp, "model.json"), "w") as f:
            json.dump(meta, f, indent=1)
        publish_dir(tmp, args.output)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return meta


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    try:
        meta = train(args)
    except (ValueError, OSError) as e:
        print(f"atr train-baseline: {e}", file=sys.stderr)
        return 1
    for name, c in meta["classes"].items():
        print(f"{name}: {c['stages']} stages, {c['stumps']} stumps, {c['size_bytes']} bytes, "
              f"trained in {c['train_seconds']:.1f} s (hit rate {c['hit_rate']:.3f}, "
              f"pool false alarm {c['pool_false_alarm']:.2e})")
    for name, why in meta["skipped"].items():
        print(f"{name}: skipped ({why})")
    print(f"model: {os.path.abspath(args.output)} ({meta['size_bytes']} bytes, "
          f"{meta['train_seconds']:.1f} s in all)")
    return 0
