"""The fusion core with hand-made detections: the thesis' chapter 5 case for every method, and
the bookkeeping every method must get right (order, duplicates, missing data, memory)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from test_fusion_helpers import (ALTITUDE, BOX, CAMERA, CLASSES, OBJECTS, SPHERE, SPHERES,
                                 hand_params, make_detections, nearest, pose_at, thesis_ch5_frames)

from atr_ros.core.camera import CameraPose
from atr_ros.core.footprint import FrameView
from atr_ros.core.fusion import (FusionParams, effective_count, hit_llr, make_fuser, miss_llr)
from atr_ros.core.records import DETECTION_DTYPE, FUSED_DTYPE

SEC = 1_000_000_000


def run_ch5(method: str, params: FusionParams | None = None, frames=None):
    """Fuse the four frames one by one; returns (fuser, [fused after frame k])."""
    f = make_fuser(method, params or hand_params(), CLASSES)
    after = []
    for stamp, dets, view in frames or thesis_ch5_frames():
        assert f.add_frame("/uav1", stamp, dets, view) == "queued"
        after.append(f.fused(stamp + SEC))
    return f, after


def declared_at(fused, name, tol=0.5) -> bool:
    x, y, _ = OBJECTS[name]
    dec = fused[fused["declared"] == 1]
    d, _ = nearest(dec, x, y)
    return d <= tol


# --- the thesis' chapter 5 case -------------------------------------------------------------------

@pytest.mark.parametrize("method", ["geometric", "relative"])
def test_thesis_ch5_reproduces_figures_5_1_to_5_4(method):
    f, after = run_ch5(method)
    # Fig. 5.1 / 5.5: the first image alone declares the box (a false alarm); the sphere behind
    # the tree fails the second threshold.
    assert declared_at(after[0], "box_a") and not declared_at(after[0], "sphere_c")
    assert declared_at(after[0], "sphere_b") and declared_at(after[0], "sphere_d")
    # Fig. 5.2 / 5.6: averaged over two images the box still passes, and so does sphere c.
    assert all(declared_at(after[1], n) for n in (*SPHERES, "box_a"))
    # Fig. 5.3 / 5.7: the third image has no candidate on the box: its average fails, it is gone.
    d, _ = nearest(after[2], *OBJECTS["box_a"][:2])
    assert d > 3.0
    assert all(declared_at(after[2], n) for n in SPHERES)
    # Fig. 5.4 / 5.8: the final result: the three spheres, and nothing else (the box's candidate
    # in the fourth image is absorbed by its dropped label, not started anew).
    final = after[3]
    assert len(final) == 3 and final["declared"].all()
    assert all(declared_at(final, n, tol=0.3) for n in SPHERES)
    assert set(final["n_obs"]) == {4} and set(final["n_uavs"]) == {1}
    assert f.counters["dropped"] == 1 and f.counters["suppressed"] == 1
    # the averaged scores: sphere c's is the mean of its four frames' dual scores
    _, i = nearest(final, *OBJECTS["sphere_c"][:2])
    assert final["score"][i] == pytest.approx(np.mean([0.735, 0.88, 0.895, 0.895]), abs=1e-6)


def test_thesis_ch5_relative_labels_in_thesis_order():
    """Labels are given by row (the thesis' x), then column: b, a, c, d top to bottom."""
    f = make_fuser("relative", hand_params(), CLASSES)
    stamp, dets, view = thesis_ch5_frames()[0]
    f.add_frame("/uav1", stamp, dets, view)
    f.flush()
    labs = sorted(f.labels["/uav1"].values(), key=lambda lab: lab.number)
    rows = [lab.fixed for lab in labs]
    assert rows == sorted(rows)
    got = [min(OBJECTS, key=lambda n: math.hypot(OBJECTS[n][0] - lab.xy[0], OBJECTS[n][1] - lab.xy[1]))
           for lab in labs]
    assert got == ["sphere_b", "box_a", "sphere_c", "sphere_d"]


def test_thesis_ch5_relative_needs_no_world_coordinates():
    frames = []
    for stamp, dets, view in thesis_ch5_frames():
        d = dets.copy()
        d["x"] = d["y"] = d["z"] = np.nan
        frames.append((stamp, d, view))
    f, after = run_ch5("relative", frames=frames)
    final = after[3]
    assert len(final) == 3 and final["declared"].all() and np.isnan(final["x"]).all()
    assert f.counters["dropped"] == 1
    # geometric cannot use such candidates: they are counted, not mixed in
    g, after_g = run_ch5("geometric", frames=frames)
    assert len(after_g[3]) == 0 and g.counters["no_world"] == sum(len(d) for _, d, _ in frames)


def test_thesis_ch5_evidence():
    f, after = run_ch5("evidence")
    final = after[3]
    dec = final[final["declared"] == 1]
    assert len(dec) == 3 and all(declared_at(final, n, tol=0.3) for n in SPHERES)
    _, i = nearest(final, *OBJECTS["box_a"][:2])
    assert not final["declared"][i] and final["score"][i] < 0.5
    # the first frame alone declares neither the box nor sphere c
    assert not declared_at(after[0], "box_a") and not declared_at(after[0], "sphere_c")


@pytest.mark.parametrize("method", ["geometric", "relative", "evidence"])
def test_track_ids_stable(method):
    f, after = run_ch5(method)
    ids = {}
    for fused in after:
        for n in SPHERES:
            _, i = nearest(fused, *OBJECTS[n][:2])
            ids.setdefault(n, set()).add(int(fused["track_id"][i]))
    assert all(len(v) == 1 for v in ids.values()) and len({next(iter(v)) for v in ids.values()}) == 3


# --- order, duplicates, late and bad data -----------------------------------------------------------

@pytest.mark.parametrize("method", ["geometric", "relative", "evidence"])
def test_out_of_order_within_window_equals_in_order(method):
    frames = thesis_ch5_frames()
    p = hand_params(reorder_window=5.0)
    a = make_fuser(method, p, CLASSES)
    for s, d, v in frames:
        a.add_frame("/uav1", s, d, v)
    a.flush()
    b = make_fuser(method, p, CLASSES)
    for k in (2, 0, 3, 1):
        s, d, v = frames[k]
        b.add_frame("/uav1", s, d, v)
    b.flush()
    ra, rb = a.fused(), b.fused()
    assert ra["declared"].sum() == 3 and ra.tobytes() == rb.tobytes()
    assert b.counters["late"] == 0


def test_late_frames_fused_out_of_order_unless_older_than_their_uavs_last():
    f = make_fuser("evidence", hand_params(reorder_window=0.3), CLASSES)
    frames = thesis_ch5_frames()
    for s, d, v in frames[1:]:
        assert f.add_frame("/uav1", s, d, v) == "queued"
    f.fused()                                     # fuses up to newest - 0.3 s: frames 2 and 3
    assert f.counters["frames"] == 2 and f.pending == 1
    s, d, v = frames[0]
    assert f.add_frame("/uav1", s, d, v) == "dropped"          # older than /uav1's own last fused frame
    assert f.counters["dropped_late"] == 1 and f.sources["/uav1"].dropped_late == 1
    assert f.add_frame("/uav2", s, d, v) == "late"             # past the window, but news for /uav2: fused now
    assert f.counters["late"] == 1 and f.counters["frames"] == 3 and f.sources["/uav2"].frames == 1
    f.flush()
    out = f.fused()
    assert f.counters["frames"] == 4
    _, i = nearest(out, *OBJECTS["sphere_b"][:2])
    assert out["n_uavs"][i] == 2 and out["n_obs"][i] == 4


@pytest.mark.parametrize("method", ["geometric", "relative", "evidence"])
def test_duplicate_frames_ignored(method):
    f = make_fuser(method, hand_params(), CLASSES)
    s, d, v = thesis_ch5_frames()[0]
    assert f.add_frame("/uav1", s, d, v) == "queued"
    assert f.add_frame("/uav1", s, d, v) == "duplicate"           # still queued
    assert f.add_frame("/uav2", s, d, v) == "queued"              # another UAV, same stamp: not a duplicate
    f.flush()
    assert f.add_frame("/uav1", s, d, v) == "duplicate"           # already fused
    out = f.fused()
    assert f.counters["duplicates"] == 2 and f.counters["frames"] == 2
    if method != "relative":
        assert set(out["n_obs"]) == {2} and set(out["n_uavs"]) == {2}


def test_nan_scores_dropped_and_counted():
    f = make_fuser("evidence", hand_params(), CLASSES)
    s, d, v = thesis_ch5_frames()[0]
    d = d.copy()
    d["score"][0] = np.nan
    d["z2"][1] = np.inf
    f.add_frame("/uav1", s, d, v)
    f.flush()
    assert f.counters["invalid"] == 2 and f.stats()["tracks"] == 2


def test_wrong_layout_refused():
    f = make_fuser("evidence", hand_params())
    with pytest.raises(ValueError, match="lack field"):
        f.add_frame("/uav1", 0, np.zeros(3, [("x", "<f4"), ("y", "<f4")]))
    with pytest.raises(ValueError, match="structured"):
        f.add_frame("/uav1", 0, np.zeros((3, 4)))
    with pytest.raises(ValueError, match="source"):
        f.add_frame("", 0, np.zeros(0, DETECTION_DTYPE))


def test_no_view_gives_no_negative_evidence():
    """Without a field of view, a missing candidate is not evidence: the box keeps its score."""
    frames = thesis_ch5_frames()
    with_view = make_fuser("evidence", hand_params(), CLASSES)
    without = make_fuser("evidence", hand_params(), CLASSES)
    for s, d, v in frames[:3]:
        with_view.add_frame("/uav1", s, d, v)
        without.add_frame("/uav1", s, d, None)
    a, b = with_view.fused(frames[2][0] + SEC), without.fused(frames[2][0] + SEC)
    _, ia = nearest(a, *OBJECTS["box_a"][:2])
    _, ib = nearest(b, *OBJECTS["box_a"][:2])
    assert a["score"][ia] < b["score"][ib]
    assert without.counters["no_view"] == 3 and with_view.counters["no_view"] == 0
    # and the relative method without views cannot tell a failed label from one that left
    r = make_fuser("relative", hand_params(), CLASSES)
    for s, d, v in frames[:3]:
        r.add_frame("/uav1", s, d, None)
    out = r.fused(frames[2][0] + SEC)
    assert nearest(out, *OBJECTS["box_a"][:2])[0] < 0.5


# --- swarm evidence ---------------------------------------------------------------------------------

def test_effective_count_and_llr_mapping():
    assert effective_count(1, 0.3) == 1.0
    assert effective_count(4, 0.0) == 4.0
    assert effective_count(4, 1.0) == 1.0
    assert effective_count(3, 0.3) == pytest.approx(3 / 1.6)
    assert hit_llr(0.9, 0.8, 20.0, 4.0) == pytest.approx(2.0)
    assert hit_llr(0.1, 0.8, 20.0, 4.0) == -4.0
    assert hit_llr(0.1, 0.8, 20.0, 4.0, floor=miss_llr(0.7, 4.0)) == pytest.approx(math.log(0.3))
    assert miss_llr(0.7, 4.0) == pytest.approx(math.log(0.3))
    assert miss_llr(0.999, 4.0) == -4.0


def test_frames_of_different_uavs_count_more_than_one_uavs_repeats():
    p = hand_params()
    rng = np.random.default_rng(1)
    item = [(5.0, 5.0, SPHERE, 0.86, 0.84)]              # dual score 0.85 -> LLR 1.0
    view = FrameView(CAMERA, CameraPose.looking_down((5.0, 5.0, ALTITUDE)), 0.0, 500.0)
    one, three = make_fuser("evidence", p, CLASSES), make_fuser("evidence", p, CLASSES)
    for k in range(3):
        one.add_frame("/uav1", k * SEC, make_detections(item, view.pose, rng), view)
        three.add_frame(f"/uav{k + 1}", k * SEC, make_detections(item, view.pose, rng), view)
    a, b = one.fused(3 * SEC), three.fused(3 * SEC)
    llr = hit_llr(0.85, p.evidence_score_offset, p.evidence_score_slope, p.evidence_max_llr)
    La, Lb = (math.log(r / (1 - r)) for r in (float(a["score"][0]), float(b["score"][0])))
    assert La == pytest.approx(effective_count(3, p.evidence_source_correlation) * llr, rel=1e-4)
    assert Lb == pytest.approx(3 * llr, rel=1e-4)
    assert La < p.evidence_confirm_log_odds <= Lb             # one UAV thrice: 2.0; three UAVs: 3.0
    assert not a["declared"][0] and b["declared"][0]
    assert (a["n_uavs"][0], b["n_uavs"][0]) == (1, 3)


def test_clutter_seen_by_one_uav_is_outvoted_by_others_that_looked():
    """One UAV keeps seeing a target-like tree; two others look at the same place and see nothing."""
    p = hand_params()
    rng = np.random.default_rng(2)
    item = [(0.0, 0.0, SPHERE, 0.95, 0.90)]
    views = [FrameView(CAMERA, CameraPose.looking_down((x, 0.0, ALTITUDE)), 0.0, 500.0) for x in (0.0, 3.0, -3.0)]
    single, swarm = make_fuser("evidence", p, CLASSES), make_fuser("evidence", p, CLASSES)
    for k in range(4):
        d = make_detections(item, views[0].pose, rng)
        single.add_frame("/uav1", k * SEC, d, views[0])
        swarm.add_frame("/uav1", k * SEC, d, views[0])
        swarm.add_frame("/uav2", k * SEC + 1000, np.zeros(0, DETECTION_DTYPE), views[1])
        swarm.add_frame("/uav3", k * SEC + 2000, np.zeros(0, DETECTION_DTYPE), views[2])
    assert single.fused(5 * SEC)["declared"].all()
    out = swarm.fused(5 * SEC)
    assert len(out) == 0 or not out["declared"].any()


# --- geometry: gates, views ----------------------------------------------------------------------------

def test_position_covariance_grows_with_range_and_lower_depression():
    nadir = FrameView(CAMERA, CameraPose.looking_down((0.0, 0.0, 100.0)), 0.0)
    c = nadir.position_covariance(np.array([[0.0, 0.0]]), angle_sigma=0.01, floor_sigma=0.0)[0]
    assert np.allclose(c, np.eye(2) * 1.0, atol=1e-9)              # r * sigma = 100 * 0.01 = 1 m
    # 30 degree depression: a point on the optical axis, 200 m slant range, seen from the south
    oblique = FrameView(CAMERA, CameraPose.looking_down((0.0, 0.0, 100.0), 30.0, 0.0), 0.0)
    p = np.array([[0.0, 100.0 / math.tan(math.radians(30.0))]])
    c = oblique.position_covariance(p, angle_sigma=0.01, floor_sigma=0.0)[0]
    assert math.sqrt(c[0, 0]) == pytest.approx(2.0, rel=1e-6)     # across: r sigma = 2 m
    assert math.sqrt(c[1, 1]) == pytest.approx(4.0, rel=1e-6)     # along: r sigma / sin 30 = 4 m
    assert abs(c[0, 1]) < 1e-9
    c = oblique.position_covariance(p, angle_sigma=0.0, floor_sigma=0.5)[0]
    assert np.allclose(c, np.eye(2) * 0.25)


def test_frame_view_contains_matches_its_footprint_polygon():
    from matplotlib.path import Path
    view = FrameView(CAMERA, CameraPose.looking_down((0.0, 0.0, 40.0)), 0.0, 500.0)
    poly = view.polygon()
    assert poly.min(axis=0) == pytest.approx([-20.0, -15.0], abs=1e-6)
    assert poly.max(axis=0) == pytest.approx([20.0, 15.0], abs=1e-6)
    pts = np.random.default_rng(3).uniform(-25, 25, (2000, 2))
    inside = Path(poly).contains_points(pts)
    assert (view.contains(pts) == inside).mean() > 0.995
    # range limit and margin
    short = FrameView(CAMERA, view.pose, 0.0, 45.0)
    assert view.contains(np.array([[19.0, 14.0]]))[0] and not short.contains(np.array([[19.0, 14.0]]))[0]
    assert not view.contains(np.array([[19.5, 0.0]]), margin_px=10.0)[0]
    # an oblique view's polygon is cut at the range limit
    far = FrameView(CAMERA, CameraPose.looking_down((0.0, 0.0, 40.0), 10.0, 0.0), 0.0, 300.0)
    assert np.hypot(*far.polygon().T).max() <= math.sqrt(300.0 ** 2 - 40.0 ** 2) + 1e-6


def test_association_keeps_close_targets_apart():
    p = hand_params()
    rng = np.random.default_rng(4)
    truth = [(0.0, 0.0), (2.5, 0.0), (0.0, 2.5)]
    f = make_fuser("evidence", p, CLASSES)
    for k in range(6):
        pose = CameraPose.looking_down((k * 2.0, 0.0, ALTITUDE))
        items = [(x, y, SPHERE, 0.93, 0.9) for x, y in truth]
        f.add_frame("/uav1", k * SEC, make_detections(items, pose, rng, pos_sigma=0.2),
                    FrameView(CAMERA, pose, 0.0, 500.0))
    out = f.fused(7 * SEC)
    assert len(out) == 3 and set(out["n_obs"]) == {6}
    for x, y in truth:
        assert nearest(out, x, y)[0] < 0.2


def test_overlapping_classes_publish_the_stronger_only():
    rng = np.random.default_rng(5)
    pose = pose_at(1)
    view = FrameView(CAMERA, pose, 0.0, 500.0)
    items = [(15.0, 0.0, BOX, 0.95, 0.9), (15.3, 0.1, SPHERE, 0.85, 0.8)]
    on = make_fuser("evidence", hand_params(), CLASSES)
    off = make_fuser("evidence", hand_params(suppress_overlaps=False), CLASSES)
    d = make_detections(items, pose, rng)
    for f in (on, off):
        f.add_frame("/uav1", SEC, d, view)
    assert len(off.fused(2 * SEC)) == 2
    out = on.fused(2 * SEC)
    assert len(out) == 1 and out["class_id"][0] == BOX


def test_publish_tentative_false_publishes_declared_only():
    f, after = run_ch5("evidence", hand_params(publish_tentative=False))
    assert after[3]["declared"].all() and len(after[3]) == 3
    assert len(after[0]) == sum(after[0]["declared"])


# --- memory -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("method", ["geometric", "relative", "evidence"])
def test_memory_bounded_by_cap_and_age(method):
    p = hand_params(max_tracks=50, max_age=5.0)
    f = make_fuser(method, p, CLASSES)
    rng = np.random.default_rng(6)
    for k in range(100):          # a flood of clutter: 20 fresh candidates per frame
        items = [(x, y, SPHERE, 0.92, 0.9) for x, y in rng.uniform(-500, 500, (20, 2))]
        d = make_detections(items, None, rng)
        d["u"], d["v"] = rng.uniform(0, 320, 20), rng.uniform(0, 240, 20)
        f.add_frame("/uav1", k * SEC // 10, d, None)
    f.flush()
    assert f.stats()["tracks"] + f.stats().get("dropped_kept", 0) <= 50
    assert f.counters["pruned_cap"] >= 1000
    out = f.fused(10 * SEC + 6 * SEC)         # 6 s after the last frame: everything is older than max_age
    assert len(out) == 0 and f.stats()["tracks"] == 0 and f.counters["pruned_age"] > 0
    assert f.pending == 0


def test_unknown_method_and_params_refused():
    with pytest.raises(ValueError, match="unknown fusion method"):
        make_fuser("bayes")
    with pytest.raises(ValueError, match=r"evidence.p_detect must be in \[0, 0.999\], got 1.5"):
        FusionParams.from_ros({"evidence.p_detect": 1.5})
    with pytest.raises(ValueError, match="drop_log_odds"):
        FusionParams.from_ros({"evidence.drop_log_odds": 3.0})
    with pytest.raises(ValueError, match=r"unknown parameter\(s\): evidence.pdetect"):
        FusionParams.from_ros({"evidence.pdetect": 0.5})
    with pytest.raises(ValueError, match="method must be one of"):
        hand_params(method="kalman")
    with pytest.raises(ValueError, match="publish_rate must be a number, got NaN"):
        hand_params(publish_rate=float("nan"))
    with pytest.raises(ValueError, match="publish_rate must be a finite number, got inf"):
        hand_params(publish_rate=float("inf"))
    f = make_fuser("evidence", hand_params())
    with pytest.raises(ValueError, match="method cannot change"):
        f.set_params(hand_params(method="geometric"))


def test_fused_records_layout():
    f, after = run_ch5("geometric")
    assert after[3].dtype == FUSED_DTYPE and FUSED_DTYPE.itemsize == 33


def test_score_calibration_recovers_a_known_logistic_model():
    from atr_ros.core.fusion.calibrate import fit_score_llr
    rng = np.random.default_rng(7)
    s = rng.uniform(0.7, 1.0, 20000)
    p = 1.0 / (1.0 + np.exp(-25.0 * (s - 0.84)))
    y = rng.uniform(size=s.size) < p
    s0, slope = fit_score_llr(s, y)
    assert s0 == pytest.approx(0.84, abs=0.005) and slope == pytest.approx(25.0, rel=0.1)
    with pytest.raises(ValueError, match="both"):
        fit_score_llr(s, np.ones(s.size))
    with pytest.raises(ValueError, match="not more often"):
        fit_score_llr(s, ~y)


def test_fit_pair_llr_recovers_a_known_calibration():
    from atr_ros.core.fusion.calibrate import fit_pair_llr
    rng = np.random.default_rng(3)
    z1, z2 = rng.uniform(0.4, 1.0, 20000), rng.uniform(0.5, 1.0, 20000)
    w, s0, slope = 0.25, 0.85, 30.0
    p = 1.0 / (1.0 + np.exp(-slope * (w * z1 + (1 - w) * z2 - s0)))
    y = rng.uniform(size=z1.size) < p
    fw, fs0, fslope = fit_pair_llr(z1, z2, y)
    assert abs(fw - w) < 0.03 and abs(fs0 - s0) < 0.01 and abs(fslope - slope) < 3.0
    with pytest.raises(ValueError, match="both"):
        fit_pair_llr(z1, z2, np.ones(z1.size))
    with pytest.raises(ValueError, match="finite"):
        fit_pair_llr([np.nan, 0.5], [0.5, 0.5], [0, 1])
