"""The pure scoring core (atr_ros.core.evaluate): matching rules, sweeps, ROC areas, Table 3.1
ranges and the normalised false-alarm bound, on hand-made frames with known answers."""
from __future__ import annotations

import math

import numpy as np
import pytest

from atr_ros.core import evaluate as ev
from atr_ros.core.camera import CameraPose, PinholeCamera
from atr_ros.core.models import build_model
from atr_ros.core.records import DETECTION_DTYPE, FUSED_DTYPE, GROUND_TRUTH_DTYPE, empty

BOX = build_model({"name": "box", "shape": "box", "size": [2.0, 2.0, 1.0]})
TRUCK = build_model({"name": "truck", "shape": "truck"})
MODELS = [BOX, TRUCK]


def gt(rows):
    out = np.zeros(len(rows), GROUND_TRUTH_DTYPE)
    for i, (x, y, c, vis) in enumerate(rows):
        out[i] = (x, y, 0, 10 * x, 10 * y, 0, c, vis)
    return out


def det(rows):
    out = empty(DETECTION_DTYPE, len(rows))
    for i, (x, y, c, s) in enumerate(rows):
        out[i]["x"], out[i]["y"], out[i]["u"], out[i]["v"] = x, y, 10 * x, 10 * y
        out[i]["score"], out[i]["z1"], out[i]["z2"], out[i]["class_id"] = s, s, s, c
    return out


def frame(truth, cands, pixel_gate=None):
    t = gt(truth)
    return ev.prepare_frame("/uav1", 0, t, det(cands), ev.ground_gates(t["class_id"], MODELS),
                            ev.pixel_gates(t, MODELS, pixel_gate=pixel_gate))


def test_gates_follow_the_target_size():
    assert ev.ground_gates(np.array([0, 1]), MODELS) == pytest.approx([2.0, 0.5 * TRUCK.longer_side + 1.0])
    cam = PinholeCamera(100.0, 100.0, 50, 50, 101, 101)
    pose = CameraPose.looking_down([0, 0, 20.0], 90.0)
    t = gt([(0, 0, 0, 1.0)])
    # half of 2 m at 20 m depth with f = 100 px: 5 px
    assert ev.pixel_gates(t, MODELS, cam, pose)[0] == pytest.approx(5.0)
    assert ev.pixel_gates(t, MODELS, pixel_gate=7.0)[0] == 7.0
    assert np.isnan(ev.pixel_gates(t, MODELS)[0])


def test_ground_gate_edge_and_class():
    fr = frame([(0, 0, 0, 1.0)], [(1.99, 0, 0, 0.9), (2.01, 0, 0, 0.8), (0, 0, 1, 0.7)])
    out = ev.match(fr)
    # inside the 2 m gate: hit; just outside: false alarm; right place, wrong class: false alarm
    assert out.tolist() == [ev.HIT, ev.FALSE_ALARM, ev.FALSE_ALARM]


def test_greedy_by_score_one_per_target_nearest_first():
    # two boxes 3 m apart; the best detection sits between them, nearer the second
    fr = frame([(0, 0, 0, 1.0), (3, 0, 0, 1.0)], [(1.8, 0, 0, 0.9), (0.5, 0, 0, 0.8), (2.0, 0, 0, 0.7)])
    out = ev.match(fr)
    # 0.9 takes the nearer target (3, 0); 0.8 takes (0, 0); 0.7 finds both taken: false alarm
    assert out.tolist() == [ev.HIT, ev.HIT, ev.FALSE_ALARM]
    # the order is the score, not the list order
    out = ev.match(fr, order=np.array([0.1, 0.2, 0.3]))
    assert out.tolist() == [ev.FALSE_ALARM, ev.HIT, ev.HIT]


def test_dont_care_neither_hit_nor_false_alarm():
    fr = frame([(0, 0, 0, 0.49), (10, 0, 0, 0.5)], [(0.2, 0, 0, 0.9), (10.1, 0, 0, 0.8), (10.2, 0, 0, 0.7)])
    out = ev.match(fr)
    assert fr.n_present == 1                      # visible 0.5 counts, 0.49 does not
    assert out.tolist() == [ev.DONT_CARE, ev.HIT, ev.FALSE_ALARM]


