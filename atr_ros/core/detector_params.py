"""The detector's parameters: one table for the node, `atr detect`, `atr evaluate`, `atr demo`
and the core's `DetectorParams`, and the one rule that resolves a class's thresholds.

The node declares `DETECTOR_PARAMS` plus a `thresholds.<class>.t1` / `.t2` pair per class of the
targets file (`threshold_specs`); the offline tools read a ROS params file against the same specs
(`resolve_detector_values`); the pipeline gets a `DetectorParams` made from those values
(`detector_params`). Without a params file every entry point therefore runs the shipped
configuration, which is the table's defaults (config/detector.yaml restates them).

A class's thresholds, first found wins: `thresholds.<class>.*` (params file, `-p`, or run time),
the targets file's `thresholds` for that class, `default_t1` / `default_t2`.
"""
from __future__ import annotations

import math
from dataclasses import field, replace

from atr_ros.core.choices import COMPETITION_RULES, MODES, POLARITIES, STATISTICS
from atr_ros.core.models import TargetModel
from atr_ros.core.params import ParamSpec, existing_file, params_class, resolve_values

#: The detector's parameters (config/detector.yaml), per-class thresholds aside (`threshold_specs`).
DETECTOR_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("targets_file", "", "targets file (YAML, see README 'Targets file'); empty: the "
              "installed config/targets.yaml", read_only=True, check=existing_file),
    ParamSpec("statistic", "contrast", "the dual statistic: contrast (contrast-invariant: z1 the normalised "
              "correlation of the window with the silhouette, z2 the surround and inside split at the "
              "candidate's own midpoint) or thesis (z1 the mean brightness inside, z2 the share of pixels "
              "under binarize_threshold around it, eqs. 3.2-3.3)", choices=STATISTICS),
    ParamSpec("min_surround_inside", 0.5, "a candidate whose window reaches past the image border is "
              "declared only when at least this fraction of its surround lies inside the image (the "
              "rest is unknown, not clean)", range=(0.0, 1.0)),
    ParamSpec("dark_t2_allowance", 0.25, "contrast statistic: a dark-polarity candidate is declared with T2 "
              "lowered by this much (a dark target's own cast shadow is dark too and lies in its surround, "
              "where z2 counts it as target-like; a bright target's shadow is on the background's side); "
              "0: one T2 for both polarities", range=(0.0, 1.0)),
    ParamSpec("false_alarm_budget", 0.05, "contrast statistic: expected false alarms per frame the decision "
              "may make (shared by the classes and polarities), judged against each image's own background "
              "contrast; 0: declare by the thresholds alone", range=(0.0, 100.0)),
    ParamSpec("class_temperature", 0.01, "contrast statistic: how close another class's evidence at the same "
              "place (its fit z1, plus its shading: shading_weight) makes a candidate unsure of its class: "
              "its score is multiplied by its class posterior exp(e / tau) over the sum of it and each "
              "competing class's exp(e / tau); 0: scores left as they are (z1, z2 and the decision never "
              "change)", range=(0.0, 1.0)),
    ParamSpec("dark_class_temperature", 0.01, "contrast statistic: class_temperature for dark-polarity "
              "candidates (a dark target's cast shadow joins it into one dark blob and a dark surface shows "
              "little shading, so its classes' evidence says less about which class it is); 0: scores left "
              "as they are", range=(0.0, 1.0)),
    ParamSpec("cast_shadow_factor", 0.2, "contrast statistic, polarity both: a dark-polarity candidate next "
              "to a bright-polarity candidate at least as strong (within half their two gates J + K) is taken "
              "for that target's cast shadow: its score is multiplied by this and it is not declared; 1: off",
              range=(0.0, 1.0)),
    ParamSpec("shading_weight", 0.7, "contrast statistic: where classes compete for a place, each class's "
              "evidence is its fit z1 plus this weight times how much of the window its shaded surface "
              "explains (brightness linear in the surface normals: one light, any albedo); the larger "
              "evidence takes the place and the class posterior weighs it; 0: z1 alone",
              range=(0.0, 10.0)),
    ParamSpec("outline_search", False, "contrast statistic: also search every class's silhouette outlines "
              "along the image's edges, polarity-free (a target on a runway stripe or beside a tree, whose "
              "surround is not one background, has an outline where its region does not stand out); a place "
              "the region search has no candidate for becomes a candidate scoring its outline match less 0.1. "
              "Costs about 1.5x per frame (docs/detector.md)"),
    ParamSpec("outline_t", 0.75, "contrast statistic, outline_search: an outline candidate is declared when its "
              "outline match (the share of the silhouette's outline lying along image edges of its direction, "
              "in [0, 1]) reaches this and its class's T1, and enough of its surround lies inside the image", range=(0.0, 1.0)),
    ParamSpec("rival_fits", True, "contrast statistic: at every declared place, each class with no candidate "
              "of that polarity there is fitted too (its templates within 3 pixels of where they put the place), "
              "whatever its T1, and where its z1 there is within 0.15 of the declaring class's it competes for "
              "the place like the classes that found it (a sphere whose dark underside and shadow keep its "
              "silhouette under T1 while a narrower cylinder's passes is then still judged by its shading); "
              "false: the classes that passed T1 there alone"),
    ParamSpec("a", 0.7, "weight a of the first metric in the dual statistic a*z1 + (1-a)*z2 (thesis eq. 2.4)",
              range=(0.0, 1.0)),
    ParamSpec("azimuth_step_deg", 10.0, "azimuth step of the template bank, degrees",
              range=(0.5, 180.0), read_only=True),
    ParamSpec("polarity", "both", "target contrast: bright targets on dark ground, dark on "
              "bright, or both", choices=POLARITIES),
    ParamSpec("search_mode", "fast", "fast: frequency-domain region-of-interest pre-screen "
              "(thesis 3.3); exhaustive: every pixel, azimuth and class", choices=MODES),
    ParamSpec("binarize_threshold", 0.5, "threshold T of X-bar(T) in the second metric", range=(0.0, 1.0)),
    ParamSpec("max_range", 500.0, "ground farther than this slant range (metres) is not searched",
              range=(1.0, 100000.0)),
    ParamSpec("ground_height", 0.0, "height of the flat ground plane in the world frame, metres",
              range=(-10000.0, 10000.0)),
    ParamSpec("max_pose_age", 0.1, "an image needs a pose within this many seconds of its stamp",
              range=(0.0, 10.0)),
    ParamSpec("pose_wait", 0.1, "how long a frame waits for the pose of its stamp to arrive, seconds",
              range=(0.0, 2.0)),
    ParamSpec("prepare_idle", 1.0, "after this many seconds without an image (and before the first), "
              "each new pose's view is prepared (templates rendered, the search's first-use work done) "
              "while the detector waits, so the first image of a view does not wait for it; 0: never",
              range=(0.0, 3600.0), node_only=True),
    ParamSpec("publish_annotated", False, "publish atr/annotated (the image with candidates drawn)"),
    ParamSpec("world_frame", "map", "frame id of the world (ENU) frame: poses and detections",
              read_only=True, check=lambda v: None if v.strip() else "world_frame must not be empty"),
    ParamSpec("camera_mount", [0.0, 0.0, 0.0, 0.0, 0.0, 0.0], "body->optical transform [x, y, z, "
              "roll, pitch, yaw] (m, rad) when `pose` is the body pose; all zeros: pose is the optical frame",
              length=(6,), read_only=True),
    ParamSpec("band_tolerance", 0.1, "template scale spread allowed inside one range band (0.1 = 10%)",
              range=(0.01, 2.0)),
    ParamSpec("min_band_rows", 8, "a range band is never cut shorter than this many rows",
              range=(1, 100000)),
    ParamSpec("view_tolerance_deg", 15.0, "ray direction spread allowed inside one search tile, degrees "
              "(templates of one view must fit the perspective of the whole tile)", range=(0.5, 180.0)),
    ParamSpec("min_tile_px", 32, "search tiles are never cut narrower or shorter than this (pixels)",
              range=(4, 100000)),
    ParamSpec("default_t1", 0.7, "threshold T1 on z1 for classes the targets file gives none",
              range=(0.0, 1.0), read_only=True),
    ParamSpec("default_t2", 0.85, "threshold T2 on z2 for classes the targets file gives none",
              range=(0.0, 1.0), read_only=True),
    ParamSpec("nominal_altitude", 0.0, "without a pose, search as if seen from nadir at this "
              "height (detections then have no world position); 0: skip frames without a pose",
              range=(0.0, 100000.0)),
    ParamSpec("template_margin", 0.2, "ring of background around every silhouette in the second "
              "metric's window, as a fraction of its mean side: z2 then sees the target's surround",
              range=(0.0, 1.0)),
    ParamSpec("cluster_factor", 0.5, "candidates of one class closer than cluster_factor * (J + K) "
              "are one target (thesis 3.1.2 uses 1: it also merges targets a body length apart)",
              range=(0.05, 2.0)),
    ParamSpec("competition", "fit", "how overlapping candidates of different classes are ranked, after "
              "declared before undeclared: score (the normalised a*z1 + (1-a)*z2) or raw (the thesis' raw "
              "dual statistic of eq. 3.1, which favours the larger template)", choices=COMPETITION_RULES),
    ParamSpec("threads", 0, "worker threads for one frame (contrast statistic: its classes searched side "
              "by side; the results do not depend on it); 0: one per CPU this process may use. Much of a "
              "frame holds the GIL, so 2 threads gain far less than 2x in throughput, more in latency "
              "(the README's Live figures); detectors sharing a machine's cores: 1 each",
              range=(0, 256), read_only=True),
    ParamSpec("view_cache_size", 64, "views whose templates a detector keeps (a view: one search tile's "
              "quantised elevation and range; a frame has 1-25), with what its search makes of them; memory "
              "grows with the views kept, about 13-14 MiB each with the five default classes (README 'Memory'), "
              "and a view let go and seen again is rendered anew (30-100 ms a frame)",
              range=(4, 4096), read_only=True),
    ParamSpec("diagnostics_period", 1.0, "seconds between /diagnostics messages",
              range=(0.1, 60.0), read_only=True),
    ParamSpec("expected_rate", 0.0, "expected image rate, Hz, that /diagnostics grades the input "
              "against; 0: the rate of camera/camera_info (one per image from a camera driver)",
              range=(0.0, 1000.0), node_only=True),
    ParamSpec("enabled", True, "false: the detector pauses (subscribes to nothing, processes "
              "nothing) until set true again; also the ~/enable service", node_only=True),
    ParamSpec("publish_detection3d", False, "also publish atr/detections3d (vision_msgs/Detection3DArray, "
              "class names as ids); needs vision_msgs", read_only=True, node_only=True),
)

