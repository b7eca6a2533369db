"""The fast search (section 3.3 pre-screen) against the exhaustive reference: same detections on
textured scenes with distractors, and the screen never drops a window centre of S1."""
from __future__ import annotations

import math

import numpy as np
import pytest

from atr_ros.core import search
from atr_ros.core.detect import detect
from atr_ros.core.statistics import normalized_first
from test_detect_support import (thesis_config, TRUCK_PARTS, box_class, disk_class, disk_mask, finish, paste, rectangle_mask,
                                 textured_ground, truck_class)


def scene(seed: int, shape=(150, 200)):
    """Two boxes, two disks and two trucks (off-grid azimuths) on textured dark ground, plus a
    bright stripe, a big bright slab and a thin bright line as distractors."""
    r = np.random.default_rng(seed)
    X = textured_ground(shape, r)
    truth = []
    spots = [(25, 30), (25, 100), (25, 170), (80, 40), (80, 120), (125, 60), (125, 150)]
    r.shuffle(spots)
    kinds = ["box", "box", "disk", "disk", "truck", "truck"]
    for kind, (row, col) in zip(kinds, spots):
        row, col = row + int(r.integers(-3, 4)), col + int(r.integers(-3, 4))
        yaw = float(r.uniform(0, 2 * math.pi))
        level = float(r.uniform(0.85, 0.97))
        if kind == "box":
            paste(X, rectangle_mask(11, 11, yaw), row, col, level)
            truth.append((0, row, col))
        elif kind == "disk":
            paste(X, disk_mask(5.0), row, col, level)
            truth.append((1, row, col))
        else:
            paste(X, rectangle_mask(26, 9, yaw, TRUCK_PARTS), row, col, level)
            truth.append((2, row, col))
    row, col = spots[6]
    X[max(0, row - 40):row + 40, col - 7:col + 7] = 0.9             # stripe
    X[5:9, :] = 0.85 if seed % 2 else X[5:9, :]                      # thin line (some scenes)
    X[shape[0] - 25:shape[0] - 3, 3:45] = 0.88                       # slab at the border
    return finish(X, r), truth


CLASSES = [box_class(11), disk_class(5.0), truck_class(26, 9)]


def matched(ref, other, tol=1.0, declared_only=True):
    if declared_only:
        ref, other = ref[ref["declared"] == 1], other[other["declared"] == 1]
    found = 0
    for c in ref:
        same = (other["class_id"] == c["class_id"]) & (other["polarity"] == c["polarity"]) & \
            (np.abs(other["row"] - c["row"]) <= tol) & (np.abs(other["col"] - c["col"]) <= tol)
        found += bool(same.any())
    return found, len(ref)


def test_fast_finds_what_exhaustive_declares_on_textured_scenes():
    found = total = all_found = all_total = hits = targets = 0
    for seed in range(5):
        X, truth = scene(seed)
        ex = detect(X, CLASSES, thesis_config(mode="exhaustive"))
        fa = detect(X, CLASSES, thesis_config(mode="fast"))
        f, t = matched(ex, fa)
        found, total = found + f, total + t
        f, t = matched(ex, fa, declared_only=False)
        all_found, all_total = all_found + f, all_total + t
        dec = ex[ex["declared"] == 1]
        for cls, row, col in truth:
            hits += bool(((dec["class_id"] == cls) & (np.hypot(dec["row"] - row, dec["col"] - col) <= 2)).any())
            targets += 1
    assert total >= 25                      # the scenes are not trivially empty
    assert found / total >= 0.99, (found, total)
    assert all_found / all_total >= 0.99, (all_found, all_total)
    assert hits / targets >= 0.8, (hits, targets)   # and the detections are the targets


@pytest.mark.parametrize("polarity", ["dark", "both"])
def test_fast_equals_exhaustive_for_dark_targets(polarity):
    X, _ = scene(7)
    X = (1 - X).astype(np.float32)                # dark targets on bright ground
    ex = detect(X, CLASSES, thesis_config(mode="exhaustive", polarity=polarity))
    fa = detect(X, CLASSES, thesis_config(mode="fast", polarity=polarity))
    f, t = matched(ex, fa)
    assert t >= 4 and f == t
    assert np.all(ex[ex["declared"] == 1]["polarity"] == 1)