def test_pixel_matching_without_world_coordinates():
    t = gt([(0, 0, 0, 1.0)])
    d = det([(0, 0, 0, 0.9), (0, 0, 0, 0.8)])
    d["x"] = np.nan
    d["u"], d["v"] = [3.0, 5.5], [4.0, 0.0]       # 5 px and 5.5 px from the truth pixel (0, 0)
    fr = ev.prepare_frame("/uav1", 0, t, d, ev.ground_gates(t["class_id"], MODELS),
                          ev.pixel_gates(t, MODELS, pixel_gate=5.0))
    assert ev.match(fr).tolist() == [ev.HIT, ev.FALSE_ALARM]
    with pytest.raises(ValueError, match="pixel gate"):
        ev.prepare_frame("/uav1", 0, t, d, ev.ground_gates(t["class_id"], MODELS), ev.pixel_gates(t, MODELS))


def test_targets_never_proposed_and_those_the_pose_registers_off_their_gate():
    # three present targets (gate 2 m): one with a candidate in its gate, one with a candidate on
    # its pixel but registered 5 m away, one with nothing near; one don't care with nothing
    t = gt([(0, 0, 0, 1.0), (20, 0, 0, 1.0), (40, 0, 0, 1.0), (60, 0, 0, 0.2)])
    d = det([(0.5, 0, 0, 0.9), (25, 0, 0, 0.8)])
    d["u"][1], d["v"][1] = 200.0 + 2.0, 0.0               # 2 px from target 1's pixel (200, 0)
    pixel_gate = np.full(len(t), 5.0)
    fr = ev.prepare_frame("/uav1", 0, t, d, ev.ground_gates(t["class_id"], MODELS), pixel_gate, class_agnostic=True)
    assert ev.never_proposed(fr).tolist() == [1, 2]
    assert ev.never_proposed(fr, in_image=True).tolist() == [2]
    assert ev.registered_off(fr).tolist() == [1]
    empty_frame = ev.prepare_frame("/uav1", 0, t, det([]), ev.ground_gates(t["class_id"], MODELS), pixel_gate)
    assert ev.never_proposed(empty_frame, in_image=True).tolist() == [0, 1, 2]
    assert ev.registered_off(empty_frame).tolist() == []


def test_bad_records_are_refused():
    t = gt([(0, 0, 0, np.nan)])
    with pytest.raises(ValueError, match="NaN visible"):
        ev.prepare_frame("/uav1", 5, t, det([]), np.ones(1), np.ones(1))
    d = det([(0, 0, 0, 0.5)])
    d["score"] = np.nan
    with pytest.raises(ValueError, match="NaN score"):
        ev.prepare_frame("/uav1", 5, gt([]), d, np.ones(0), np.ones(0))
    with pytest.raises(ValueError, match="class_id 7"):
        ev.ground_gates(np.array([7]), MODELS)


def test_prefix_sweep_equals_matching_at_every_threshold():
    rng = np.random.default_rng(3)
    frames = []
    for _ in range(20):
        truth = [(rng.uniform(0, 30), rng.uniform(0, 30), int(rng.integers(2)), rng.uniform(0.3, 1)) for _ in range(4)]
        cands = [(x + rng.normal(0, 1.5), y + rng.normal(0, 1.5), c, rng.uniform()) for x, y, c, _ in truth]
        cands += [(rng.uniform(0, 30), rng.uniform(0, 30), int(rng.integers(2)), rng.uniform()) for _ in range(5)]
        frames.append(frame(truth, cands))
    grid = np.linspace(0, 1, 41)
    fast = ev.sweep(frames, ev.field_of("score"), grid)
    # the same statistic under another name takes the re-matching path
    slow = ev.sweep(frames, lambda f: f.candidates["z1"].astype(float) + 0.0, grid,
                    order=lambda f: f.candidates["score"])
    assert [(p.hits, p.false_alarms) for p in fast] == [(p.hits, p.false_alarms) for p in slow]
    hits = [p.hits for p in fast]
    assert hits == sorted(hits, reverse=True) and hits[0] > 0 and fast[0].present == sum(f.n_present for f in frames)


