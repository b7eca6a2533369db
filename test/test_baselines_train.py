"""`atr train-baseline` on small simulated bags, and `atr evaluate` comparing every method on
another bag of the same scene: cascades per class in OpenCV's XML, training time and size in
model.json, comparisons on the same frames, and clean failures on bad input."""
from __future__ import annotations

import json
import os

import cv2
import numpy as np
import pytest
import yaml

from atr_ros.baselines.cascade import HaarBaseline
from atr_ros.baselines.frames import TruthBag
from atr_ros.baselines.train import main as train_main
from atr_ros.bag.writer import BagWriter
from atr_ros.core.models import load_targets
from atr_ros.core.records import DETECTION_DTYPE, empty
from atr_ros.interfaces.convert import make_header, records_to_pointcloud2
from atr_ros.paths import config_path
from atr_ros.sim.scenario import scenario_from_dict
from atr_ros.sim.simulator import simulate
from atr_ros.tools.evaluate import main as evaluate_main

SCENE = {
    "name": "train_small", "frames": 4,
    "ground": {"material": "grass"},
    "targets": [{"class": "box", "count": 6, "area": [-12, -8, 12, 8]},
                {"class": "sphere", "count": 2, "area": [-12, -8, 12, 8]}],
    "trees": [{"count": 2, "area": [-14, -9, 14, 9], "radius": [1.0, 1.5], "height": [4, 5]}],
    "uavs": [{"name": "uav1", "camera": {"width": 200, "height": 150, "hfov_deg": 60, "rate_hz": 2},
              "trajectory": {"type": "straight", "start": [-2, 0], "heading_deg": 90, "speed": 1.0,
                             "altitude": 20}}],
}


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp("train")
    for name, seed in (("train.mcap", 1), ("test.mcap", 2)):
        simulate(scenario_from_dict(dict(SCENE, seed=seed)), str(d / name), progress=False)
    return d


@pytest.fixture(scope="module")
def model(bags):
    rc = train_main(["--bags", str(bags / "train.mcap"), "-o", str(bags / "model"), "--window", "12",
                     "--stages", "4", "--features", "400", "--max-weak", "10", "--augment", "4", "--quiet"])
    assert rc == 0
    return bags / "model"


def test_model_folder(model):
    meta = json.loads((model / "model.json").read_text())
    # six boxes give enough views; the two spheres (one often under a tree) do not
    assert set(meta["classes"]) == {"box"} and "sphere" in meta["skipped"]
    box = meta["classes"]["box"]
    assert box["views"] >= 5 and box["positives"] == 4 * box["views"]
    assert 1 <= box["stages"] <= 4 and box["stumps"] >= box["stages"]
    assert box["size_bytes"] == os.path.getsize(model / "box.xml") == meta["size_bytes"]
    assert 0 < box["train_seconds"] <= meta["train_seconds"] < 60
    clf = cv2.CascadeClassifier(str(model / "box.xml"))
    assert not clf.empty()


def test_cascade_finds_boxes_in_another_bag(model, bags):
    models = load_targets(config_path("targets.yaml"))
    runner = HaarBaseline(str(model), models)
    truth = TruthBag(str(bags / "test.mcap"))
    hits = present = 0
    for frame, _, raw in truth.images():
        found = runner.process(raw, frame.camera, frame.pose)
        declared = found[found["declared"] == 1]
        assert np.all(declared["score"] >= 0) and np.all(found["class_id"] == 0)
        for t in frame.truth[(frame.truth["class_id"] == 0) & (frame.truth["visible"] >= 0.5)]:
            present += 1
            d = np.hypot(found["x"] - t["x"], found["y"] - t["y"])
            hits += bool(np.any(d <= 2.0))
    assert present >= 12
    assert hits / present >= 0.5, (hits, present)


