"""`atr suite`: the detector's robustness suite, on the conditions of config/suite.yaml.

    atr suite -o DIR [--split tuning|evaluation|both] [--conditions NAME ...] [--frames N | --quick]
              [--variant NAME=PARAMS.yaml ...] [--haar-model MODEL_DIR | --train-haar]
              [--no-baselines] [--reuse] [--config FILE] [--quiet]

For each split and condition it simulates the split's seeds (`atr_ros.sim.conditions`, one bag of
every seed's frames, one namespace per seed), runs the detector as a user does: `atr detect BAG -o
OUT --targets TARGETS` with no params file (variant `default`), and with each `--variant`'s params
file, all on the same frames; scores each with `atr evaluate`; runs the comparators once on the same
frames (`atr evaluate --compare single matchtemplate`, and `haar` with a cascade); and writes
DIR/report: per condition the ROC of every method on one plot, the declared operating point, the
best Pd within 0.05 and 0.1 false alarms per frame, class-correct against class-agnostic Pd, the
class confusion and the detector's failure modes (why each target was missed, what each false
alarm was, with z1 and z2), as PNG, summary.md / summary.html and suite.json. The work (bags,
evaluations, logs) stays in DIR/work; `--reuse` keeps every product whose inputs (scenes, params,
targets, the code that made it) have not changed. The evaluation split is run only when asked
for: it must never be used to choose anything (docs/suite.md).
"""
from __future__ import annotations

import argparse
import glob
import hashlib
import json
import math
import os
import shutil
import sys
import time
from dataclasses import dataclass, field

import yaml

from atr_ros.paths import config_path
from atr_ros.sim.validate import Node, ScenarioError
from atr_ros.tools.procs import run_logged, venv_bin

SPLITS = ("tuning", "evaluation")
PACKAGE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: --quick: frames per condition (tuning split)
QUICK_FRAMES = 8
#: the default variant: the detector with no params file
DEFAULT_VARIANT = "default"
#: the diagnostic variant: default parameters with every class's thresholds lowered to
#: config/suite.yaml's `probe` (its candidates show the z1 and z2 the detector computes at targets
#: the other variants do not record)
PROBE_VARIANT = "probe"
#: rough cost of a step per frame, relative to a detection (for the progress lines' estimate)
STEP_COST = {"simulate": 0.1, "detect": 1.0, "evaluate": 0.3, "baselines": 1.5, "haar": 0.5, "train": 2.0}
#: comparators atr evaluate runs with --compare (haar joins them with a model)
BASELINES = ("single", "matchtemplate")
#: train-baseline options config/suite.yaml's `haar` section may set
HAAR_OPTIONS = ("window", "stages", "max_false_alarms_per_frame", "max_weak", "features", "augment",
                "min_hit_rate", "max_false_alarm", "seed")
#: the code each product depends on (a change re-makes the product under --reuse)
SIM_CODE = ("sim", "bag", "interfaces", "core/camera.py", "core/models.py", "core/records.py")
#: left out of the digests: the scene generator (the scenes it draws are part of the key)
NOT_CODE = ("sim/conditions.py",)
DETECT_CODE = SIM_CODE + ("core", "nodes", "tools/detect.py")
#: (tools/report.py draws; the suite reads only the numbers atr evaluate writes)
EVALUATE_CODE = ("core/evaluate.py", "tools/evaluate.py", "baselines/frames.py")
#: the comparators: S and matchTemplate, and the cascade's runner
COMPARE_CODE = {"baselines": DETECT_CODE + EVALUATE_CODE + ("baselines/correlation.py",),
                "haar": DETECT_CODE + EVALUATE_CODE + ("baselines/cascade.py", "baselines/haar.py",
                                                       "baselines/samples.py")}


# --- configuration ------------------------------------------------------------------------------

@dataclass(frozen=True)
class SuiteConfig:
    source: str
    targets_file: str
    frames_per_seed: int
    conditions: tuple[str, ...]
    seeds: dict
    comparator_params: dict
    haar: dict
    probe: tuple[float, float] = (0.3, 0.0)
    image: tuple[int, int] = (640, 480)

    def seeds_for(self, split: str, frames: int | None) -> list[int]:
        """The split's first seeds giving `frames` frames (all of them by default)."""
        seeds = list(self.seeds[split])
        if frames is None:
            return seeds
        n = math.ceil(frames / self.frames_per_seed)
        if n > len(seeds):
            raise ValueError(f"{self.source}: split {split} has {len(seeds) * self.frames_per_seed} frames per "
                             f"condition ({len(seeds)} seeds x {self.frames_per_seed}), --frames asks for {frames}")
        return seeds[:n]