def s1_pixels(X, cls):
    """Window centres where some template's z1 >= t1, straight from the statistics module."""
    best = np.max([normalized_first(X.astype(np.float64), t.mask) for t in cls.templates], axis=0)
    return set(np.flatnonzero(best >= cls.t1).tolist())


@pytest.mark.parametrize("scale", [1, 2, 3])
@pytest.mark.parametrize("offset", [0.0, 0.5, 0.9])
def test_screen_never_drops_a_window_centre_of_s1(scale, offset):
    X, _ = scene(3, shape=(90, 120))
    for cls in (box_class(11, t1=0.7), truck_class(26, 9, step_deg=20.0, t1=0.75)):
        prep = search.prepare(cls)
        img = search.SearchImage.build(X, [prep], 0.5)
        screen = search.Screen.build(img, [prep], search.screen_level(cls.t1, offset), scale)
        flats = search.fast_candidates(img, prep, cls.t1, screen, None, fallback=False)
        survivors = set(np.concatenate(flats).tolist())
        s1 = s1_pixels(X, cls)
        assert len(s1) > 20
        assert s1 <= survivors
        if offset == 0.5 and scale <= 2:                # the default offset does prune this crowded scene
            assert len(survivors) < 0.3 * X.size
        # evaluating the survivors gives exactly S1 (group-wise best over all templates)
        centres, _, z1 = search.evaluate_first(img, prep, flats)
        assert set(centres[z1 >= cls.t1].tolist()) == s1


def test_azimuth_groups_bound_their_union():
    prep = search.prepare(truck_class(26, 9))
    groups = prep.layout.groups
    assert 1 < len(groups) < 36
    assert sorted(np.concatenate([g.indices for g in groups]).tolist()) == list(range(36))
    for g in groups:
        assert g.layout.union.sum() <= search.GROUP_RATIO * g.min_inside + 1e-9
    assert len(search.prepare(disk_class(5.0)).layout.groups) == 1


def test_bright_frame_falls_back_and_still_agrees():
    r = np.random.default_rng(2)
    X = np.clip(0.9 + 0.05 * r.standard_normal((60, 80)), 0, 1).astype(np.float32)
    cls = truck_class(26, 9, step_deg=30.0)
    prep = search.prepare(cls)
    img = search.SearchImage.build(X, [prep], 0.5)
    screen = search.Screen.build(img, [prep], 0.4, 2)
    used = []
    spectrum = search.image_spectrum(img.X - np.float32(img.mean), img.fft_shape)
    flats = search.fast_candidates(img, prep, cls.t1, screen, lambda: used.append(1) or spectrum)
    assert used == [1]                              # the screen could not prune: exhaustive path
    assert all(np.array_equal(a, b) for a, b in
               zip(flats, search.exhaustive_candidates(img, prep, cls.t1, spectrum)))
    ex = detect(X, [cls], thesis_config(mode="exhaustive"))
    fa = detect(X, [cls], thesis_config(mode="fast"))
    assert len(ex) >= 2 and np.array_equal(ex, fa)


def test_patch_refinement_keeps_every_s1_centre_and_drops_the_rest():
    r = np.random.default_rng(4)
    X = textured_ground((120, 160), r)
    paste(X, rectangle_mask(56, 18, math.radians(33), TRUCK_PARTS), 60, 80, 0.92)
    X = finish(X, r)
    cls = truck_class(56, 18, step_deg=10.0)
    prep = search.prepare(cls)
    img = search.SearchImage.build(X, [prep], 0.5)
    s1 = s1_pixels(X, cls)
    assert len(s1) > 10
    rows, cols = np.mgrid[40:80, 60:100]                  # a dense 40 x 40 blob of window centres
    blob = (rows * X.shape[1] + cols).ravel()
    refined_any = False
    for group in prep.layout.groups:
        kept = search.refine_by_patch(img, group, blob, cls.t1)
        refined_any |= len(kept) < len(blob)
        # what the group's own templates put in S1 inside the blob is all still there
        best = np.max([normalized_first(X.astype(np.float64), cls.templates[a].mask) for a in group.indices], axis=0)
        own = set(blob[best.ravel()[blob] >= cls.t1].tolist())
        assert own <= set(kept.tolist())
    assert refined_any                                     # the patch path ran and pruned
    assert set(blob.tolist()) & s1 <= set(np.concatenate(
        [search.refine_by_patch(img, g, blob, cls.t1) for g in prep.layout.groups]).tolist())


