"""The detector's parameter table is the one owner of every limit, and one rule resolves a
class's thresholds for every entry point."""
from __future__ import annotations

import pytest

from atr_ros.core.detector_params import (DETECTOR_PARAMS, SPECS, DetectorParams, class_thresholds,
                                          detector_params, resolve_detector_values)
from atr_ros.core.models import build_model
from atr_ros.core.pipeline import DetectorPipeline
from atr_ros.core.templates import TemplateBank

MODELS = [build_model({"name": "plain", "shape": "box", "size": [2, 2, 1]}),
          build_model({"name": "tuned", "shape": "sphere", "radius": 0.8, "thresholds": {"t1": 0.45}})]


def test_the_config_object_takes_its_defaults_and_limits_from_the_table():
    p = DetectorParams()
    for spec in DETECTOR_PARAMS:
        assert p.to_ros()[spec.name] == (list(spec.default) if isinstance(spec.default, list) else spec.default)
    assert DetectorParams(a=1).a == 1.0 and isinstance(DetectorParams(a=1).a, float)   # integers for doubles
    with pytest.raises(ValueError, match=r"a must be in \[0, 1\], got 1.5"):
        DetectorParams(a=1.5)
    with pytest.raises(ValueError, match="polarity must be one of bright, dark, both"):
        DetectorParams(polarity="grey")


def test_the_azimuth_step_limit_is_the_same_for_the_table_the_params_and_the_bank():
    """The table said <= 360, the bank <= 180: a value the params accepted then failed the pipeline."""
    lo, hi = SPECS["azimuth_step_deg"].range
    with pytest.raises(ValueError, match="azimuth_step_deg must be in"):
        DetectorParams(azimuth_step_deg=hi + 20)
    DetectorPipeline(MODELS, DetectorParams(azimuth_step_deg=hi))          # the largest value builds
    with pytest.raises(ValueError, match="azimuth_step_deg"):
        TemplateBank(MODELS, azimuth_step_deg=hi + 20)


def test_a_class_threshold_comes_from_the_params_else_the_targets_file_else_the_default():
    got = class_thresholds(MODELS, 0.7, 0.6, {"plain": (0.9, 0.95)})
    assert got == {"plain": (0.9, 0.95), "tuned": (0.45, 0.6)}
    got = class_thresholds(MODELS, 0.7, 0.6)
    assert got == {"plain": (0.7, 0.6), "tuned": (0.45, 0.6)}
    # through the values of a params file, as atr detect and the node see them
    values = resolve_detector_values({"default_t2": 0.5, "thresholds.plain.t1": 0.3}, MODELS, "f.yaml")
    p = detector_params(values, MODELS)
    assert p.thresholds == {"plain": (0.3, 0.5), "tuned": (0.45, 0.5)}
    # a pipeline built from a bare DetectorParams resolves the same way
    pipe = DetectorPipeline(MODELS, DetectorParams(default_t1=0.7, default_t2=0.6))
    assert pipe.class_thresholds() == [(0.7, 0.6), (0.45, 0.6)]


def test_read_only_parameters_cannot_change_on_a_running_pipeline():
    pipe = DetectorPipeline(MODELS, DetectorParams())
    for name in (s.name for s in DETECTOR_PARAMS if s.read_only):
        with pytest.raises(ValueError, match=f"{name} cannot change after start"):
            pipe.update(**{name: SPECS[name].default})
    assert pipe.update(a=0.25).a == 0.25
