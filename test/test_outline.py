"""The outline evidence (`atr_ros.core.outline`) and the outline search of the contrast statistic
(`contrast_search.outline_found`, `detect.add_outline_candidates`, `outline_search` / `outline_t`):
a polarity-free match of the silhouette's outline with the image's edges, computed by FFT at half
resolution, that finds targets whose surround is not one background."""
from __future__ import annotations

import numpy as np
import pytest

from atr_ros.baselines.frames import TruthBag
from atr_ros.core import outline
from atr_ros.core.detect import DetectorConfig, add_outline_candidates
from atr_ros.core.detector_params import DETECTOR_PARAMS, detector_params
from atr_ros.core.models import load_targets
from atr_ros.core.params import resolve_values
from atr_ros.core.pipeline import DetectorPipeline
from atr_ros.core.templates import view_geometries
from atr_ros.core.types import CANDIDATE_DTYPE
from atr_ros.sim import simulate
from atr_ros.sim.conditions import condition_scenario
from atr_ros.sim.scenario import scenario_from_dict

SUITE_TARGETS = "config/suite_targets.yaml"
H, W = 120, 160


def disk(r: int) -> np.ndarray:
    g = np.mgrid[:2 * r + 1, :2 * r + 1] - r
    return ((g ** 2).sum(axis=0) <= r * r).astype(np.float32)


def scene(cy: int, cx: int, r: int = 10, inside=0.8, ground=0.3) -> np.ndarray:
    yy, xx = np.mgrid[:H, :W]
    X = np.full((H, W), ground, np.float32)
    X[(yy - cy) ** 2 + (xx - cx) ** 2 <= r * r] = inside
    return X


def best_over_frame(X, kernels):
    field = outline.OutlineField(X, kernels.reach)
    return outline.outline_map(field, kernels, (0, H, 0, W))[0].max()


def test_the_fft_search_equals_the_direct_sum_also_at_the_borders():
    rng = np.random.default_rng(3)
    X = (scene(40, 50) + 0.05 * rng.standard_normal((H, W))).astype(np.float32)
    box = np.zeros((15, 23), np.float32)
    box[2:13, 3:20] = 1
    kernels = outline.OutlineKernels([disk(10), box], [(10, 10), (7, 11)])
    field = outline.OutlineField(X, kernels.reach)
    for rect in [(0, H, 0, W), (31, 90, 41, 120), (100, 120, 0, 17)]:
        best, which = outline.outline_map(field, kernels, rect)
        u0, u1, v0, v1 = field.grid(rect)
        assert best.shape == (u1 - u0, v1 - v0)
        for _ in range(12):
            i, j = rng.integers(best.shape[0]), rng.integers(best.shape[1])
            direct = [outline.outline_at(field, kernels, a, u0 + i, v0 + j) for a in range(2)]
            assert best[i, j] == pytest.approx(max(direct), abs=2e-5)
            assert which[i, j] == int(np.argmax(direct)) or abs(direct[0] - direct[1]) < 1e-5
    for u, v in [(0, 0), (20, 25), (59, 79), (3, 70)]:      # every template within a pixel, summed directly
        near = outline.outline_near(field, kernels, u, v)
        assert near.shape == (2, 3, 3)
        for a, i, j in np.ndindex(near.shape):
            assert near[a, i, j] == pytest.approx(outline.outline_at(field, kernels, a, u - 1 + i, v - 1 + j), abs=1e-9)


def test_a_disk_matches_itself_whatever_its_gain_offset_or_polarity():
    kernels = outline.OutlineKernels([disk(10)], [(10, 10)])
    X = scene(60, 80)
    field = outline.OutlineField(X, kernels.reach)
    best, _ = outline.outline_map(field, kernels, (0, H, 0, W))
    u, v = np.unravel_index(best.argmax(), best.shape)
    assert (2 * u, 2 * v) == (60, 80) and best.max() > 0.95
    for Y in (0.5 * X + 0.2, 1.0 - X, 0.3 * (1.0 - X) + 0.1):
        assert best_over_frame(Y.astype(np.float32), kernels) == pytest.approx(best.max(), abs=0.02)


def test_straight_edges_and_stripes_follow_only_part_of_a_closed_outline():
    kernels = outline.OutlineKernels([disk(10)], [(10, 10)])
    yy, xx = np.mgrid[:H, :W]
    edge = np.where(xx < 80, 0.3, 0.8).astype(np.float32)
    stripe = np.where(abs(yy - 60) <= 10, 0.8, 0.3).astype(np.float32)
    flat = np.full((H, W), 0.4, np.float32)
    assert best_over_frame(edge, kernels) < 0.3
    assert best_over_frame(stripe, kernels) < 0.4
    assert best_over_frame(flat, kernels) == pytest.approx(0.0, abs=1e-6)