def load_config(path: str) -> SuiteConfig:
    """Read and check a suite file; ValueError naming the file, the key and the problem."""
    from atr_ros.core.models import load_targets
    from atr_ros.sim.conditions import CONDITIONS
    try:
        with open(path, encoding="utf-8") as f:
            doc = yaml.safe_load(f)
    except FileNotFoundError:
        raise ValueError(f"{path}: suite file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: cannot read suite file: {e}") from None
    except yaml.YAMLError as e:
        raise ValueError(f"{path}: not valid YAML: {' '.join(str(e).split())}") from None
    if doc is None:
        raise ValueError(f"{path}: the suite file is empty")
    root = Node(doc, "", path)
    base = os.path.dirname(os.path.abspath(path))
    name = root.string("targets_file", "suite_targets.yaml")
    targets = name if os.path.isabs(name) else os.path.join(base, name)
    if not os.path.isfile(targets) and os.path.isfile(config_path(name)):
        targets = config_path(name)
    try:
        load_targets(targets)
    except ValueError as e:
        raise ScenarioError(f"{path}: targets_file: {e}") from None
    fps = root.number("frames_per_seed", 2, lo=1, hi=100, integer=True)
    im = root.child("image")
    image = (im.number("width", 640, lo=32, hi=4096, integer=True), im.number("height", 480, lo=24, hi=4096, integer=True))
    im.finish()
    conds = root.raw("conditions", list(CONDITIONS))
    if not isinstance(conds, list) or not conds or not all(isinstance(c, str) for c in conds):
        raise root.key_error("conditions", f"must be a non-empty list of condition names, got {conds!r}")
    unknown = [c for c in conds if c not in CONDITIONS]
    if unknown or len(set(conds)) != len(conds):
        raise root.key_error("conditions", f"must name distinct conditions among {', '.join(CONDITIONS)}, "
                                           f"got {conds!r}")
    comp = root.child("comparators")
    params = comp.raw("params", {})
    if not isinstance(params, dict):
        raise comp.key_error("params", f"must be a mapping of detector parameters, got {params!r}")
    comp.finish()
    haar = root.child("haar")
    options = {k: haar.raw(k) for k in HAAR_OPTIONS if haar.has(k)}
    for k in HAAR_OPTIONS:
        haar.raw(k, None)              # every known option counts as read, given or not
    haar.finish()
    pr = root.child("probe")
    probe = (pr.number("t1", 0.3, lo=0.0, hi=1.0), pr.number("t2", 0.0, lo=0.0, hi=1.0))
    pr.finish()
    splits = root.child("splits", required=True)
    seeds = {}
    for split in SPLITS:
        v = splits.raw(split)
        p = splits.key_path(split)
        if not isinstance(v, list) or not v:
            raise splits.error(f"must be a non-empty list of seeds, got {v!r}", p)
        for i, s in enumerate(v):
            if not isinstance(s, int) or isinstance(s, bool) or s < 0:
                raise splits.error(f"must be an integer >= 0, got {s!r}", f"{p}[{i}]")
        if len(set(v)) != len(v):
            raise splits.error("must not repeat a seed", p)
        seeds[split] = tuple(v)
    splits.finish()
    shared = sorted(set(seeds["tuning"]) & set(seeds["evaluation"]))
    if shared:
        raise splits.error(f"tuning and evaluation must not share seeds, both have {shared}")
    root.finish()
    cfg = SuiteConfig(path, targets, fps, tuple(conds), seeds, params, options, probe, image)
    _check_params(params, f"{path}: comparators.params", targets)
    _check_haar_options(cfg)
    return cfg


def _check_params(values: dict, where: str, targets: str) -> None:
    """A detector parameter set is refused here, by the detector's own checks, not hours later."""
    from atr_ros.nodes.detector_step import step_from_params_file_values
    try:
        step_from_params_file_values(values, where, targets, warn=lambda text: None)
    except ValueError as e:
        msg = str(e)
        raise ValueError(msg if msg.startswith(where) else f"{where}: {msg}") from None


def _check_haar_options(cfg: SuiteConfig) -> None:
    from atr_ros.baselines import train
    try:
        train.check_args(train.parse_args(["--bags", "x.mcap", "-o", "x", *haar_flags(cfg.haar)]))
    except (ValueError, SystemExit) as e:
        raise ValueError(f"{cfg.source}: haar: {e if isinstance(e, ValueError) else 'bad option'}") from None


