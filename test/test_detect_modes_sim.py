"""The fast search mode finds what the exhaustive one declares, at the same place, on the
simulated thesis scenarios: at least 99 % of the exhaustive declarations, at the same place (±1 px),
and nothing of its own.

Each sample bag in bags/ is read frame by frame and run through the detector as `atr detect`
builds it (the shipped config/detector.yaml through step_from_params_file_values), once per
search mode. Both modes share one pipeline (switched with `update(search_mode=...)`), so they
search with the very same templates and a difference can only come from the search itself.
To keep the test fast the targets file holds only the classes of each scenario (their entries
copied from the shipped config/targets.yaml; the shipped thresholds of detector.yaml apply),
and dark_targets, made for `polarity: dark` detectors, is searched with polarity dark.
"""
from __future__ import annotations

import numpy as np
import pytest
import yaml

from atr_ros.tools import bench_live
from atr_ros.nodes.detector_step import step_from_params_file_values
from atr_ros.core.params import load_params_file
from atr_ros.paths import config_path

from test_detector_support import REPO

#: scenario -> (classes in its scene, polarity, frames compared)
SCENARIOS = {
    "single_box": (["box"], "bright", (0, 1)),
    "boxes_stripe": (["box"], "bright", (0, 1)),
    "spheres_truck": (["sphere", "truck"], "bright", (0, 1)),
    "tank_tree": (["tank"], "bright", (0, 1)),
    "ch5_four_frames": (["box", "sphere"], "bright", (0, 1)),     # box: the chapter's distractor
    "dark_targets": (["box", "sphere", "tractor"], "dark", (0, 1)),
}
#: "the same pixel, within one": the eight neighbours count (chessboard distance)
PIXEL_TOLERANCE = 1.0


def bag_frames(path, ns="/uav1"):
    """(camera_info, pose, image) messages of each frame, in stamp order (the live bench's reader)."""
    return bench_live.bag_frames(str(path), ns)[1]


def scenario_targets(tmp_path, classes) -> str:
    with open(config_path("targets.yaml")) as f:
        shipped = yaml.safe_load(f)["targets"]
    path = tmp_path / "targets.yaml"
    path.write_text(yaml.safe_dump({"targets": [t for t in shipped if t["name"] in classes]}))
    return str(path)


def matched(reference: np.ndarray, other: np.ndarray, tol: float) -> int:
    """How many of `reference`'s detections have their own detection of the same class in
    `other` within `tol` pixels (one to one, nearest first)."""
    used = np.zeros(len(other), bool)
    n = 0
    for d in reference:
        dist = np.maximum(np.abs(other["u"] - d["u"]), np.abs(other["v"] - d["v"]))
        dist[(other["class_id"] != d["class_id"]) | used] = np.inf
        if len(dist) and dist.min() <= tol:
            used[int(np.argmin(dist))] = True
            n += 1
    return n


@pytest.fixture(scope="module")
def comparison(tmp_path_factory):
    params = load_params_file(config_path("detector.yaml"), "detector")
    rows = []
    for name, (classes, polarity, frames) in SCENARIOS.items():
        tmp = tmp_path_factory.mktemp(name)
        step = step_from_params_file_values(params, "config/detector.yaml", scenario_targets(tmp, classes),
                                            warn=lambda text: None)   # other classes' thresholds
        step.pipeline.update(polarity=polarity)
        assert step.pipeline.params.search_mode == "fast"              # the shipped default
        messages = bag_frames(REPO / "bags" / f"{name}.mcap")
        for k in frames:
            info, pose, image = messages[k]
            step.add_camera_info(info)
            step.add_pose(pose)
            out = {}
            for mode in ("fast", "exhaustive"):
                step.pipeline.update(search_mode=mode)
                out[mode] = step.process_image(image).detections
            rows.append((name, k, out["fast"], out["exhaustive"]))
    return rows


def test_fast_declares_what_exhaustive_declares_at_the_same_pixel(comparison):
    total = found = extra = 0
    lines = []
    for name, k, fast, exhaustive in comparison:
        f, e = fast[fast["declared"] == 1], exhaustive[exhaustive["declared"] == 1]
        m = matched(e, f, PIXEL_TOLERANCE)
        total, found, extra = total + len(e), found + m, extra + len(f) - matched(f, e, PIXEL_TOLERANCE)
        lines.append(f"{name} frame {k}: exhaustive declares {len(e)}, fast finds {m} of them "
                     f"(+{len(f) - matched(f, e, PIXEL_TOLERANCE)} of its own); candidates "
                     f"{len(fast)} fast / {len(exhaustive)} exhaustive")
    print("\n" + "\n".join(lines) + f"\nall: fast finds {found} of {total} exhaustive declarations, "
          f"{extra} declared by fast only")
    assert total >= 20            # the scenes hold targets, and the detector declares them
    assert found >= 0.99 * total, f"fast finds {found} of {total}"
    assert extra == 0, f"fast declares {extra} of its own"


def test_matched_declarations_have_the_same_scores(comparison):
    """A declaration both modes make at the same pixel has the same z1 and z2 (to float
    rounding: the exhaustive mode sums the windows by FFT, the fast one gathers them) and
    azimuth: two independent computations of one statistic."""
    pairs = 0
    for name, k, fast, exhaustive in comparison:
        f, e = fast[fast["declared"] == 1], exhaustive[exhaustive["declared"] == 1]
        for d in e:
            dist = np.maximum(np.abs(f["u"] - d["u"]), np.abs(f["v"] - d["v"]))
            dist[f["class_id"] != d["class_id"]] = np.inf
            if not len(dist) or dist.min() > 0:
                continue
            g = f[int(np.argmin(dist))]
            pairs += 1
            assert abs(g["z1"] - d["z1"]) <= 1e-4 and abs(g["z2"] - d["z2"]) <= 1e-4, (name, k, g, d)
            assert g["azimuth"] == pytest.approx(d["azimuth"], abs=1e-4), (name, k, g, d)
    assert pairs >= 20