def test_a_bar_end_matches_three_sides_of_a_box_but_not_every_sector_of_its_outline():
    box = np.zeros((24, 24), np.float32)
    box[2:22, 2:22] = 1                       # a 20 x 20 square, centre (12, 12)
    kernels = outline.OutlineKernels([box], [(12, 12)])
    yy, xx = np.mgrid[:H, :W]
    square = np.where((abs(yy - 60) < 10) & (abs(xx - 80) < 10), 0.8, 0.3).astype(np.float32)
    bar = np.where((abs(yy - 60) < 10) & (xx > 70), 0.8, 0.3).astype(np.float32)   # a key, its end at x 70
    for X, closed in ((square, True), (bar, False), (1.0 - square, True)):
        field = outline.OutlineField(X, kernels.reach)
        best, _ = outline.outline_map(field, kernels, (0, H, 0, W))
        u, v = np.unravel_index(best.argmax(), best.shape)
        E = outline.outline_at(field, kernels, 0, int(u), int(v))
        enclosed = outline.outline_enclosure(field, kernels, 0, int(u), int(v))
        assert enclosed <= E + 1e-9
        if closed:
            assert E > 0.9 and enclosed > 0.8
        else:           # the end matches three of the four sides: E high, the missing side's sector not
            assert E > 0.6 and enclosed < 0.2
    # the whole outline's match is the share-weighted mean of its sectors'
    field = outline.OutlineField(bar, kernels.reach)
    labels, share = kernels.sectors(field.h)
    assert share.sum() == pytest.approx(1.0) and (labels[0] >= 0).sum() > 0


def test_local_peaks_keep_one_maximum_per_neighbourhood():
    best = np.zeros((10, 12), np.float32)
    best[2, 3], best[2, 4], best[7, 9], best[7, 10] = 0.9, 0.8, 0.7, 0.7
    rows, cols = outline.local_peaks(best, 0.5, 2)
    assert list(zip(rows.tolist(), cols.tolist())) == [(2, 3), (7, 9)]
    assert len(outline.local_peaks(best, 0.95, 2)[0]) == 0


def records(*rows):
    """(row, col, class_id, polarity, score, declared) -> candidate records."""
    out = np.zeros(len(rows), CANDIDATE_DTYPE)
    for rec, (r, c, k, pol, s, d) in zip(out, rows):
        rec["row"], rec["col"], rec["class_id"], rec["polarity"], rec["score"], rec["declared"] = r, c, k, pol, s, d
    return out


def test_outline_candidates_fill_only_the_places_the_region_candidates_leave_free():
    kept = records((50, 50, 0, 0, 0.9, 1))
    found = records((52, 53, 1, 0, 0.8, 1),       # the same target: within 0.5 x 20 px
                    (90, 90, 0, 0, 0.7, 1),       # a place of its own
                    (92, 94, 1, 0, 0.6, 0),       # another class there, weaker: loses the place
                    (50, 62, 1, 1, 0.5, 1))       # dark, beside the bright target: its shadow
    gates = np.full(len(found), 20.0)
    out = add_outline_candidates(kept, np.array([20.0]), found, gates, DetectorConfig())
    assert np.array_equal(out[:1], kept), "the region candidates stay as they are"
    rest = out[1:]
    assert [(int(r["row"]), int(r["col"])) for r in rest] == [(90, 90), (50, 62)]
    assert rest["score"][1] == pytest.approx(0.5 * DetectorConfig().cast_shadow_factor)
    assert rest["declared"].tolist() == [1, 0]
    assert len(add_outline_candidates(kept, np.array([20.0]), found[:0], gates[:0], DetectorConfig())) == 1


@pytest.mark.parametrize("bad", [-0.1, 1.5, float("nan"), "0.7", True])
def test_a_bad_outline_threshold_is_refused_by_name(bad):
    with pytest.raises(ValueError, match="outline_t"):
        DetectorConfig(outline_t=bad)


def test_a_bad_outline_switch_is_refused_by_name():
    with pytest.raises(ValueError, match="outline_search"):
        DetectorConfig(outline_search="yes")
    with pytest.raises(ValueError, match="outline_t"):
        resolve_values(DETECTOR_PARAMS, {"outline_t": 2.0}, "test.yaml")