SPECS: dict[str, ParamSpec] = {s.name: s for s in DETECTOR_PARAMS}
#: fields the template bank is built with: they cannot change on a running pipeline
BANK_FIELDS = ("azimuth_step_deg",)


def threshold_specs(models: list[TargetModel], default_t1: float, default_t2: float) -> list[ParamSpec]:
    """`thresholds.<class>.t1` / `.t2` for every class, their defaults resolved by the rule of
    the module docstring (targets file, else default_t1 / default_t2); changeable at run time."""
    specs = []
    for m in models:
        th = m.thresholds or {}
        for key, default in (("t1", default_t1), ("t2", default_t2)):
            specs.append(ParamSpec(f"thresholds.{m.name}.{key}", float(th.get(key, default)),
                                   f"threshold {key.upper()} on z{key[1]} of class '{m.name}' "
                                   f"(normalised, [0, 1])", range=(0.0, 1.0)))
    return specs


def class_thresholds(models: list[TargetModel], default_t1: float, default_t2: float,
                     overrides: dict | None = None) -> dict[str, tuple[float, float]]:
    """(t1, t2) of every class by the rule of the module docstring: `overrides` (class name ->
    (t1, t2)), else the targets file's thresholds, else default_t1 / default_t2."""
    overrides = overrides or {}
    out = {}
    for m in models:
        th = m.thresholds or {}
        t1, t2 = overrides.get(m.name, (th.get("t1", default_t1), th.get("t2", default_t2)))
        out[m.name] = (float(t1), float(t2))
    return out