def test_roc_area_of_a_staircase():
    # (FA/frame, Pd): best Pd within f is 0 on [0, .2), .5 on [.2, .6), .9 beyond
    fa, pd = [0.0, 0.2, 0.6, 0.4, 2.0], [0.0, 0.5, 0.9, 0.3, 1.0]
    assert ev.roc_auc(fa, pd, 1.0) == pytest.approx(0.2 * 0 + 0.4 * 0.5 + 0.4 * 0.9)
    assert ev.roc_auc(fa, pd, 0.5) == pytest.approx((0.3 * 0.5) / 0.5)
    assert ev.roc_auc([0.0], [1.0], 1.0) == 1.0
    assert ev.best_pd_at(fa, pd, [0.1, 0.2, 5.0]).tolist() == [0.0, 0.5, 1.0]
    with pytest.raises(ValueError):
        ev.roc_auc(fa, pd, 0.0)


def test_threshold_range_like_table_31():
    # a target at 0.8, a false alarm at 0.6: thresholds in (0.6, 0.8] find it alone
    fr = frame([(0, 0, 0, 1.0)], [(0.1, 0, 0, 0.8), (20, 0, 0, 0.6)])
    assert ev.threshold_range(fr, ev.field_of("z1")) == pytest.approx((0.6, 0.8))
    # a false alarm above the target: N/A
    fr = frame([(0, 0, 0, 1.0)], [(0.1, 0, 0, 0.5), (20, 0, 0, 0.6)])
    assert ev.threshold_range(fr, ev.field_of("z1")) is None
    # no target: every threshold above the best false alarm works
    fr = frame([], [(20, 0, 0, 0.6)])
    assert ev.threshold_range(fr, ev.field_of("z1")) == pytest.approx((0.6, 1.0))
    # the fixed other threshold removes the only hit: N/A
    fr = frame([(0, 0, 0, 1.0)], [(0.1, 0, 0, 0.8)])
    assert ev.threshold_range(fr, ev.field_of("z1"), ev.fixed_threshold("z2", [0.9, 0.9])) is None


def test_max_false_alarms_at_nadir_is_area_over_spacing_squared():
    cam = PinholeCamera(200.0, 200.0, 79.5, 59.5, 160, 120)
    pose = CameraPose.looking_down([0, 0, 40.0], 90.0)
    s = (2.0 + 2.0) * 200.0 / 40.0                         # box: (length + width) * f / depth = 20 px
    assert ev.max_false_alarms(cam, pose, MODELS) == pytest.approx(160 * 120 / s ** 2)
    assert ev.max_false_alarms(cam, pose, MODELS, spacing_px=10.0) == pytest.approx(160 * 120 / 100)
    up = CameraPose.looking_down([0, 0, 40.0], -20.0)      # every row above the horizon: no ground
    assert ev.max_false_alarms(cam, up, MODELS) == 0.0
    assert math.isnan(ev.max_false_alarms(None, None, MODELS))
    p = ev.SweepPoint(0.5, 3, 4, 6, 3, 48.0)
    assert (p.pd, p.fa_per_frame, p.fa_rate) == (0.75, 2.0, 0.125)


def test_fused_frames_count_targets_once_seen():
    seen = [(10, gt([(0, 0, 0, 1.0), (5, 0, 1, 0.2)])), (20, gt([(5, 0, 1, 0.9)]))]
    targets = ev.truth_targets(seen)
    assert [(t.class_id, t.first_seen_ns) for t in targets] == [(0, 10), (1, 20)]
    fused = np.zeros(2, FUSED_DTYPE)
    fused["x"], fused["class_id"], fused["score"], fused["declared"] = [0.5, 5.2], [0, 1], [0.9, 0.8], 1
    early = ev.fused_frame(15, fused, targets, MODELS)
    assert early.n_present == 1 and ev.match(early).tolist() == [ev.HIT, ev.DONT_CARE]
    late = ev.fused_frame(25, fused, targets, MODELS)
    assert late.n_present == 2 and ev.match(late).tolist() == [ev.HIT, ev.HIT]


# --- class-agnostic matching and the confusion matrix --------------------------------------------

SPHERE = build_model({"name": "sphere", "shape": "sphere", "radius": 0.8})
THREE = [BOX, SPHERE, TRUCK]
B, S, T = 0, 1, 2