def _perfect_detections(truth_path, out_path):
    """A detections bag with one declared detection on every present target (a perfect detector)."""
    truth = TruthBag(str(truth_path))
    with BagWriter(str(out_path)) as w:
        for fr in truth.sorted_frames():
            t = fr.truth[fr.truth["visible"] >= 0.5]
            d = empty(DETECTION_DTYPE, len(t))
            for name in ("x", "y", "z", "u", "v", "azimuth", "class_id"):
                d[name] = t[name]
            d["score"] = d["z1"] = d["z2"] = 0.9
            d["declared"] = 1
            w.write(fr.source + "/atr/detections", records_to_pointcloud2(d, make_header(fr.stamp_ns, "map")),
                    fr.stamp_ns)


TWO_CLASSES = """targets:
  - {name: box, shape: box, size: [2.0, 2.0, 1.0], thresholds: {t1: 0.8, t2: 0.7}}
  - {name: sphere, shape: sphere, radius: 0.8, thresholds: {t1: 0.8, t2: 0.7}}
"""


def test_evaluate_compares_every_method_on_the_same_frames(model, bags):
    _perfect_detections(bags / "test.mcap", bags / "det.mcap")
    # the scene's two classes (class ids 0 and 1 as in config/targets.yaml) keep the comparisons quick;
    # the detector's params file, with per-class thresholds for those two only
    (bags / "targets.yaml").write_text(TWO_CLASSES)
    with open(config_path("detector.yaml")) as f:
        params = yaml.safe_load(f)
    for section in params.values():
        th = section["ros__parameters"].get("thresholds")
        if isinstance(th, dict):
            section["ros__parameters"]["thresholds"] = {k: v for k, v in th.items() if k in ("box", "sphere")}
    (bags / "detector.yaml").write_text(yaml.safe_dump(params))
    out = bags / "report"
    rc = evaluate_main(["--truth", str(bags / "test.mcap"), "--detections", str(bags / "det.mcap"),
                        "--targets", str(bags / "targets.yaml"), "--params", str(bags / "detector.yaml"),
                        "-o", str(out), "--haar-model", str(model), "--quiet"])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    m = s["methods"]
    assert set(m) == {"dual", "single", "matchtemplate", "haar"}
    assert m["dual"]["auc"] == 1.0 and m["dual"]["operating"]["pd"] == 1.0
    assert m["dual"]["operating"]["false_alarms"] == 0
    for name in ("single", "matchtemplate", "haar"):
        assert 0.0 <= m[name]["auc"] <= 1.0 and 0.0 <= m[name]["auc_normalised"] <= 1.0
    # every method was scored on the same frames and targets
    import csv
    with open(out / "points.csv") as f:
        rows = list(csv.DictReader(f))
    assert {(r["frames"], r["present"]) for r in rows} == {(str(s["frames"]), str(s["present"]))}
    assert m["haar"]["operating"]["frames"] == s["frames"] == 4
    html = (out / "summary.html").read_text()
    assert "Training-based baseline" in html and "haar" in html


