"""DetectorPipeline: range bands + template bank + detect + geo-registration, on frames rendered
through the real camera from the target models."""
from __future__ import annotations

import math

import numpy as np
import pytest

from atr_ros.core.bands import NoGroundInView
from atr_ros.core.camera import CameraPose, PinholeCamera, euler_to_matrix, project_world
from atr_ros.core import search
from atr_ros.core.models import build_model, load_targets
from atr_ros.core.pipeline import DetectorParams, DetectorPipeline, dedupe_across_tiles
from atr_ros.core.records import DETECTION_DTYPE
from atr_ros.core.templates import view_geometry
from atr_ros.core.types import CANDIDATE_DTYPE
from atr_ros.paths import config_path

from test_detector_support import match, synthetic_frame

CAM = PinholeCamera.from_fov(480, 360, 60.0)


@pytest.fixture(scope="module")
def models():
    return load_targets(config_path("targets.yaml"))        # box, sphere, truck, tank, tractor


def gate(models, cid):
    return models[cid].longer_side / 2 + 1.0


def test_nadir_frame_finds_every_class_at_its_world_position(models):
    pose = CameraPose.looking_down([10.0, 20.0, 60.0], 90.0, heading_deg=30.0)
    truth = [(0, 6.0, 27.0, 0.3), (1, 15.0, 24.0, 0.0), (2, 3.0, 13.0, 1.2), (3, 20.0, 14.0, 2.5), (4, 10.0, 31.0, -0.7)]
    gray = synthetic_frame(models, CAM, pose, truth, seed=3)
    pipe = DetectorPipeline(models, DetectorParams())
    dets = pipe.process(gray, CAM, pose)
    assert dets.dtype == DETECTION_DTYPE
    assert pipe.last_report.bands == 1            # nadir: one depth, one range band
    declared = dets[dets["declared"] == 1]
    assert len(declared) == len(truth)
    for cid, x, y, yaw in truth:
        d = declared[declared["class_id"] == cid]
        assert len(d) == 1, models[cid].name
        assert math.hypot(d["x"][0] - x, d["y"][0] - y) < 0.5, models[cid].name   # ~3 px
        assert d["z"][0] == pytest.approx(0.0, abs=1e-4)
        sym = models[cid].symmetry
        if sym > 0:       # azimuth within one bank step of the truth, modulo the symmetry
            err = (float(d["azimuth"][0]) - yaw + sym / 2) % sym - sym / 2
            assert abs(err) <= math.radians(10) + 1e-6, models[cid].name
        # u, v is the pixel of the world point
        uv, _, _ = project_world(CAM, pose, np.array([[d["x"][0], d["y"][0], 0.0]]))
        assert uv[0] == pytest.approx([d["u"][0], d["v"][0]], abs=1e-3)
    assert np.all(np.diff(dets["score"]) <= 0)               # best first


def test_oblique_frame_uses_range_bands_and_finds_near_and_far_targets(models):
    pose = CameraPose.looking_down([0.0, 0.0, 40.0], 45.0)     # looking north
    truth = [(0, -2.0, 26.0, 0.2), (0, 4.0, 45.0, 0.5), (2, -6.0, 62.0, 0.9), (1, 6.0, 33.0, 0.0)]
    gray = synthetic_frame(models, CAM, pose, truth, seed=4)
    pipe = DetectorPipeline(models, DetectorParams())
    dets = pipe.process(gray, CAM, pose)
    assert pipe.last_report.bands >= 4
    found, false = match(dets, [(c, x, y) for c, x, y, _ in truth], 1.0)
    assert (found, false) == (len(truth), 0)
    # one view for the whole image (the image centre's) misses the scale of the far and near rows
    single = DetectorPipeline(models, DetectorParams(band_tolerance=2.0, view_tolerance_deg=180.0))
    single_dets = single.process(gray, CAM, pose)
    assert single.last_report.bands == 1 and len(single.last_report.tiles) == 1
    assert match(single_dets, [(c, x, y) for c, x, y, _ in truth], 1.0)[0] < len(truth)