def frame3(truth, cands, agnostic=True):
    t = gt(truth)
    return ev.prepare_frame("/uav1", 0, t, det(cands), ev.ground_gates(t["class_id"], THREE),
                            ev.pixel_gates(t, THREE, pixel_gate=5.0), class_agnostic=agnostic)


def test_class_agnostic_matching_lets_any_class_take_a_target():
    truth, cands = [(0, 0, S, 1.0)], [(0.2, 0, B, 0.9)]
    assert ev.match(frame3(truth, cands, agnostic=False)).tolist() == [ev.FALSE_ALARM]
    assert ev.match(frame3(truth, cands)).tolist() == [ev.HIT]
    out, took = ev.assign(frame3(truth, cands))
    assert out.tolist() == [ev.HIT] and took.tolist() == [0]


def test_confusion_matrix_counts_a_hand_made_case():
    # frame 1: a box found as a box, a sphere found as a box (the better score takes it), a
    # truck missed, a duplicate box on the first box, a sphere detection on nothing, a truck
    # detection on a half-hidden truck (don't care)
    f1 = frame3([(0, 0, B, 1.0), (10, 0, S, 1.0), (20, 0, T, 1.0), (30, 0, T, 0.3)],
                [(0.3, 0, B, 0.9), (10.1, 0, B, 0.8), (10, 0.1, S, 0.7), (-0.4, 0, B, 0.6),
                 (-20, -20, S, 0.5), (30.5, 0, T, 0.4)])
    # frame 2: a sphere found as a sphere, a box missed; a truck detection not kept (score 0.1)
    f2 = frame3([(0, 0, S, 1.0), (8, 8, B, 0.9)], [(0, 0.2, S, 0.95), (50, 50, T, 0.1)])
    c = ev.confusion([f1, f2], 3, keep=lambda fr: fr.candidates["score"] >= 0.3)
    assert c.matrix.tolist() == [[1, 0, 0],     # true box: found as box once
                                 [1, 1, 0],     # true sphere: once as box, once as sphere
                                 [0, 0, 0]]
    assert c.missed.tolist() == [1, 0, 1]       # the box of frame 2, the truck of frame 1
    # false alarms by declared class: the second sphere detection of frame 1 (10, 0.1) lost the
    # sphere to the box detection, the duplicate box, the sphere on nothing
    assert c.false_alarms.tolist() == [1, 2, 0]
    assert c.present.tolist() == [2, 2, 1] and c.frames == 2
    assert c.pd_class_correct == pytest.approx(2 / 5) and c.pd_class_agnostic == pytest.approx(3 / 5)
    assert c.fa_per_frame == pytest.approx(1.5)
    # everything kept: the low truck detection on nothing adds a truck false alarm
    assert ev.confusion([f1, f2], 3).false_alarms.tolist() == [1, 2, 1]


def test_confusion_needs_class_agnostic_frames_and_known_classes():
    with pytest.raises(ValueError, match="class-agnostic frames"):
        ev.confusion([frame3([(0, 0, B, 1.0)], [], agnostic=False)], 3)
    with pytest.raises(ValueError, match="class_id 2 is not one of the 2 classes"):
        ev.confusion([frame3([(0, 0, T, 1.0)], [])], 2)


def test_pd_within_a_false_alarm_budget():
    pts = [ev.SweepPoint(0.9, 2, 10, 0, 4, 100.0), ev.SweepPoint(0.7, 5, 10, 1, 4, 100.0),
           ev.SweepPoint(0.5, 8, 10, 4, 4, 100.0), ev.SweepPoint(0.3, 8, 10, 9, 4, 100.0)]
    assert ev.pd_at(pts, 0.0) == pytest.approx(0.2)
    assert ev.pd_at(pts, 0.25) == pytest.approx(0.5)
    assert ev.pd_at(pts, 1.0) == pytest.approx(0.8)
    assert ev.point_at(pts, 0.3).threshold == 0.7
    assert ev.point_at(pts, 5.0).threshold == 0.5        # the same Pd with fewer false alarms
    assert ev.point_at([ev.SweepPoint(0.5, 1, 2, 9, 1, 10.0)], 0.5) is None