def test_layouts_are_kept_by_the_banks_layout_key_only():
    """The layout cache keys by the bank's explicit layout key: the same key gets the same layout
    back; templates made by hand (no key) get a layout made from their pixels on every call, so a
    mask edited in place between calls is seen."""
    from atr_ros.core.search import LAYOUTS
    from atr_ros.core.types import ClassTemplates, Template
    frozen = np.zeros((5, 7), np.float32)
    frozen[1:4, 2:6] = 1
    frozen.flags.writeable = False
    keyed = ClassTemplates(0, "a", [Template(mask=frozen, azimuth=0.0, offset=(0.0, 0.0))],
                           meta={"layout_key": ("test", 1, 0)})
    again = ClassTemplates(0, "a", [Template(mask=frozen, azimuth=1.0, offset=(0.0, 0.0))],
                           meta={"layout_key": ("test", 1, 0)})
    assert LAYOUTS.get(keyed) is LAYOUTS.get(again)
    mask = np.zeros((5, 7), np.float32)
    mask[1:4, 2:6] = 1
    hand = ClassTemplates(0, "a", [Template(mask=mask, azimuth=0.0, offset=(0.0, 0.0))])
    first = LAYOUTS.get(hand)
    assert first.full.inside[0] == 12
    mask[0, :] = 1                                   # edited in place
    assert LAYOUTS.get(hand).full.inside[0] == 19
    assert LAYOUTS.get(hand) is not LAYOUTS.get(hand)


def test_the_bank_keys_each_class_of_each_view_apart():
    """Two banks (other models, other masks) never share a layout key; one bank's key is its view
    key and class, the same for every lookup of that view."""
    from atr_ros.core.camera import CameraPose, PinholeCamera
    from atr_ros.core.models import build_model
    from atr_ros.core.templates import TemplateBank
    camera = PinholeCamera.from_fov(320, 240, 60.0)
    pose = CameraPose.looking_down([0.0, 0.0, 30.0], 90.0)
    models = [build_model({"name": "box", "shape": "box", "size": [3.0, 1.5, 1.0]}),
              build_model({"name": "sphere", "shape": "sphere", "radius": 0.8})]
    one, two = TemplateBank(models), TemplateBank(models)
    a, b = one.for_view(camera, pose, [0, 0, 0]), one.for_view(camera, pose, [0, 0, 0])
    c = two.for_view(camera, pose, [0, 0, 0])
    assert [x.meta["layout_key"] for x in a] == [x.meta["layout_key"] for x in b]
    assert a[0].meta["layout_key"] != a[1].meta["layout_key"]
    assert not {x.meta["layout_key"] for x in a} & {x.meta["layout_key"] for x in c}


def test_row_runs_cover_each_mask_exactly_once_in_raster_order():
    # the exact evaluation sums a silhouette run by run: every pixel in exactly one run, the runs
    # mask after mask, row by row, left to right, relative to the anchor
    rng = np.random.default_rng(8)
    masks = (rng.random((5, 9, 13)) > 0.45).astype(np.float32)
    masks[1] = 0.0
    masks[2] = 1.0
    anchor = (4, 6)
    row, first, stop, bounds = search.row_runs(masks, anchor)
    assert bounds[0] == 0 and bounds[-1] == len(row) and np.all(np.diff(bounds) >= 0)
    assert bounds[2] == bounds[1] and bounds[3] - bounds[2] == 9      # no runs; one a row
    for a in range(len(masks)):
        drawn = np.zeros(masks.shape[1:], int)
        k = slice(bounds[a], bounds[a + 1])
        for r, c0, c1 in zip(row[k] + anchor[0], first[k] + anchor[1], stop[k] + anchor[1]):
            assert c1 > c0 and (c0 == 0 or masks[a, r, c0 - 1] == 0) and (c1 == 13 or masks[a, r, c1] == 0)
            drawn[r, c0:c1] += 1
        np.testing.assert_array_equal(drawn, masks[a] > 0)
        keys = list(zip(row[k], first[k]))
        assert keys == sorted(keys)