def test_worker_threads_change_nothing_but_who_does_the_work(models):
    """The classes searched side by side (threads 3) give byte for byte what one thread gives,
    bright and dark structure, range bands and all; the stages still account for the frame."""
    from atr_ros.core.pipeline import STAGES
    models = models[:3]                                          # box, sphere, truck
    pose = CameraPose.looking_down([0.0, 0.0, 40.0], 50.0)
    truth = [(0, -2.0, 30.0, 0.2), (2, 5.0, 42.0, 0.5), (1, 6.0, 33.0, 0.0)]
    gray = synthetic_frame(models, CAM, pose, truth, seed=6)
    gray[40:200, 300:330] = 1.0 - gray[40:200, 300:330]          # a light strip: dark structure too
    one = DetectorPipeline(models, DetectorParams(threads=1))
    many = DetectorPipeline(models, DetectorParams(threads=3))
    assert one.workers == 1 and many.workers == 3
    a, b = one.process(gray, CAM, pose), many.process(gray, CAM, pose)
    assert a.tobytes() == b.tobytes() and a["declared"].sum() >= 2
    stages = many.last_report.stage_s
    assert list(stages) == list(STAGES) and stages["first_stage"] > 0 and stages["second_metric"] > 0
    many.close()
    assert many.process(gray, CAM, pose).tobytes() == a.tobytes()   # closed: on the calling thread


@pytest.mark.parametrize("axis", ["row", "col"])
def test_target_on_a_tile_boundary_is_reported_once(models, axis):
    from atr_ros.core.bands import search_tiles
    from atr_ros.core.camera import ground_points
    pose = CameraPose.looking_down([0.0, 0.0, 40.0], 45.0)
    params = DetectorParams()
    tiles = search_tiles(CAM, pose, params.ground_height, params.max_range, params.band_tolerance,
                         params.view_tolerance_deg, params.min_band_rows, params.min_tile_px)
    t = min(tiles, key=lambda t: abs(t.pixel[0] - CAM.cx) + abs(t.pixel[1] - CAM.cy))   # a central tile
    u, v = (t.pixel[0], t.row1 - 0.5) if axis == "row" else (t.col1 - 0.5, t.pixel[1])
    g, _ = ground_points(CAM, pose, np.array([[u, v]]))
    truth = [(0, float(g[0, 0]), float(g[0, 1]), 0.0)]
    gray = synthetic_frame([models[0]], CAM, pose, truth, seed=5)
    pipe = DetectorPipeline([models[0]], params)
    dets = pipe.process(gray, CAM, pose)
    near = dets[np.hypot(dets["x"] - g[0, 0], dets["y"] - g[0, 1]) < 2.0]
    assert len(near) == 1 and near["declared"][0] == 1
    # the correlation baselines share the tile loop: one peak there too, and the best of all
    from atr_ros.baselines.correlation import CorrelationBaseline
    for method in ("single", "matchtemplate"):
        found = CorrelationBaseline(pipe, method).process(gray, CAM, pose)
        near = found[np.hypot(found["x"] - g[0, 0], found["y"] - g[0, 1]) < 2.0]
        assert len(near) == 1 and near["score"][0] == found["score"].max(), method


def test_tiles_fit_the_perspective_at_the_image_edge(models):
    # nadir, wide lens: at the image corner a 1 m box shows its side; the corner tile's
    # templates show it too, one view for the whole image does not
    cam = PinholeCamera.from_fov(320, 240, 70.0)
    pose = CameraPose.looking_down([0.0, 0.0, 25.0], 90.0)
    from atr_ros.core.camera import ground_points
    g, _ = ground_points(cam, pose, np.array([[300.0, 20.0]]))
    truth = [(0, float(g[0, 0]), float(g[0, 1]), 0.3)]
    gray = synthetic_frame([models[0]], cam, pose, truth, seed=9)
    tiled = DetectorPipeline([models[0]], DetectorParams())
    single = DetectorPipeline([models[0]], DetectorParams(view_tolerance_deg=180.0))
    d_tiled = tiled.process(gray, cam, pose)
    d_single = single.process(gray, cam, pose)
    assert len(tiled.last_report.tiles) > 1 and len(single.last_report.tiles) == 1
    best = lambda d: d[np.hypot(d["x"] - g[0, 0], d["y"] - g[0, 1]) < 2.0]
    bt, bs = best(d_tiled), best(d_single)
    assert len(bt) == 1 and bt["declared"][0] == 1
    assert len(bs) == 0 or bt["score"][0] > bs["score"][0] + 0.05