def test_train_refuses_a_bag_without_ground_truth(bags, tmp_path, capsys):
    with BagWriter(str(tmp_path / "empty.mcap")) as w:
        w.write("/uav1/atr/detections", records_to_pointcloud2(empty(DETECTION_DTYPE, 0), make_header(1, "map")), 1)
    rc = train_main(["--bags", str(tmp_path / "empty.mcap"), "-o", str(tmp_path / "m"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1 and "empty.mcap" in err[0] and "no ground truth" in err[0]
    assert not (tmp_path / "m").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_evaluate_refuses_a_folder_that_is_not_a_model(bags, tmp_path, capsys):
    (tmp_path / "not_a_model").mkdir()
    for extra in (["--compare", "haar"], ["--haar-model", str(tmp_path / "not_a_model")]):
        rc = evaluate_main(["--truth", str(bags / "test.mcap"), "--detections", str(bags / "det.mcap"),
                            "-o", str(tmp_path / "r"), "--quiet"] + extra)
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 1 and len(err) == 1 and not (tmp_path / "r").exists()
    assert "not_a_model" in err[0] and "model.json" in err[0]


def test_other_classes_are_negatives_and_training_stops_at_the_false_alarm_budget(model, bags, tmp_path):
    meta = json.loads((model / "model.json").read_text())
    box = meta["classes"]["box"]
    spheres = int(meta["skipped"]["sphere"].split()[0])          # "N target views (need 5)"
    assert spheres >= 1 and box["cross_class_negatives"] == 4 * spheres
    assert box["false_alarms_per_frame"] >= 0
    # a budget every cascade meets after its first stage: training stops there and says so
    rc = train_main(["--bags", str(bags / "train.mcap"), "-o", str(tmp_path / "m"), "--window", "12",
                     "--stages", "4", "--features", "400", "--max-weak", "10", "--augment", "4",
                     "--max-false-alarms-per-frame", "1e6", "--quiet"])
    assert rc == 0
    short = json.loads((tmp_path / "m" / "model.json").read_text())["classes"]["box"]
    assert short["stages"] == 1 and "false alarms per training frame" in short["stopped"]
    assert train_main(["--bags", str(bags / "train.mcap"), "-o", str(tmp_path / "n"),
                       "--max-false-alarms-per-frame", "-1", "--quiet"]) == 1


def test_hard_negatives_are_mined_next_to_other_classes_not_next_to_the_own_class():
    from atr_ros.baselines.haar import HaarCascade, HaarFeature, Stage, Stump
    from atr_ros.baselines.samples import BackgroundMiner
    accept_all = HaarCascade(12, 12, [HaarFeature(((0, 0, 12, 12, 1.0),), "xml")],
                             [Stage([Stump(0, 0.0, 1.0, 1.0)], 0.0)])
    image = np.random.default_rng(0).integers(0, 255, (120, 160), dtype=np.uint8)
    targets = [(40.0, 60.0, 24.0, 0), (120.0, 60.0, 24.0, 1)]     # (u, v, side, class_id)

    def near(miner, u):
        rects, _ = miner._accepted(miner._classifier(accept_all), image, targets)
        return sum(abs(r[0] + r[2] / 2 - u) < 6 and abs(r[1] + r[3] / 2 - 60) < 6 for r in rects)

    own = BackgroundMiner([(image, targets, None)], 12, (20, 28), class_id=0)
    assert near(own, 40.0) == 0 and near(own, 120.0) > 0
    every = BackgroundMiner([(image, targets, None)], 12, (20, 28))
    assert near(every, 40.0) == 0 and near(every, 120.0) == 0
    assert own.rate(accept_all) > every.rate(accept_all) > 0


def test_mined_windows_keep_to_the_sizes_a_target_could_have_where_they_are():
    from atr_ros.baselines.haar import HaarCascade, HaarFeature, Stage, Stump
    from atr_ros.baselines.samples import MARGIN, SIZE_TOLERANCE, BackgroundMiner, GroundScale
    from atr_ros.core.camera import CameraPose, PinholeCamera
    accept_all = HaarCascade(12, 12, [HaarFeature(((0, 0, 12, 12, 1.0),), "xml")],
                             [Stage([Stump(0, 0.0, 1.0, 1.0)], 0.0)])
    cam = PinholeCamera.from_fov(160, 120, 60.0)
    scale = GroundScale(cam, CameraPose.looking_down([0, 0, 20.0], 90.0))
    assert scale.at(np.array([80.0]), np.array([60.0]))[0] == pytest.approx(cam.fx / 20.0, rel=1e-3)
    image = np.random.default_rng(1).integers(0, 255, (120, 160), dtype=np.uint8)
    want = MARGIN * 2.0 * cam.fx / 20.0                          # a 2 m box's crop at nadir, 20 m
    sized = BackgroundMiner([(image, [], scale)], 12, (12, 40), longer_side=2.0)
    rects, weights = sized._accepted(sized._classifier(accept_all), image, [], scale)
    assert len(rects) and np.all(rects[:, 2] >= want / SIZE_TOLERANCE - 1e-9)
    assert np.all(rects[:, 2] <= want * SIZE_TOLERANCE + 1e-9)
    anywhere, _ = sized._accepted(sized._classifier(accept_all), image, [], None)
    assert anywhere[:, 2].max() > want * SIZE_TOLERANCE
    # distinct false alarms: accepted windows clustered one per window side, far fewer than raw
    peaks = BackgroundMiner.peaks(rects, weights)
    assert 0 < len(peaks) < len(rects) and np.all(np.diff(weights[peaks]) <= 0)
