"""The single-statistic and matchTemplate comparators: same range bands and TemplateBank templates
as the detector pipeline, peaks picked with the J + K spacing, geo-registered like detections."""
from __future__ import annotations

import math

import numpy as np
import pytest

from atr_ros.baselines.correlation import CorrelationBaseline, match_template, single_statistic
from atr_ros.core.camera import CameraPose, PinholeCamera, project_world
from atr_ros.core.models import build_model
from atr_ros.core.operators import decision_statistic, window_centre
from atr_ros.core.pipeline import DetectorParams, DetectorPipeline

CAMERA = PinholeCamera.from_fov(240, 180, 50.0)
POSE = CameraPose.looking_down([0.0, 0.0, 30.0], 90.0)
MODELS = [build_model({"name": "box", "shape": "box", "size": [3.0, 1.5, 1.0]}),
          build_model({"name": "sphere", "shape": "sphere", "radius": 0.8})]
TRUTH = [(-6.0, 3.0, 0, math.radians(30)), (5.0, -4.0, 1, 0.0)]   # x, y, class, yaw


@pytest.fixture(scope="module")
def scene():
    """A nadir frame with a box and a sphere painted from their silhouettes, a bright stripe and noise."""
    pipe = DetectorPipeline(MODELS, DetectorParams())
    rng = np.random.default_rng(4)
    img = np.clip(rng.normal(0.25, 0.03, (CAMERA.height, CAMERA.width)), 0, 1).astype(np.float32)
    img[150:156, :] = 0.85                                    # a runway stripe
    for x, y, c, yaw in TRUTH:
        t = pipe.bank.silhouette(MODELS[c], CAMERA, POSE, np.array([x, y, 0.0]), yaw)
        (u, v), = project_world(CAMERA, POSE, np.array([[x, y, 0.0]]))[0]
        J, K = t.mask.shape
        cj, ck = window_centre(J, K)
        r0 = int(round(v - t.offset[0])) - cj
        c0 = int(round(u - t.offset[1])) - ck
        patch = img[r0:r0 + J, c0:c0 + K]
        patch[t.mask > 0] = 0.8
    return pipe, img


@pytest.mark.parametrize("method", ["single", "matchtemplate"])
def test_planted_targets_are_the_best_detections(scene, method):
    pipe, img = scene
    found = CorrelationBaseline(pipe, method).process(img, CAMERA, POSE)
    assert len(found) >= 2 and np.all(np.diff(found["score"]) <= 0)
    for x, y, c, _ in TRUTH:
        mine = found[found["class_id"] == c]
        best = mine[0]
        assert math.hypot(best["x"] - x, best["y"] - y) < 0.6, (method, c, best)
    # no two kept peaks of one class closer than the pipeline's cluster distance,
    # cluster_factor x the smallest J + K of that class's templates (the detector's own rule)
    classes = pipe.bank.for_view(CAMERA, POSE, np.zeros(3))
    assert pipe.params.cluster_factor == 0.5
    for c in classes:
        mine = found[found["class_id"] == c.class_id]
        spacing = pipe.params.cluster_factor * min(sum(t.mask.shape) for t in c.templates)
        d = np.hypot(mine["u"][:, None] - mine["u"][None, :], mine["v"][:, None] - mine["v"][None, :])
        assert np.all(d[np.triu_indices(len(mine), 1)] >= spacing - 1)
    assert np.all(found["declared"] == 0) and np.all(np.isnan(found["z1"]))


def test_single_statistic_is_the_cores_decision_statistic(scene):
    _, img = scene
    mask = np.zeros((9, 12), np.float32)
    mask[2:7, 3:9] = 1
    s = single_statistic(img, mask)
    S = decision_statistic(img, mask)
    assert s == pytest.approx((S / mask.size + 1) / 2, abs=1e-6)
    assert 0 <= s.min() and s.max() <= 1


def test_match_template_sits_at_window_centres(scene):
    _, img = scene
    mask = np.zeros((9, 12), np.float32)
    mask[2:7, 3:9] = 1
    r = match_template(img, mask)
    cj, ck = window_centre(9, 12)
    assert np.isneginf(r[cj - 1, ck]) and np.isneginf(r[0, 0]) and np.isfinite(r[cj, ck])
    win = img[10 - cj:10 - cj + 9, 20 - ck:20 - ck + 12].astype(float)
    want = np.corrcoef(win.ravel(), mask.ravel())[0, 1]
    assert r[10, 20] == pytest.approx(want, abs=1e-4)


def test_unknown_method_is_refused(scene):
    with pytest.raises(ValueError, match="method"):
        CorrelationBaseline(scene[0], "sad")