def haar_flags(options: dict) -> list[str]:
    return [a for k, v in options.items() for a in (f"--{k.replace('_', '-')}", str(v))]


# --- fingerprints: what a product was made from ---------------------------------------------------

def code_digest(parts, root: str = PACKAGE) -> str:
    """Digest of the code of package parts (folders or .py files under `root`), comments,
    docstrings and layout left out: editing a docstring does not invalidate a day of detections."""
    import ast
    h = hashlib.sha256()
    for part in parts:
        full = os.path.join(root, part)
        files = [full] if full.endswith(".py") else sorted(glob.glob(os.path.join(full, "**", "*.py"), recursive=True))
        for f in files:
            if os.path.relpath(f, root) in NOT_CODE:
                continue
            with open(f, encoding="utf-8") as fh:
                tree = ast.parse(fh.read(), f)
            for node in ast.walk(tree):
                body = getattr(node, "body", None)
                if isinstance(body, list) and body and isinstance(body[0], ast.Expr) and \
                        isinstance(body[0].value, ast.Constant) and isinstance(body[0].value.value, str):
                    node.body = body[1:] or [ast.Pass()]
            h.update(os.path.relpath(f, root).encode())
            h.update(ast.dump(tree).encode())
    return h.hexdigest()


_DIGESTS: dict = {}


def _file_digest(path: str | None) -> str:
    if path is None:
        return "none"
    st = os.stat(path)
    key = (os.path.abspath(path), st.st_mtime_ns, st.st_size)
    if key not in _DIGESTS:
        h = hashlib.sha256()
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        _DIGESTS[key] = h.hexdigest()
    return _DIGESTS[key]


def _dir_digest(path: str) -> str:
    h = hashlib.sha256()
    for f in sorted(glob.glob(os.path.join(path, "*"))):
        h.update(os.path.basename(f).encode())
        h.update(_file_digest(f).encode())
    return h.hexdigest()


def fingerprint(*parts) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()


# --- the plan ---------------------------------------------------------------------------------------

@dataclass
class Step:
    label: str
    product: str            # file or folder the step makes
    key: object             # callable() -> fingerprint of its inputs, called once they exist
    run: object             # callable() making the product
    frames: int = 0
    kind: str = "detect"    # a STEP_COST key

    def fresh(self, key: str) -> bool:
        try:
            with open(self.product.rstrip("/") + ".key") as f:
                return f.read().strip() == key and os.path.exists(self.product)
        except OSError:
            return False

    def stamp(self, key: str) -> None:
        with open(self.product.rstrip("/") + ".key", "w") as f:
            f.write(key + "\n")