def thresholds_from_values(values: dict, class_names: list[str]) -> dict[str, tuple[float, float]]:
    """class name -> (t1, t2) for the classes whose `thresholds.<class>.t1` and `.t2` are both in
    `values` (ROS names)."""
    out = {}
    for name in class_names:
        t1, t2 = values.get(f"thresholds.{name}.t1"), values.get(f"thresholds.{name}.t2")
        if t1 is not None and t2 is not None:
            out[name] = (float(t1), float(t2))
    return out


def _check_thresholds(p) -> None:
    if not isinstance(p.thresholds, dict):
        raise ValueError("thresholds must map class names to (t1, t2)")
    for name, pair in p.thresholds.items():
        if not isinstance(pair, (tuple, list)) or len(pair) != 2:
            raise ValueError(f"thresholds[{name!r}] must be (t1, t2), got {pair!r}")
        for key, v in zip(("t1", "t2"), pair):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not 0.0 <= v <= 1.0:
                raise ValueError(f"thresholds.{name}.{key} must be in [0, 1], got {v!r}")
    p.detector_config()     # the detector's own invariants (DetectorConfig checks them once)


def _detector_config(p):
    """The DetectorConfig of these params (imported here: the detector takes its defaults from
    this module's table)."""
    from atr_ros.core.detect import DetectorConfig
    return DetectorConfig(a=p.a, binarize_threshold=p.binarize_threshold, polarity=p.polarity,
                          mode=p.search_mode, margin=p.template_margin, cluster_factor=p.cluster_factor,
                          competition=p.competition, statistic=p.statistic,
                          min_surround_inside=p.min_surround_inside, dark_t2_allowance=p.dark_t2_allowance,
                          false_alarm_budget=p.false_alarm_budget,
                          class_temperature=p.class_temperature, dark_class_temperature=p.dark_class_temperature,
                          shading_weight=p.shading_weight, cast_shadow_factor=p.cast_shadow_factor,
                          outline_search=p.outline_search, outline_t=p.outline_t, rival_fits=p.rival_fits)