@pytest.fixture(scope="module")
def runway_keys_frame(tmp_path_factory):
    """Suite tuning seed 1013 (thesis condition), its first frame: (models, frame, gray)."""
    models = load_targets(SUITE_TARGETS)
    doc = condition_scenario("thesis", 1013, models, SUITE_TARGETS, frames=2)
    bag = tmp_path_factory.mktemp("keys") / "s1013.mcap"
    simulate(scenario_from_dict(doc, source="s1013"), str(bag), progress=False)
    fr, gray, _ = next(iter(TruthBag(str(bag)).images()))
    return models, fr, gray


def test_targets_beside_runway_keys_are_found_by_their_outlines(runway_keys_frame):
    # a box and a sphere stand on a runway beside its keys; the region statistic has no
    # candidate at either, their outlines are declared
    models, fr, gray = runway_keys_frame
    pipeline = DetectorPipeline(models, detector_params({"outline_search": False}, models))
    off = pipeline.process(gray, fr.camera, fr.pose)
    pipeline.update(outline_search=True)            # a run-time parameter
    on = pipeline.process(gray, fr.camera, fr.pose)

    def near(dets, t):
        return dets[np.hypot(dets["u"] - t["u"], dets["v"] - t["v"]) < 10]

    missed = [t for t in fr.truth if not len(near(off, t))]
    assert {models[int(t["class_id"])].name for t in missed} == {"box", "sphere"}
    for t in missed:
        found = near(on, t)
        assert len(found) == 1 and found[0]["class_id"] == t["class_id"] and found[0]["declared"]
    # every region candidate is still there, scored and declared alike
    key = lambda d: (round(float(d["u"]), 3), round(float(d["v"]), 3), int(d["class_id"]),
                     round(float(d["score"]), 6), int(d["declared"]))
    assert {key(d) for d in off} <= {key(d) for d in on}
    pipeline.update(outline_search=False)
    assert np.array_equal(pipeline.process(gray, fr.camera, fr.pose), off)


def test_the_screen_of_every_other_azimuth_finds_the_full_maps_outline_peaks(runway_keys_frame, monkeypatch):
    from atr_ros.core import contrast_search as cs
    models, fr, gray = runway_keys_frame
    pipeline = DetectorPipeline(models, detector_params({"outline_search": True}, models))
    params = pipeline.params
    box = [m.name for m in models].index("box")
    tiles = pipeline._tiles(fr.camera, fr.pose, params)
    sights = view_geometries(fr.camera, fr.pose, np.array([t.ground_point for t in tiles]))
    tcs = [cs.TileClass((t.row0, t.row1, t.col0, t.col1),
                        pipeline._tile_prepared(fr.camera, fr.pose, t, s, params, params.detector_config().margin)[box])
           for t, s in zip(tiles, sights)]
    assert all(tc.prep.count > cs.OUTLINE_SCREEN_MIN_TEMPLATES for tc in tcs)       # the box's 9 azimuths
    field = outline.OutlineField(gray, cs.outline_reach([tc.prep for tc in tcs]))
    screened = cs.outline_found(field, tcs, 0.3, -1.0)      # every peak at 0.3, closed or not
    monkeypatch.setattr(cs, "OUTLINE_SCREEN_MIN_TEMPLATES", 1000)
    full = cs.outline_found(field, tcs, 0.3, -1.0)
    clear = full.z1 >= 0.35            # a peak at the floor may give way to a neighbour as high
    assert clear.sum() >= 5
    for r, c, e in zip(full.rows[clear], full.cols[clear], full.z1[clear]):
        d = np.hypot(screened.rows - r, screened.cols - c)
        assert d.min() <= 2, (r, c, e)              # full-resolution pixels: one half-resolution step
        k = int(np.argmin(d))
        assert screened.z1[k] == pytest.approx(e, abs=0.02)
    assert (screened.z1 >= 0.3).all()


def test_the_shipped_outline_params_file_turns_on_the_outline_search_only():
    from atr_ros.core.detector_params import resolve_detector_values
    from atr_ros.core.params import load_params_file
    from test_detector_support import REPO
    models = load_targets(SUITE_TARGETS)
    path = str(REPO / "config" / "outline.yaml")
    values = resolve_detector_values(load_params_file(path, "detector"), models, path)
    defaults = resolve_detector_values({}, models, "defaults")
    assert values.pop("outline_search") is True and defaults.pop("outline_search") is False
    assert values == defaults