@dataclass
class Cell:
    """One split x condition: its bag, its detections per variant, its evaluations."""

    split: str
    condition: str
    folder: str
    seeds: list
    sim: str = ""
    det: dict = field(default_factory=dict)        # variant -> detections bag
    evals: dict = field(default_factory=dict)      # variant -> atr evaluate folder
    compare: dict = field(default_factory=dict)    # "baselines" / "haar" -> comparators' atr evaluate folder


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="atr suite", description=__doc__.split("\n\n")[2],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="work and report folder")
    p.add_argument("--split", choices=(*SPLITS, "both"), default="tuning",
                   help="seeds to run (default tuning; the evaluation seeds only for reporting)")
    p.add_argument("--conditions", nargs="+", metavar="NAME", help="only these conditions (default: the config's)")
    p.add_argument("--frames", type=int, metavar="N", help="frames per condition and split (the first seeds)")
    p.add_argument("--quick", action="store_true", help=f"--frames {QUICK_FRAMES} on the tuning split")
    p.add_argument("--variant", action="append", default=[], metavar="NAME=PARAMS.yaml",
                   help="also run the detector with this params file (repeatable); 'default' (no params "
                        "file) always runs")
    p.add_argument("--haar-model", metavar="DIR", help="compare this cascade (atr train-baseline)")
    p.add_argument("--train-haar", action="store_true",
                   help="train the cascade on the tuning frames (config's haar options) and compare it")
    p.add_argument("--no-baselines", action="store_true", help="skip the single statistic and matchTemplate")
    p.add_argument("--no-probe", action="store_true",
                   help="skip the diagnostic run with lowered thresholds (config's probe: z1 and z2 of missed targets)")
    p.add_argument("--reuse", action="store_true", help="keep products of a previous run whose inputs are unchanged")
    p.add_argument("--config", default=None, help="suite file (default config/suite.yaml)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    args = p.parse_args(argv)
    if args.quick:
        if args.frames is not None:
            p.error("--quick and --frames exclude each other")
        args.frames = QUICK_FRAMES
    if args.frames is not None and args.frames < 1:
        p.error("--frames must be at least 1")
    if args.haar_model and args.train_haar:
        p.error("--haar-model and --train-haar exclude each other")
    return args


def _variants(args, cfg: SuiteConfig) -> dict[str, str | None]:
    import re
    from atr_ros.core.params import load_params_file, no_section_applies
    out: dict[str, str | None] = {DEFAULT_VARIANT: None}
    taken = {DEFAULT_VARIANT, PROBE_VARIANT}
    for spec in args.variant:
        name, sep, path = spec.partition("=")
        if not sep or not re.fullmatch(r"[A-Za-z][A-Za-z0-9_-]*", name) or not path:
            raise ValueError(f"--variant {spec!r}: must be NAME=PARAMS.yaml (NAME: letters, digits, - or _)")
        if name in out or name in taken:
            raise ValueError(f"--variant {spec!r}: the name {name!r} is taken")
        if not os.path.isfile(path):
            raise ValueError(f"{path}: params file not found (--variant {name})")
        try:
            values = load_params_file(path, "detector")
        except ValueError as e:
            raise ValueError(str(e) if path in str(e) else f"{path}: {e}") from None
        if not values:
            raise ValueError(no_section_applies(path, "the detector") +
                             f" (--variant {name}: it would run the defaults)")
        _check_params(values, path, cfg.targets_file)
        out[name] = os.path.abspath(path)
    return out


class Suite:
    def __init__(self, args: argparse.Namespace):
        self.args = args
        self.cfg = load_config(args.config or config_path("suite.yaml"))
        self.conditions = list(args.conditions or self.cfg.conditions)
        from atr_ros.sim.conditions import CONDITIONS
        bad = [c for c in self.conditions if c not in CONDITIONS]
        if bad:
            raise ValueError(f"--conditions: unknown condition(s) {', '.join(bad)} (known: {', '.join(CONDITIONS)})")
        self.splits = list(SPLITS) if args.split == "both" else [args.split]
        if args.quick:
            self.splits = ["tuning"]
        self.variants = _variants(args, self.cfg)
        if args.haar_model and not os.path.isfile(os.path.join(args.haar_model, "model.json")):
            raise ValueError(f"{args.haar_model}: not a Haar baseline model folder (no model.json; "
                             "atr train-baseline or atr suite --train-haar builds one)")
        self.out = os.path.abspath(args.output)
        self.work = os.path.join(self.out, "work")
        self.atr = venv_bin("atr")
        self.cells: list[Cell] = []
        self.training_cells: list[Cell] = []       # tuning cells simulated only to train the cascade
        self.steps: list[Step] = []
        self.haar_model = os.path.abspath(args.haar_model) if args.haar_model else None

    # --- plan -------------------------------------------------------------------------------
    def plan(self) -> None:
        from atr_ros.core.models import load_targets
        cfg = self.cfg
        models = load_targets(cfg.targets_file)
        split_list = list(self.splits)
        if self.args.train_haar and "tuning" not in split_list:
            split_list.insert(0, "tuning")       # the cascade trains on the tuning frames
        seeds_of = {split: cfg.seeds_for(split, self.args.frames) for split in split_list}
        os.makedirs(os.path.join(self.work, "params"), exist_ok=True)
        self.params = {}
        for name, path in self.variants.items():
            self.params[name] = path or self._params_file(
                "default", {}, "no parameters: the detector's built-in defaults, as atr detect without --params")
        if not self.args.no_probe:
            t1, t2 = cfg.probe
            self.params[PROBE_VARIANT] = self._params_file(PROBE_VARIANT, {"thresholds": {
                m.name: {"t1": t1, "t2": t2} for m in models}}, "the diagnostic run: default parameters, "
                "every class's thresholds lowered to config/suite.yaml's probe")
            self.variants = {**self.variants, PROBE_VARIANT: self.params[PROBE_VARIANT]}
        self.comparator_params = self._params_file("comparators", cfg.comparator_params,
                                                   "the comparators' parameters (config/suite.yaml)")
        targets_digest = _file_digest(cfg.targets_file)
        sim_code = code_digest(SIM_CODE)
        for split in split_list:
            seeds = seeds_of[split]
            n = len(seeds) * cfg.frames_per_seed
            for cond in self.conditions:
                folder = os.path.join(self.work, f"{split}-{n}f", cond)
                cell = Cell(split, cond, folder, seeds)
                docs = self._scenario_docs(cond, seeds, models)
                cell.sim = os.path.join(folder, "sim.mcap")
                key = fingerprint("sim", docs, targets_digest, sim_code)
                self.steps.append(Step(f"{split}/{cond}: simulate {len(seeds)} scenes, {n} frames", cell.sim,
                                       lambda k=key: k, lambda c=cell, d=docs: self._simulate(c, d), n, "simulate"))
                (self.cells if split in self.splits else self.training_cells).append(cell)
        if self.args.train_haar:
            tuning = [c for c in self.cells + self.training_cells if c.split == "tuning"]
            baselines_code = code_digest(("baselines",))
            n = sum(len(c.seeds) for c in tuning) * cfg.frames_per_seed
            self.haar_model = os.path.join(self.work, f"haar-tuning-{n // max(1, len(tuning))}f")
            self.steps.append(Step(f"haar: train-baseline on {n} tuning frames", self.haar_model,
                                   lambda cells=tuning: fingerprint("haar", [_file_digest(c.sim) for c in cells],
                                                                    cfg.haar, targets_digest, baselines_code),
                                   lambda cells=tuning: self._train_haar(cells), n, "train"))
        detect_code, eval_code = code_digest(DETECT_CODE), code_digest(EVALUATE_CODE)
        compare_code = {group: code_digest(parts) for group, parts in COMPARE_CODE.items()}
        compare = [] if self.args.no_baselines else list(BASELINES)
        for cell in self.cells:
            n = len(cell.seeds) * cfg.frames_per_seed
            for name, path in self.variants.items():
                det = os.path.join(cell.folder, f"det_{name}.mcap")
                cell.det[name] = det
                self.steps.append(Step(f"{cell.split}/{cell.condition}: detect, {name}", det,
                                       lambda c=cell, p=path: fingerprint("detect", _file_digest(c.sim), _file_digest(p),
                                                                          targets_digest, detect_code),
                                       lambda c=cell, v=name: self._detect(c, v), n))
                ev = os.path.join(cell.folder, f"eval_{name}")
                cell.evals[name] = ev
                self.steps.append(Step(f"{cell.split}/{cell.condition}: evaluate, {name}", ev,
                                       lambda c=cell, v=name: fingerprint(
                                           "evaluate", _file_digest(c.sim), _file_digest(c.det[v]),
                                           _file_digest(self.params[v]), targets_digest, eval_code),
                                       lambda c=cell, v=name: self._evaluate(c, v), n, "evaluate"))
            groups = ([("baselines", compare)] if compare else []) + ([("haar", ["haar"])] if self.haar_model else [])
            for group, methods in groups:
                folder = os.path.join(cell.folder, f"eval_{group}")
                cell.compare[group] = folder
                key = (lambda c=cell, m=methods, g=group: fingerprint(
                    "compare", _file_digest(c.sim), m, _dir_digest(self.haar_model) if "haar" in m else None,
                    _file_digest(self.comparator_params), targets_digest, compare_code[g]))
                self.steps.append(Step(f"{cell.split}/{cell.condition}: compare ({' '.join(methods)})", folder, key,
                                       lambda c=cell, g=group, m=methods: self._compare(c, g, m), n, group))

    def _params_file(self, name: str, values: dict, what: str) -> str:
        path = os.path.join(self.work, "params", f"{name}.yaml")
        text = (f"# written by atr suite: {what}\n"
                + yaml.safe_dump({"/**": {"ros__parameters": dict(values)}}, sort_keys=True))
        if not os.path.isfile(path) or open(path).read() != text:
            with open(path, "w") as f:
                f.write(text)
        return path

    def _scenario_docs(self, cond: str, seeds: list[int], models) -> list[dict]:
        from atr_ros.sim.conditions import condition_scenario
        return [condition_scenario(cond, s, models, self.cfg.targets_file, self.cfg.frames_per_seed,
                                   start_time_s=1.7e9 + 100.0 * i, name=f"s{s}", size=self.cfg.image)
                for i, s in enumerate(seeds)]

    # --- the steps --------------------------------------------------------------------------------
    def _simulate(self, cell: Cell, docs: list[dict]) -> None:
        from atr_ros.sim.scenario import scenario_from_dict
        from atr_ros.sim.simulator import simulate_scenes
        scen_dir = os.path.join(cell.folder, "scenarios")
        shutil.rmtree(scen_dir, ignore_errors=True)
        os.makedirs(scen_dir)
        scenarios = []
        for doc in docs:
            path = os.path.join(scen_dir, f"{doc['uavs'][0]['name']}.yaml")
            with open(path, "w") as f:
                f.write(f"# atr suite: condition {cell.condition}, split {cell.split}; "
                        f"atr simulate {os.path.basename(path)} -o OUT.mcap renders it alone\n")
                yaml.safe_dump(doc, f, sort_keys=False)
            scenarios.append(scenario_from_dict(doc, source=path, base_dir=scen_dir))
        simulate_scenes(scenarios, cell.sim, progress=not self.args.quiet,
                        label=f"  simulate {cell.split}/{cell.condition}")

    def _detect(self, cell: Cell, variant: str) -> None:
        path = self.variants[variant]
        cmd = [self.atr, "detect", cell.sim, "-o", cell.det[variant], "--targets", self.cfg.targets_file, "--quiet"]
        if path:
            cmd += ["--params", path]
        run_logged(cmd, os.path.join(cell.folder, f"detect_{variant}.log"))

    def _evaluate(self, cell: Cell, variant: str) -> None:
        run_logged([self.atr, "evaluate", "--truth", cell.sim, "--detections", cell.det[variant],
                    "-o", cell.evals[variant], "--targets", self.cfg.targets_file, "--params", self.params[variant],
                    "--compare", "--quiet"], os.path.join(cell.folder, f"evaluate_{variant}.log"))

    def _compare(self, cell: Cell, group: str, methods: list[str]) -> None:
        model = ["--haar-model", self.haar_model] if "haar" in methods else []
        # the comparators' folder also scores the default detections (atr evaluate needs some); the
        # report takes the detector's numbers from each variant's own evaluation
        run_logged([self.atr, "evaluate", "--truth", cell.sim, "--detections", cell.det[DEFAULT_VARIANT],
                    "-o", cell.compare[group], "--targets", self.cfg.targets_file, "--params", self.comparator_params,
                    "--compare", *methods, *model, "--quiet"], os.path.join(cell.folder, f"compare_{group}.log"))

    def _train_haar(self, cells: list[Cell]) -> None:
        run_logged([self.atr, "train-baseline", "--bags", *[c.sim for c in cells], "-o", self.haar_model,
                    "--targets", self.cfg.targets_file, *haar_flags(self.cfg.haar)], self.haar_model + ".log")

    # --- running ----------------------------------------------------------------------------------
    def say(self, text: str) -> None:
        if not self.args.quiet:
            print(text, file=sys.stderr, flush=True)

    def execute(self) -> None:
        """Run the steps in order; with --reuse a step whose product was made from the same
        inputs is kept (inputs are digested when the step comes up, after the steps making them)."""
        self.say(f"atr suite: {len(self.steps)} steps; work in {self.work}")
        t0 = time.monotonic()
        weight = [max(1, s.frames) * STEP_COST[s.kind] for s in self.steps]
        done = spent = 0.0
        ran = kept = 0
        for i, s in enumerate(self.steps):
            key = s.key()
            if self.args.reuse and s.fresh(key):
                kept += 1
                self.say(f"[{i + 1}/{len(self.steps)}] {s.label}: kept")
                continue
            elapsed = time.monotonic() - t0
            left = sum(weight[i:])
            eta = f", about {_clock(spent / done * left)} left" if done else ""
            self.say(f"[{i + 1}/{len(self.steps)} {_clock(elapsed)}{eta}] {s.label}")
            os.makedirs(os.path.dirname(s.product), exist_ok=True)
            t = time.monotonic()
            s.run()
            s.stamp(key)
            spent += time.monotonic() - t
            done += weight[i]
            ran += 1
        self.say(f"atr suite: {ran} steps run, {kept} kept, in {_clock(time.monotonic() - t0)}")


def _clock(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}h{s // 60 % 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


def _interrupted(signum, frame):
    raise KeyboardInterrupt        # stops the running child too (subprocess.run kills it)


def main(argv: list[str]) -> int:
    import signal
    args = parse_args(argv)
    signal.signal(signal.SIGTERM, _interrupted)
    try:
        suite = Suite(args)
        suite.plan()
        suite.execute()
        from atr_ros.tools.suite_report import write
        path = write(suite)
    except (ValueError, OSError) as e:
        print(f"atr suite: {' '.join(str(e).split())}", file=sys.stderr)
        return 1
    print(path)
    return 0