def test_templates_are_reused_while_the_view_does_not_change(models):
    pose = CameraPose.looking_down([0.0, 0.0, 50.0], 60.0)
    pipe = DetectorPipeline(models[:2], DetectorParams())
    gray = synthetic_frame(models[:2], CAM, pose, [(0, 1.0, 30.0, 0.1)], seed=6)
    pipe.process(gray, CAM, pose)
    misses = pipe.bank.stats.misses
    assert misses == len(pipe.last_report.tiles)        # one view per tile
    # the UAV flies on at the same height and attitude: the same view keys, no new renders
    moved = CameraPose(pose.R, pose.t + np.array([3.0, 7.0, 0.0]))
    pipe.process(gray, CAM, moved)
    assert pipe.bank.stats.misses == misses
    # climbing 20% changes every band's range: new templates
    higher = CameraPose(pose.R, pose.t * np.array([1, 1, 1.2]))
    pipe.process(gray, CAM, higher)
    assert pipe.bank.stats.misses > misses


def test_a_view_prepared_before_its_image_renders_nothing_then_and_changes_nothing(models):
    """prepare_view does a frame's template work from the pose alone; the image then costs no
    render and gets byte for byte what an unprepared pipeline finds."""
    pose = CameraPose.looking_down([0.0, 0.0, 40.0], 45.0)
    truth = [(0, -2.0, 26.0, 0.2), (2, -6.0, 62.0, 0.9), (1, 6.0, 33.0, 0.0)]
    gray = synthetic_frame(models, CAM, pose, truth, seed=4)
    cold = DetectorPipeline(models, DetectorParams())
    expected = cold.process(gray, CAM, pose)
    warm = DetectorPipeline(models, DetectorParams())
    assert warm.prepare_view(CAM, pose) is True
    assert warm.last_report is None                      # no frame was processed
    renders = warm.bank.stats.misses
    assert renders == cold.bank.stats.misses             # every tile's view
    assert warm.prepare_view(CAM, pose) is False         # held: nothing to do
    moved = CameraPose(pose.R, pose.t + np.array([0.5, 1.0, 0.0]))
    assert warm.prepare_view(CAM, moved) is False        # close enough to keep
    got = warm.process(gray, CAM, pose)
    assert warm.bank.stats.misses == renders
    assert got.tobytes() == expected.tobytes()
    assert warm.prepare_view(CAM, CameraPose(pose.R, pose.t * np.array([1, 1, 1.5]))) is True   # climbed
    with pytest.raises(ValueError, match="nominal_altitude"):
        warm.prepare_view(CAM, None)


def test_a_vehicle_that_looks_alike_half_a_turn_round_shares_its_proxies_between_both(models):
    """The contrast search's azimuth runs: every azimuth in one run, each run's silhouettes keeping
    PROXY_OVERLAP of the largest in their intersection; a class without yaw symmetry whose
    silhouettes half a turn apart nearly coincide (the truck) has each azimuth with that partner
    and fewer runs, the others the contiguous runs alone."""
    from atr_ros.core import contrast_search as cs
    from atr_ros.core.templates import TemplateBank
    pose = CameraPose.looking_down([0.0, 0.0, 40.0], 55.0)
    classes = TemplateBank(models).for_view(CAM, pose, np.array([0.0, 40.0 / math.tan(math.radians(55.0)), 0.0]))
    paired = []
    for ct in classes:
        prep = search.prepare(ct, 0.2)
        runs, contiguous = cs.azimuth_runs(prep), cs._azimuth_runs(prep.layout.full, prep.count)
        assert sorted(a for run in runs for a in run) == list(range(prep.count)), ct.class_id
        inside = prep.layout.full.matrix > 0
        for run in runs:
            kept = inside[:, run].all(axis=1).sum()
            assert kept >= cs.PROXY_OVERLAP * prep.layout.full.inside[run].max() - 1e-9
        if runs != [list(r) for r in contiguous]:
            half = prep.count // 2
            assert cs._half_turn(prep.azimuths) and len(runs) < len(contiguous)
            assert all((a + half) % prep.count in run for run in runs for a in run)
            paired.append(models[ct.class_id].name)
    assert paired == ["truck"]