DetectorParams = params_class(
    "DetectorParams", DETECTOR_PARAMS,
    """Validated values of the detector's table (attribute = parameter name), plus `thresholds`:
    class name -> (t1, t2), the resolved thresholds of each class (`class_thresholds`); a class
    missing there gets default_t1 / default_t2.""", __name__,
    extra_fields=[("thresholds", dict, field(default_factory=dict))],
    namespace={"__post_init__": _check_thresholds, "detector_config": _detector_config,
               "with_thresholds": lambda self, th: replace(self, thresholds=dict(th))})


def resolve_detector_values(given: dict, models: list[TargetModel], where: str, warn=None) -> dict:
    """Every parameter value (ROS names) from a params file's or the command line's `given`
    values, checked against the table and the classes' threshold specs: unknown names are
    refused, thresholds of classes the targets file does not have are ignored and reported
    through `warn(text)` (the node does the same). ValueError('<where>: reason')."""
    base = {k: v for k, v in given.items() if not k.startswith("thresholds.")}
    values = resolve_values(DETECTOR_PARAMS, base, where)
    specs = threshold_specs(models, values["default_t1"], values["default_t2"])
    per_class = {k: v for k, v in given.items() if k.startswith("thresholds.")}
    known = {s.name for s in specs}
    for name in sorted(set(per_class) - known):
        parts = name.split(".")
        if len(parts) == 3 and parts[2] in ("t1", "t2"):
            if warn is not None:
                warn(f"{where}: ignoring {name}: no class '{parts[1]}' in the targets file")
        else:   # not even shaped like a threshold: a typo must not pass silently
            raise ValueError(f"{where}: unknown parameter {name}")
        per_class.pop(name)
    values.update(resolve_values(specs, per_class, where))
    return values


def detector_params(values: dict, models: list[TargetModel]) -> "DetectorParams":
    """DetectorParams from parameter values (ROS names; defaults for the ones not given), every
    class's thresholds resolved (`class_thresholds`)."""
    own = DetectorParams.from_ros({k: v for k, v in values.items() if k in SPECS})
    given = thresholds_from_values(values, [m.name for m in models])
    return own.with_thresholds(class_thresholds(models, own.default_t1, own.default_t2, given))