def test_noisy_poses_keep_their_templates(models):
    # pose noise (0.3 deg, 0.3 m) flips views across the bank's 1-degree / 2 % bins; the tiling
    # and the tiles' templates are held while the view stays close, so nothing is rendered again
    rng = np.random.default_rng(11)
    base = CameraPose.looking_down([0.0, 0.0, 40.0], 50.0)
    truth = [(0, 2.0, 30.0, 0.3), (1, -5.0, 40.0, 0.0)]
    pipe = DetectorPipeline(models[:2], DetectorParams())
    for k in range(5):
        noise = euler_to_matrix(*np.radians(rng.normal(0, 0.3, 3)))
        pose = CameraPose(base.R @ noise, base.t + np.array([1.5 * k, 0.0, 0.0]) + rng.normal(0, 0.3, 3))
        truth_k = [(c, x, y, yaw) for c, x, y, yaw in truth]
        gray = synthetic_frame(models[:2], CAM, pose, truth_k, seed=20 + k)
        dets = pipe.process(gray, CAM, pose)
        assert match(dets, [(c, x, y) for c, x, y, _ in truth_k], 1.0) == (2, 0), k
        if k == 0:
            misses = pipe.bank.stats.misses
    assert pipe.bank.stats.misses == misses
    assert pipe.held_views == 4 * len(pipe.last_report.tiles)


def test_held_views_prepare_their_classes_once_and_turn_only_the_azimuths(models):
    # the search's prepared classes of a held view are made once; a yawed pose relabels their
    # azimuths exactly as preparing the relabelled templates would
    pose = CameraPose.looking_down([0.0, 0.0, 40.0], 60.0)
    pipe = DetectorPipeline(models[:2], DetectorParams())
    params = pipe.params
    gray = synthetic_frame(models[:2], CAM, pose, [(0, 1.0, 25.0, 0.2)], seed=5)
    pipe.process(gray, CAM, pose)
    tile = pipe.last_report.tiles[0]
    sight = view_geometry(CAM, pose, tile.ground_point)
    first = pipe._tile_prepared(CAM, pose, tile, sight, params, params.template_margin)
    assert all(a is b for a, b in zip(first, pipe._tile_prepared(CAM, pose, tile, sight, params,
                                                                  params.template_margin)))
    yawed = CameraPose(pose.R @ euler_to_matrix(0.0, 0.0, math.radians(0.4)), pose.t)
    sight = view_geometry(CAM, yawed, tile.ground_point)
    turned = pipe._tile_prepared(CAM, yawed, tile, sight, params, params.template_margin)
    fresh = [search.prepare(c, params.template_margin) for c in
             pipe._tile_classes(CAM, yawed, tile, sight, pipe.class_thresholds(), params)]
    assert pipe.bank.stats.misses == len(pipe.last_report.tiles)        # the view was held
    changed = False
    for p, q, base in zip(turned, fresh, first):
        assert p.layout is q.layout is base.layout
        np.testing.assert_array_equal(p.azimuths, q.azimuths)
        np.testing.assert_array_equal(p.offsets, q.offsets)
        changed |= not np.array_equal(p.azimuths, base.azimuths)
    assert changed


def test_a_view_held_while_the_pose_turns_keeps_its_search_caches_bounded(models):
    # in flight the azimuth labels of a held view turn a little every frame, and with them the
    # template subsets the vehicle's azimuth runs pick in the other tiles: the caches those keys
    # fill on the class layouts stay within their bounds instead of growing frame after frame
    from atr_ros.core import contrast_search as cs
    pose = CameraPose.looking_down([0.0, 0.0, 40.0], 55.0)
    gray = synthetic_frame(models[2:3], CAM, pose, [(0, 1.0, 28.0, 0.4)], seed=7)
    pipe = DetectorPipeline(models[2:3], DetectorParams())

    def caches():
        layouts = {id(p.layout): p.layout for view in pipe._tile_views.values()
                   for prepared in view.prepared.values() for p in prepared if p is not None}
        return [layout.derived for layout in layouts.values()]

    sizes = []
    for k in range(40):
        yawed = CameraPose(pose.R @ euler_to_matrix(0.0, 0.0, math.radians(0.02 * k)), pose.t)
        pipe.process(gray, CAM, yawed)
        sizes.append(sum(len(d) for d in caches()))
    assert pipe.bank.stats.misses == len(pipe.last_report.tiles)        # every view was held
    assert len(pipe.last_report.tiles) > 1 and sizes[-1] == sizes[10]   # no new keys at the top level
    bounds = {"runs": cs.TEMPLATE_RUNS_KEPT, "band_tables": cs.BAND_TABLES_KEPT,
              "run_templates": cs.RUN_TEMPLATES_KEPT}
    for derived in caches():
        for name, kept in bounds.items():
            assert len(derived.get(name, {})) <= kept, name


def test_a_climbing_view_s_layouts_go_with_the_views_the_bank_lets_go(models):
    # a climbing UAV sees new range bands: new views rendered, old ones let go. What the search
    # made of the old views (class layouts and their caches, tens of MiB a view) goes with them
    # as soon as the bank and the held views drop them, without waiting for the garbage
    # collector (which counts objects, not the arrays' bytes), and never past view_cache_size
    import gc
    from atr_ros.core.search import ClassLayout
    pose0 = CameraPose.looking_down([0.0, 0.0, 30.0], 60.0)
    gray = synthetic_frame(models[:2], CAM, pose0, [(0, 1.0, 20.0, 0.4), (1, -2.0, 16.0, 0.0)], seed=7)
    pipe = DetectorPipeline(models[:2], DetectorParams(view_cache_size=4))
    live = []
    gc.collect()
    enabled = gc.isenabled()
    gc.disable()
    try:
        for k in range(12):
            pipe.process(gray, CAM, CameraPose(pose0.R, pose0.t * np.array([1.0, 1.0, 1.05 ** k])))
            live.append(sum(isinstance(o, ClassLayout) for o in gc.get_objects()))
    finally:
        if enabled:
            gc.enable()
    assert pipe.bank.stats.misses > 8                     # the views were rendered anew
    assert len(pipe.bank._cache) <= 4 and len(pipe._tile_views) <= 4
    assert max(live) <= 2 * 4 * len(models[:2])           # the bank's and the held views' only
    assert live[-1] <= live[5]


def test_a_view_s_layouts_keep_its_templates_once(models):
    # a detector holds up to view_cache_size views, each its classes' layouts: the layout keeps a
    # 0/1 cell per template in a byte, not a float copy; the tops are the templates' own bool
    # arrays, the runs along rows int32 offsets and the shaded models' pixel-by-pixel regressors a
    # view of their rows
    from atr_ros.core.contrast import ShadedModel
    pose = CameraPose.looking_down([0.0, 0.0, 30.0], 60.0)
    gray = synthetic_frame(models, CAM, pose, [(0, 1.0, 20.0, 0.4), (1, -2.0, 16.0, 0.0), (2, 3.0, 12.0, 0.8)], seed=7)
    pipe = DetectorPipeline(models, DetectorParams())
    pipe.process(gray, CAM, pose)
    tops = shaded = 0
    for canonicals in pipe.bank._cache.values():
        for canon in canonicals:
            for layout in canon.layouts.values():
                full = layout.full
                assert full.matrix.dtype == np.bool_
                assert full.matrix.sum() == sum(int((t.mask > 0).sum()) for t in canon.templates)
                for a, t in enumerate(canon.templates):
                    if full.top_inside[a] > 0:
                        assert full.tops[a] is t.top and t.top.dtype == np.bool_
                        tops += 1
                for runs in filter(None, full.runs):
                    assert all(v.dtype == np.int32 for v in runs[:3])
                for item in layout.derived.values():
                    if isinstance(item, ShadedModel):
                        assert np.shares_memory(item.by_pixel, item.A)
                        shaded += 1
    assert tops and shaded


def test_thresholds_and_weight_change_at_run_time(models):
    pose = CameraPose.looking_down([0.0, 0.0, 40.0], 90.0)
    truth = [(0, 2.0, 1.0, 0.2), (1, -3.0, -2.0, 0.0)]
    gray = synthetic_frame(models[:2], CAM, pose, truth, seed=7)
    pipe = DetectorPipeline(models[:2], DetectorParams())
    base = pipe.process(gray, CAM, pose)
    assert match(base, [(c, x, y) for c, x, y, _ in truth], 1.0) == (2, 0)
    pipe.update(thresholds={"box": (0.999, 0.7)})
    strict = pipe.process(gray, CAM, pose)
    assert not strict[(strict["class_id"] == 0) & (strict["declared"] == 1)].size
    assert strict[(strict["class_id"] == 1)]["declared"].sum() == 1
    pipe.update(a=0.1)
    d = pipe.process(gray, CAM, pose)
    assert d["score"] == pytest.approx(0.1 * d["z1"] + 0.9 * d["z2"], abs=1e-6)
    with pytest.raises(ValueError, match="a must be"):
        pipe.update(a=1.5)
    with pytest.raises(ValueError, match="unknown classes"):
        pipe.update(thresholds={"zeppelin": (0.5, 0.5)})
    with pytest.raises(ValueError, match="cannot change"):
        pipe.update(azimuth_step_deg=5.0)
    assert pipe.params.a == 0.1 and pipe.params.thresholds["box"] == (0.999, 0.7)


def test_thresholds_precedence_override_file_default(models):
    box_nofile = build_model({"name": "plain", "shape": "box", "size": [2, 2, 1]})
    tuned = build_model({"name": "tuned", "shape": "sphere", "radius": 0.8, "thresholds": {"t1": 0.5, "t2": 0.8}})
    pipe = DetectorPipeline([tuned, box_nofile], DetectorParams(default_t1=0.6, default_t2=0.5))
    assert pipe.class_thresholds() == [(0.5, 0.8), (0.6, 0.5)]
    pipe.update(thresholds={"tuned": (0.9, 0.95)})
    assert pipe.class_thresholds() == [(0.9, 0.95), (0.6, 0.5)]


def test_empty_scene_gives_an_empty_detection_array(models):
    pose = CameraPose.looking_down([0.0, 0.0, 40.0], 90.0)
    flat = np.full((CAM.height, CAM.width), 0.2, np.float32)
    dets = DetectorPipeline(models[:2], DetectorParams()).process(flat, CAM, pose)
    assert dets.dtype == DETECTION_DTYPE and len(dets) == 0


def test_without_a_pose_nominal_altitude_gives_pixels_only(models):
    pose = CameraPose.looking_down([0.0, 0.0, 40.0], 90.0)
    gray = synthetic_frame(models[:1], CAM, pose, [(0, 2.0, 1.0, 0.2)], seed=8)
    with pytest.raises(ValueError, match="no camera pose"):
        DetectorPipeline(models[:1], DetectorParams()).process(gray, CAM, None)
    pipe = DetectorPipeline(models[:1], DetectorParams(nominal_altitude=40.0))
    d = pipe.process(gray, CAM, None)
    d = d[d["declared"] == 1]
    assert len(d) == 1 and np.isnan(d["x"][0]) and np.isnan(d["y"][0])
    uv, _, _ = project_world(CAM, pose, np.array([[2.0, 1.0, 0.0]]))
    assert math.hypot(d["u"][0] - uv[0, 0], d["v"][0] - uv[0, 1]) < 2.0   # the window centre


def test_bad_frames_are_refused_with_the_reason(models):
    pipe = DetectorPipeline(models[:1], DetectorParams())
    pose = CameraPose.looking_down([0.0, 0.0, 40.0], 90.0)
    good = np.full((CAM.height, CAM.width), 0.2, np.float32)
    with pytest.raises(ValueError, match="float32"):
        pipe.process(good.astype(np.float64), CAM, pose)
    with pytest.raises(ValueError, match="camera_info says 480x360"):
        pipe.process(good[:100], CAM, pose)
    nan = good.copy()
    nan[3, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        pipe.process(nan, CAM, pose)
    with pytest.raises(NoGroundInView) as e:
        pipe.process(good, CAM, CameraPose.looking_down([0.0, 0.0, 40.0], -60.0))
    assert e.value.reason == "above_horizon"


@pytest.mark.parametrize("bad, words", [
    (dict(a=1.2), "a must be"), (dict(polarity="up"), "polarity"), (dict(search_mode="slow"), "search_mode"),
    (dict(max_range=0.0), "max_range"), (dict(band_tolerance=-1.0), "band_tolerance"),
    (dict(thresholds={"box": (0.5,)}), "thresholds"), (dict(azimuth_step_deg=0.0), "azimuth_step_deg"),
])
def test_bad_params_are_refused(bad, words):
    with pytest.raises(ValueError, match=words):
        DetectorParams(**bad)


def test_dedupe_keeps_the_best_of_same_class_candidates_from_different_bands():
    c = np.zeros(4, CANDIDATE_DTYPE)
    c["row"], c["col"] = [100, 104, 104, 300], [50, 52, 52, 50]
    c["class_id"] = [0, 0, 1, 0]
    c["score"] = [0.7, 0.9, 0.8, 0.6]
    keep = dedupe_across_tiles(c, np.full(4, 20.0), np.array([0, 1, 1, 0]))
    assert keep.tolist() == [False, True, True, True]
    # the same two in one band: the detector's clustering already decided, both stay
    assert dedupe_across_tiles(c, np.full(4, 20.0), np.zeros(4, int)).all()
