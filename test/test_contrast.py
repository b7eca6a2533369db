"""The contrast-invariant dual statistic (atr_ros.core.contrast), checked from first principles:
the normalised correlation against numpy's own, invariance to gain and offset, honest borders,
the second metric on stripes and half-filled silhouettes, and the false-alarm budget."""
from __future__ import annotations

import numpy as np
import pytest

from atr_ros.core import contrast
from atr_ros.core.detect import DetectorConfig, detect
from atr_ros.core.types import ClassTemplates, Template
from test_detect_support import disk_mask, paste, rectangle_mask, textured_ground


def direct_correlation(X, mask, anchor, margin, row, col):
    """Pearson's r of the window's in-image pixels with the silhouette (numpy's corrcoef)."""
    J, K = mask.shape
    win = np.full((J + 2 * margin, K + 2 * margin), np.nan)
    T = np.zeros_like(win)
    T[margin:margin + J, margin:margin + K] = mask
    r0, c0 = row - anchor[0] - margin, col - anchor[1] - margin
    for i in range(win.shape[0]):
        for j in range(win.shape[1]):
            if 0 <= r0 + i < X.shape[0] and 0 <= c0 + j < X.shape[1]:
                win[i, j] = X[r0 + i, c0 + j]
    seen = np.isfinite(win)
    return float(np.corrcoef(win[seen], T[seen])[0, 1]), seen.mean()


def one_template_class(mask, margin):
    from atr_ros.core.search import prepare
    ct = ClassTemplates(0, "t", [Template(mask, 0.0, (0.0, 0.0))])
    prep = prepare(ct, 0.0)
    prep.margins[:] = margin
    return prep


@pytest.mark.parametrize("row,col", [(30, 40), (3, 40), (30, 1), (58, 77), (0, 0)])
def test_both_evaluations_give_pearsons_r_over_the_pixels_inside_the_image(row, col):
    """The FFT path (every centre, the exhaustive mode) and the gathered path (chosen centres,
    the fast mode) against numpy's corrcoef of the window's in-image pixels with the silhouette."""
    from atr_ros.core import contrast_search as cs
    rng = np.random.default_rng(3)
    X = rng.random((60, 80)).astype(np.float32)
    mask = disk_mask(5)
    prep = one_template_class(mask, 3)
    img = cs.FrameImage(X, 20)
    dense_r, dense_d = cs.dense_tile(img, prep, (0, 60, 0, 80))
    at_r, at_d = cs.evaluate_at(img, prep, np.array([row]), np.array([col]))
    anchor = (int(prep.centres[0, 0]), int(prep.centres[0, 1]))
    want, seen = direct_correlation(X, mask, anchor, 3, row, col)
    want *= float(contrast.evidence_weight(seen))
    assert dense_r[0, row, col] == pytest.approx(want, abs=1e-4)
    assert at_r[0, 0] == pytest.approx(want, abs=1e-5)
    assert at_d[0, 0] == pytest.approx(dense_d[0, row, col], abs=1e-4)


@pytest.mark.parametrize("row,col", [(30, 40), (12, 25)])
def test_the_two_region_fit_is_the_share_of_the_window_s_variance_its_three_regions_explain(row, col):
    """With a top region, z = sign(mu_top - mu_out) sqrt(SS_between / SS_total) over the three
    regions (top, rest of the silhouette, surround), computed here from the window's pixels;
    the FFT path and the gathered path give it, and the compiled fit they share gives it from
    the window's sums."""
    from atr_ros.core import contrast_search as cs
    from atr_ros.core.search import prepare
    rng = np.random.default_rng(5)
    X = rng.random((60, 80)).astype(np.float32)
    mask = disk_mask(6)
    top = np.zeros_like(mask)
    top[:mask.shape[0] // 2] = mask[:mask.shape[0] // 2]
    prep = prepare(ClassTemplates(0, "t", [Template(mask, 0.0, (0.0, 0.0), top=top)]), 0.0)
    prep.margins[:] = 3
    img = cs.FrameImage(X, 20)
    dense_r, _ = cs.dense_tile(img, prep, (0, 60, 0, 80))
    at_r, at_d = cs.evaluate_at(img, prep, np.array([row]), np.array([col]))
    J, K = mask.shape
    ar, ac = int(prep.centres[0, 0]), int(prep.centres[0, 1])
    win = X[row - ar - 3:row - ar + J + 3, col - ac - 3:col - ac + K + 3].astype(np.float64)
    regions = np.zeros(win.shape, int)
    regions[3:3 + J, 3:3 + K] = np.where(top > 0, 1, np.where(mask > 0, 2, 0))
    mu = win.mean()
    between = sum((regions == k).sum() * (win[regions == k].mean() - mu) ** 2 for k in (0, 1, 2))
    want = np.sign(win[regions == 1].mean() - win[regions == 0].mean()) * np.sqrt(between / ((win - mu) ** 2).sum())
    assert at_r[0, 0] == pytest.approx(want, abs=1e-5)
    assert dense_r[0, row, col] == pytest.approx(want, abs=1e-5)
    inside, n_top, n_w = float(mask.sum()), float(top.sum()), float(win.size)
    sums = [win[regions > 0].sum(), inside, win.sum(), (win ** 2).sum(), n_w, n_w, win[regions == 1].sum(), n_top]
    r, d = contrast.window_fit(*sums, True)
    assert r == pytest.approx(want, abs=1e-9)
    assert d == pytest.approx(win[regions > 0].mean() - win[regions == 0].mean(), abs=1e-9)
    assert at_d[0, 0] == pytest.approx(d, abs=1e-5)


def test_gathered_windows_of_templates_of_several_sizes_count_the_pixels_inside_the_frame():
    """At centres whose windows reach past the frame, the gathered path (all templates of a class
    at once) gives what the FFT path gives, for silhouettes of different sizes and centres."""
    from atr_ros.core import contrast_search as cs
    from atr_ros.core.search import prepare
    rng = np.random.default_rng(5)
    X = rng.random((50, 70)).astype(np.float32)
    masks = [disk_mask(4), rectangle_mask(5, 11, 0.0), rectangle_mask(9, 3, 0.6), disk_mask(7)[:, 2:]]
    ct = ClassTemplates(0, "t", [Template(m, 0.3 * k, (0.0, 0.0)) for k, m in enumerate(masks)])
    prep = prepare(ct, 0.0)
    prep.margins[:] = 2
    img = cs.FrameImage(X, 24)
    dense_r, dense_d = cs.dense_tile(img, prep, (0, 50, 0, 70))
    rows = np.array([0, 1, 2, 49, 48, 25, 25, 0, 49, 10])
    cols = np.array([0, 35, 69, 0, 69, 0, 68, 34, 40, 3])
    for templates in (None, (3, 1)):
        r, d = cs.evaluate_at(img, prep, rows, cols, templates)
        idx = range(len(masks)) if templates is None else templates
        for j, a in enumerate(idx):
            assert r[:, j] == pytest.approx(dense_r[a, rows, cols], abs=1e-4)
            assert d[:, j] == pytest.approx(dense_d[a, rows, cols], abs=1e-4)


def test_tiles_evaluated_together_give_each_tile_s_own_values_bit_for_bit():
    """The fast mode evaluates a band's tiles in one pass (`evaluate_tiles`): every centre gets
    exactly what `evaluate_at` with its own tile's templates gives, at the border too, with top
    regions in some tiles only."""
    from atr_ros.core import contrast_search as cs
    from atr_ros.core.search import prepare
    rng = np.random.default_rng(11)
    X = rng.random((60, 90)).astype(np.float32)
    preps = []
    for k, (a, b) in enumerate([(5, 9), (7, 7), (4, 12)]):
        masks = [rectangle_mask(a, b, 0.4 * j) for j in range(3)]
        tops = [m.copy() if k != 1 else None for m in masks]
        for t in tops:
            if t is not None:
                t[: t.shape[0] // 2] = 0
        ct = ClassTemplates(0, "t", [Template(m, 0.4 * j, (0.0, 0.0), top=t) for j, (m, t) in enumerate(zip(masks, tops))])
        prep = prepare(ct, 0.2)
        preps.append(prep)
    img = cs.FrameImage(X, 24)
    rows = rng.integers(0, 60, 300)
    cols = rng.integers(0, 90, 300)
    rows[:6], cols[:6] = [0, 59, 1, 30, 0, 59], [0, 89, 45, 0, 89, 2]
    tile = rng.integers(0, 3, 300)
    r, d = cs.evaluate_tiles(img, preps, tile, rows, cols)
    for t, prep in enumerate(preps):
        sel = tile == t
        want_r, want_d = cs.evaluate_at(img, prep, rows[sel], cols[sel])
        assert np.array_equal(r[sel], want_r) and np.array_equal(d[sel], want_d)
    # each tile its own subset of its templates, a shorter one repeating its last (the runs' way)
    subsets = [(0, 2, 2), (1, 1, 1), (2, 0, 1)]
    r, d = cs.evaluate_tiles(img, preps, tile, rows, cols, subsets)
    for t, prep in enumerate(preps):
        sel = tile == t
        want_r, want_d = cs.evaluate_at(img, prep, rows[sel], cols[sel], subsets[t])
        assert np.array_equal(r[sel], want_r) and np.array_equal(d[sel], want_d)


def test_a_band_s_tables_are_kept_while_its_tiles_layouts_and_margins_are():
    """`band_tables` serves frame after frame from the first tile's layout: the same tables for the
    same layouts and margins (a turned view relabels only azimuths), new ones for other margins,
    other templates or another layout."""
    from dataclasses import replace
    from atr_ros.core import contrast_search as cs
    from atr_ros.core.search import prepare
    cts = [ClassTemplates(0, "t", [Template(rectangle_mask(a, b, 0.4 * j), 0.4 * j, (0.0, 0.0)) for j in range(3)],
                          meta={"layout_key": ("band tables test", a, b)}) for a, b in [(5, 9), (7, 7)]]
    preps = [prepare(ct, 0.2) for ct in cts]
    idx = ((0, 1, 2), (2, 1, 0))
    band = cs.band_tables(preps, idx)
    assert cs.band_tables(preps, idx) is band
    turned = [replace(p, azimuths=p.azimuths + 0.1) for p in preps]
    assert cs.band_tables(turned, idx) is band
    assert np.array_equal(band.margins, np.stack([p.margins[list(i)] for p, i in zip(preps, idx)]))
    wider = [prepare(cts[0], 0.5), preps[1]]                 # new margins, the same layouts
    assert wider[0].layout is preps[0].layout and cs.band_tables(wider, idx) is not band
    assert cs.band_tables(preps, ((0, 1, 1), (2, 1, 0))) is not band
    assert cs.band_tables(preps, idx) is band


def _direct_sums(X, mask, anchor, rect):
    """The sum of X (zero beyond the frame) inside `mask` at every window centre of rect."""
    r0, r1, c0, c1 = rect
    out = np.zeros((r1 - r0, c1 - c0))
    M, N = X.shape
    for u, v in zip(*np.nonzero(mask)):
        du, dv = u - anchor[0], v - anchor[1]
        rows, cols = np.arange(r0, r1) + du, np.arange(c0, c1) + dv
        ok_r, ok_c = (rows >= 0) & (rows < M), (cols >= 0) & (cols < N)
        out[np.ix_(ok_r, ok_c)] += X[np.ix_(rows[ok_r], cols[ok_c])]
    return out


@pytest.mark.parametrize("rect", [(4, 66, 0, 90), (0, 70, 0, 90), (0, 31, 37, 90), (33, 70, 5, 61), (1, 2, 0, 3)])
@pytest.mark.parametrize("anchor", [(5, 5), (0, 9), (10, 0), (3, 8)])
def test_the_proxy_s_grid_sums_are_its_sums_at_every_other_centre(rect, anchor):
    """`proxy_grid_sums` (four phase correlations in one quarter-size inverse FFT) gives the sums
    inside the proxy at rect's every-other centre, at any anchor and parity, borders included."""
    from atr_ros.core import contrast_search as cs
    rng = np.random.default_rng(3)
    X = rng.random((70, 90)).astype(np.float32)
    mask = (rng.random((11, 10)) < 0.7).astype(np.float32)
    mask[[0, -1], :] = mask[:, [0, -1]] = 1.0             # the mask reaches its box's every side
    reach = max(anchor[0], 10 - anchor[0], anchor[1], 9 - anchor[1])
    img = cs.FrameImage(X, reach + 1)                     # the least pad the search gives (contrast_pad)
    got = cs.proxy_grid_sums(img, cs.Proxy(mask, anchor, 3), rect)
    want = _direct_sums(X.astype(np.float64), mask, anchor, rect)[::2, ::2]
    assert got.shape == want.shape
    assert np.allclose(got, want, rtol=0, atol=2e-4)


def test_the_proxy_at_single_centres_equals_the_proxy_over_the_rectangle():
    """The full-resolution screen's `proxy_at` gives the proxy statistic's values at the centres
    it is asked for, borders included; at rect's every-other centres those of the grid."""
    from atr_ros.core import contrast_search as cs
    rng = np.random.default_rng(2)
    X = rng.random((70, 90)).astype(np.float32)
    proxy = cs.Proxy(disk_mask(5), (5, 5), 3)
    img = cs.FrameImage(X, 20)
    rect = (4, 66, 0, 90)
    s_in = _direct_sums(X.astype(np.float64), proxy.mask, proxy.anchor, rect)
    dense_r, dense_d = cs.grid_fits(img, proxy.mask.shape, proxy.anchor, proxy.margin, proxy.inside,
                                    proxy.integral, rect, 1, s_in)
    rows, cols = np.nonzero(rng.random(dense_r.shape) < 0.2)
    r, d = cs.proxy_at(img, proxy, rect, rows, cols)
    assert np.allclose(r, dense_r[rows, cols], rtol=0, atol=1e-9)
    assert np.allclose(d, dense_d[rows, cols], rtol=0, atol=1e-9)
    # screened for a fit: Delta everywhere, r where it reaches the fit, bit for bit
    fit = float(np.quantile(np.abs(r), 0.9))
    sr, sd = cs.proxy_at(img, proxy, rect, rows, cols, screen_fit=fit)
    reach = np.abs(r) >= fit
    assert reach.any() and np.array_equal(sd, d) and np.array_equal(sr[reach], r[reach])
    assert np.all((sr == 0) | (sr == r)) and (sr[~reach] == 0).mean() > 0.9
    grid_r, grid_d = cs.proxy_grid_statistic(img, proxy, rect)
    assert np.allclose(grid_r, dense_r[::2, ::2], rtol=0, atol=1e-5)
    assert np.allclose(grid_d, dense_d[::2, ::2], rtol=0, atol=1e-5)


def test_a_screened_grid_keeps_exactly_the_centres_that_reach_its_fit():
    """`grid_fits` with a screen's fit: Delta everywhere and r at the centres whose |r| reaches
    the fit bit for bit, borders included; elsewhere r is its own or 0, mostly 0; two-region fits
    are refused."""
    from atr_ros.core import contrast_search as cs
    rng = np.random.default_rng(5)
    X = rng.random((70, 90)).astype(np.float32)
    X[20:60, 10:50] = 0.5                               # flat: no fit at all
    for r0, c0 in ((30, 20), (3, 80), (62, 4)):        # targets inside and cut by the border
        paste(X, disk_mask(5), r0, c0, 0.95)
    proxy = cs.Proxy(disk_mask(5), (5, 5), 3)
    img = cs.FrameImage(X, 20)
    rect = (0, 70, 0, 90)
    s_in = _direct_sums(X.astype(np.float64), proxy.mask, proxy.anchor, rect)
    args = (img, proxy.mask.shape, proxy.anchor, proxy.margin, proxy.inside, proxy.integral, rect, 1, s_in)
    dense_r, dense_d = cs.grid_fits(*args)
    for fit in (0.3, 0.6, 0.9):
        r, d = cs.grid_fits(*args, screen_fit=fit)
        keep = np.abs(dense_r) >= fit
        assert keep.any() and not keep.all()
        assert np.array_equal(r[keep], dense_r[keep])
        assert np.array_equal(d, dense_d)
        cut = ~keep & (r == 0)
        assert np.all(cut | (r == dense_r))
        assert cut.sum() > 0.9 * (~keep).sum()
    # on every other centre (the proxies' grid), the sums read from full resolution or from
    # that grid itself
    for step_args in ((2, s_in), (2, s_in[::2, ::2], 1)):
        args2 = args[:7] + (step_args[0], step_args[1])
        extra = {"sums_step": step_args[2]} if len(step_args) > 2 else {}
        dense_r, dense_d = cs.grid_fits(*args2, **extra)
        r, d = cs.grid_fits(*args2, screen_fit=0.6, **extra)
        keep = np.abs(dense_r) >= 0.6
        assert keep.any() and np.array_equal(r[keep], dense_r[keep]) and np.array_equal(d, dense_d)
        assert np.all((r == 0) | (r == dense_r))
    with pytest.raises(ValueError, match="one-region"):
        cs.grid_fits(*args, s_top=s_in, top_inside=10.0, screen_fit=0.5)


def test_the_grid_first_evaluation_keeps_the_grid_and_the_neighbours_of_good_fits_only():
    """`_grid_first`: every seed on the every-other-centre grid is evaluated; an off-grid seed only
    when a grid seed within a pixel fits within GRID_FIT_SLACK of t1 (either polarity asked);
    the values are those of evaluating the kept seeds directly, in seed order."""
    from atr_ros.core import contrast_search as cs
    rows, cols = np.divmod(np.arange(12 * 14), 14)
    z = np.full(len(rows), 0.1)
    good = (rows == 4) & (cols == 6)                    # a grid seed fitting just within the slack
    z[good] = 0.7 - cs.GRID_FIT_SLACK + 0.01
    z[(rows == 4) & (cols == 7)] = 0.95                 # an off-grid seed next to it
    z[(rows == 9) & (cols == 9)] = 0.95                 # an off-grid seed with no good grid neighbour
    z[(rows == 10) & (cols == 2)] = -0.9                # a grid seed fitting a dark target
    asked = []

    def evaluate(k):
        asked.append(k)
        r = np.stack([z[k], z[k] - 0.05], axis=1)
        return r, 2 * r

    for polarities, dark_kept in (((0,), False), ((0, 1), True)):
        asked.clear()
        at, r, delta = cs._grid_first(evaluate, rows, cols, 0.7, polarities)
        on_grid = (rows % 2 == 0) & (cols % 2 == 0)
        near = lambda r0, c0: (np.abs(rows - r0) <= 1) & (np.abs(cols - c0) <= 1) & ~on_grid
        want = on_grid | near(4, 6) | (near(10, 2) if dark_kept else False)
        assert np.array_equal(at, np.flatnonzero(want))
        assert np.array_equal(r[:, 0], z[at]) and np.array_equal(delta, 2 * r)
        assert len(asked) == 2 and np.all(on_grid[asked[0]]) and not np.any(on_grid[asked[1]])
        assert not want[(rows == 9) & (cols == 9)].any()
    at, r, _ = cs._grid_first(evaluate, rows[:0], cols[:0], 0.7, (0,))      # no seeds
    assert len(at) == 0 and r.shape == (0, 2)


@pytest.mark.parametrize("shape", [(61, 83), (40, 301), (1, 1)])
def test_the_frame_s_padded_integral_images_are_those_of_the_padded_frame(shape):
    """Bit for bit numpy's cumulative sums of the zero-padded frame, and `contrast.integral`'s:
    the compiled passes make the same additions in the same order. The row-wise sums too."""
    from atr_ros.core import contrast, contrast_search as cs
    X = np.random.default_rng(6).random(shape).astype(np.float32)
    img = cs.FrameImage(X, 7)
    for want, got in zip((img.padded, np.square(img.padded, dtype=np.float64)), img.padded_integrals()):
        direct = np.zeros((want.shape[0] + 1, want.shape[1] + 1))
        direct[1:, 1:] = np.cumsum(np.cumsum(want, axis=0, dtype=np.float64), axis=1)
        assert np.array_equal(got, direct)
        assert np.array_equal(got, contrast.integral(want))
    rows = np.zeros((img.padded.shape[0], img.padded.shape[1] + 1))
    rows[:, 1:] = np.cumsum(img.padded, axis=1, dtype=np.float64)
    assert np.array_equal(img.row_sums(), rows)


def test_the_background_s_median_and_spread_are_numpy_s():
    from atr_ros.core import contrast_search as cs
    rng = np.random.default_rng(4)
    for n in (64, 65, 101, 3813, 3814):
        x = rng.normal(size=n) * rng.random() + rng.random()
        centre = float(np.median(x))
        spread = float(np.quantile(np.abs(x - centre), cs.SPREAD_QUANTILE)) / cs.SPREAD_NORMAL
        assert cs._median_and_spread(x) == (centre, spread)


def test_the_order_statistics_behind_the_background_are_exact_with_ties_and_heavy_atoms():
    from atr_ros.core import contrast_search as cs
    rng = np.random.default_rng(11)
    for n in (1, 2, 3, 25, 64, 1000, 3001):
        for x in (rng.normal(size=n) * 0.02, np.round(rng.normal(size=n), 1), rng.exponential(size=n) ** 3,
                  np.where(rng.random(n) < 0.6, 0.25, rng.random(n)), np.full(n, 0.1)):
            want = np.sort(x)
            for k in {0, n // 4, (n - 1) // 2, n - 1}:
                kept = x.copy()
                assert cs._order_pair(x, n, k) == (want[k], want[min(k + 1, n - 1)])
                assert np.array_equal(x, kept)                  # read, not rearranged
    ranks = np.round(np.abs(rng.normal(size=(9, 13))), 1)       # many ties
    got = cs._ring_medians(ranks, 2, 0)
    for i in range(9):
        for j in range(13):
            near = [ranks[a, c] for a in range(max(i - 2, 0), min(i + 3, 9)) for c in range(max(j - 2, 0), min(j + 3, 13))
                    if max(abs(a - i), abs(c - j)) > 0]
            assert got[i, j] == pytest.approx(np.median(near), rel=1e-12)


def test_a_tile_s_background_is_measured_on_every_fourth_centre_or_every_other_in_a_small_tile():
    from atr_ros.core import contrast_search as cs
    rng = np.random.default_rng(8)
    rect = (0, 200, 0, 300)
    delta = rng.normal(0.1, 0.02, (100, 150))           # the every-other-centre grid of rect
    tiles = [cs.TileClass((0, 120, 0, 300), None), cs.TileClass((120, 140, 0, 40), None),
             cs.TileClass((140, 150, 0, 20), None)]
    big, small, tiny = cs.tile_backgrounds(delta, rect, tiles, 10.0)
    centre, spread = cs._median_and_spread(delta[0:60, :][::2, ::2].ravel())
    assert (big.centre, big.scale) == (centre, spread)
    # 10 x 20 grid centres: 50 on every fourth centre, too few; all 200 of the grid
    centre, spread = cs._median_and_spread(delta[60:70, 0:20].ravel())
    assert (small.centre, small.scale) == (centre, spread)
    assert tiny is None                                 # 5 x 10 grid centres: no background


def _striped_band(rng, target=True, stripes=True):
    """A band's every-other-centre grid of proxy contrasts (rect 240 x 480 px, two tiles side by
    side): clean ground, a runway's stripes over the first 180 px of columns (three quarters of the
    left tile) and a target on the left tile's clean quarter, at (120, 224) px."""
    from atr_ros.core import contrast_search as cs
    rect = (0, 240, 0, 480)
    delta = rng.normal(0.0, 0.01, (120, 240))
    if stripes:
        delta[:, :90] += np.where((np.arange(120) // 6) % 2 == 0, 0.3, -0.3)[:, None]
    if target:
        yy, xx = np.mgrid[0:120, 0:240]
        delta += 0.25 * ((np.abs(yy - 60) <= 8) & (np.abs(xx - 112) <= 8))
    tiles = [cs.TileClass((0, 240, 0, 240), None), cs.TileClass((0, 240, 240, 480), None)]
    img = cs.FrameImage(np.zeros((240, 480), np.float32), 4)
    return cs.BackgroundMap(img, delta, rect, tiles, 100.0, 20.0), delta


def test_a_centre_is_judged_by_its_neighbourhood_as_well_as_its_tile():
    from atr_ros.core import contrast_search as cs
    bm, delta = _striped_band(np.random.default_rng(5))
    at = {"target": (120, 224), "stripe": (120, 90), "clean": (120, 400)}

    def significance(name, local: bool):
        r, c = at[name]
        bg = bm.tiles[c // 240]
        if local:
            _, centre, scale = bm.at_rel(np.array([r]), np.array([c]))
            bg = contrast.Background(centre, scale, bm.trials)
        return float(np.squeeze(bg.significance(delta[r // 2, c // 2], 0)))
    # the stripes hold the left tile's spread: the target is lost there by its tile alone
    assert significance("target", local=False) < 1.0
    assert significance("target", local=True) > 2 * cs.SIGNIFICANCE_FLOOR
    # a stripe is not judged by the clean ground beside it, nor clean ground by the stripes
    assert significance("stripe", local=True) <= significance("stripe", local=False) * 1.05
    _, _, clean = bm.at_rel(np.array([at["clean"][0]]), np.array([at["clean"][1]]))
    assert clean[0] == pytest.approx(bm.tiles[1].scale, rel=0.1)
    r, c = at["target"]
    assert bm.significant(np.array([r]), np.array([c]), np.array([delta[r // 2, c // 2]]), 0,
                          cs.SIGNIFICANCE_FLOOR)[0]
    d = np.array([delta[r // 2, c // 2]])
    assert bm.expected_false_alarms(np.array([r]), np.array([c]), d, 0)[0] < 0.01 * bm.tiles[0].expected_false_alarms(d, 0)[0]


def test_a_target_does_not_raise_its_own_local_spread():
    rng_seed = 6
    with_target, _ = _striped_band(np.random.default_rng(rng_seed), target=True, stripes=False)
    without, _ = _striped_band(np.random.default_rng(rng_seed), target=False, stripes=False)
    for r, c in ((120, 224), (110, 214), (130, 236)):
        a = with_target.at_rel(np.array([r]), np.array([c]))[2][0]
        b = without.at_rel(np.array([r]), np.array([c]))[2][0]
        assert a == pytest.approx(b, rel=0.05)


def test_local_spreads_are_numpy_s():
    from atr_ros.core import contrast_search as cs
    rng = np.random.default_rng(7)
    dev = np.abs(rng.normal(size=(37, 52)))
    b, ring, guard = 5, 3, 1
    got = cs._local_spreads(dev, b, cs.SPREAD_QUANTILE, ring, guard)
    nbr, nbc = -(-37 // b), -(-52 // b)
    blocks = np.array([[np.quantile(dev[i * b:(i + 1) * b, j * b:(j + 1) * b], cs.SPREAD_QUANTILE)
                        for j in range(nbc)] for i in range(nbr)])
    for i in range(nbr):
        for j in range(nbc):
            near = [blocks[a, c] for a in range(max(i - ring, 0), min(i + ring + 1, nbr))
                    for c in range(max(j - ring, 0), min(j + ring + 1, nbc)) if max(abs(a - i), abs(c - j)) > guard]
            assert got[i, j] == pytest.approx(np.median(near), rel=1e-12)
    # a band too small for any ring beyond the guard has none: its tiles' spreads alone
    assert np.isnan(cs._local_spreads(dev[:8, :8], b, cs.SPREAD_QUANTILE, ring, guard)).all()


def test_a_tile_without_a_background_judges_nothing():
    from atr_ros.core import contrast_search as cs
    rng = np.random.default_rng(9)
    tiles = [cs.TileClass((0, 10, 0, 20), None)]               # 5 x 10 grid centres: too few
    img = cs.FrameImage(np.zeros((10, 20), np.float32), 4)
    bm = cs.BackgroundMap(img, rng.normal(size=(5, 10)), (0, 10, 0, 20), tiles, 10.0, 6.0)
    rows, cols, delta = np.array([2, 7]), np.array([3, 15]), np.array([0.0, -5.0])
    assert bm.significant(rows, cols, delta, 0, cs.SIGNIFICANCE_FLOOR).all()
    assert (bm.expected_false_alarms(rows, cols, delta, 1) == 0).all()


def test_gain_and_offset_change_nothing():
    rng = np.random.default_rng(4)
    X = (0.3 + 0.05 * rng.standard_normal((90, 110))).clip(0.1, 0.9).astype(np.float32)
    paste(X, rectangle_mask(12, 12, 0.3), 50, 40, 0.6)
    paste(X, disk_mask(6), 20, 70, 0.55)
    cls = [ClassTemplates(0, "box", [Template(rectangle_mask(12, 12, 0.3), 0.3, (0.0, 0.0))], t1=0.5, t2=0.3),
           ClassTemplates(1, "disk", [Template(disk_mask(6), 0.0, (0.0, 0.0))], t1=0.5, t2=0.3)]
    cfg = DetectorConfig(false_alarm_budget=0.0)
    base = detect(X, cls, cfg)
    assert len(base[base["declared"] == 1]) == 2
    for gain, offset in ((0.5, 0.1), (1.1, -0.1), (0.25, 0.7)):
        Y = (gain * X + offset).astype(np.float32)
        assert 0.0 <= Y.min() and Y.max() <= 1.0
        got = detect(Y, cls, cfg)
        assert len(got) == len(base)
        for f in ("row", "col", "class_id", "declared"):
            assert np.array_equal(got[f], base[f]), f
        for f in ("z1", "z2", "score"):
            assert np.allclose(got[f], base[f], atol=2e-3), f


def test_a_dark_target_is_found_by_the_default_polarity_and_has_the_same_scores_as_its_negative():
    rng = np.random.default_rng(5)
    X = (0.7 + 0.03 * rng.standard_normal((80, 80))).clip(0, 1).astype(np.float32)
    paste(X, disk_mask(7), 40, 40, 0.2)
    cls = [ClassTemplates(0, "disk", [Template(disk_mask(7), 0.0, (0.0, 0.0))], t1=0.5, t2=0.3)]
    dark = detect(X, cls, DetectorConfig())
    assert dark[0]["declared"] == 1 and dark[0]["polarity"] == 1
    assert (dark[0]["row"], dark[0]["col"]) == (40, 40)
    bright = detect(np.float32(1) - X, cls, DetectorConfig())
    assert bright[0]["polarity"] == 0 and bright[0]["z1"] == pytest.approx(dark[0]["z1"], abs=1e-4)
    assert bright[0]["z2"] == pytest.approx(dark[0]["z2"], abs=1e-6)
    assert not detect(X, cls, DetectorConfig(polarity="bright"))["declared"].any()


def test_a_dark_target_s_shadow_in_its_surround_is_allowed_for_by_dark_t2_allowance():
    """A dark disk with its cast shadow (as dark) beside it: z2 sees the shadow as target-like
    surround. Between T2 - dark_t2_allowance and T2 it is declared with the allowance, not
    without; the same scene inverted (a bright target, its bright 'shadow') is not: the
    allowance is the dark polarity's only."""
    rng = np.random.default_rng(7)
    X = (0.7 + 0.02 * rng.standard_normal((80, 80))).clip(0, 1).astype(np.float32)
    paste(X, disk_mask(7), 40, 40, 0.2)
    X[36:45, 48:54] = 0.2                                 # the shadow, joined to the disk's right
    cls = [ClassTemplates(0, "disk", [Template(disk_mask(7), 0.0, (0.0, 0.0))], t1=0.5, t2=0.3)]
    z2 = float(detect(X, cls, DetectorConfig(false_alarm_budget=0.0))[0]["z2"])
    assert 0.5 < z2 < 0.95
    cls[0] = ClassTemplates(0, "disk", cls[0].templates, t1=0.5, t2=z2 + 0.04)
    for allowance, want in ((0.0, 0), (0.05, 1)):
        cfg = DetectorConfig(false_alarm_budget=0.0, dark_t2_allowance=allowance)
        dark = detect(X, cls, cfg)
        assert dark[0]["polarity"] == 1 and dark[0]["declared"] == want
        bright = detect(np.float32(1) - X, cls, cfg)
        assert bright[0]["polarity"] == 0 and bright[0]["declared"] == 0
    with pytest.raises(ValueError, match="dark_t2_allowance"):
        DetectorConfig(dark_t2_allowance=1.5)


def test_second_metric_sees_a_stripe_through_the_surround_and_a_half_filled_disk():
    inside_full = np.full(100, 0.9)
    clean = np.full(140, 0.2)
    assert contrast.second_metric(inside_full, clean, dark=False) == 1.0
    striped = clean.copy()
    striped[:56] = 0.9                                   # 40 % of the surround as bright as the target
    assert contrast.second_metric(inside_full, striped, dark=False) == pytest.approx(0.6)
    half = inside_full.copy()
    half[:50] = 0.2                                      # a stripe narrower than the disk: half of it dark
    assert contrast.second_metric(half, clean, dark=False) <= 0.5
    assert contrast.second_metric(inside_full, clean, dark=True) == 0.0       # no dark target there
    # the unseen part of a surround counts as undecided, neither clean nor cluttered
    assert contrast.second_metric(inside_full, clean, dark=False, seen=0.4) == pytest.approx(0.4 + 0.5 * 0.6)


def _z2_by_numpy(inside, surround, dark, seen):
    """z2 spelt out with numpy: the split at the midpoint of the inside's mean and the surround's
    median, the pixels compared with it as numpy compares a float32 array with a Python float."""
    if inside.size == 0:
        q = 0.0
    elif surround.size == 0:
        q = 1.0
    else:
        mu_in, background = float(inside.mean(dtype=np.float64)), float(np.median(surround))
        mid = 0.5 * (mu_in + background)
        if dark:
            clean, filled = np.mean(surround > mid), np.mean(inside <= mid)
        else:
            clean, filled = np.mean(surround < mid), np.mean(inside >= mid)
        q = 0.0 if (mu_in <= background) != dark else float(min(clean, filled))
    return seen * q + 0.5 * (1.0 - seen)


@pytest.mark.parametrize("dark", [False, True])
def test_a_window_s_second_metric_is_that_of_its_inside_and_surround_pixels(dark):
    """window_second_metric (the window's pixels gathered and judged in one compiled pass) gives
    the z2 of window_pixels' inside and surround: inside the image and where its border cuts the
    window, with and without a top region, on values quantised to tenths (many pixels equal to
    the surround's median), with surrounds of an odd and an even pixel count."""
    rng = np.random.default_rng(3)
    X = (np.round(rng.uniform(0.3, 0.6, (60, 70)) * 10) / 10).astype(np.float32)
    mask = disk_mask(4)
    X[20:29, 30:39][mask > 0] = 0.9 if not dark else 0.1
    top = np.zeros_like(mask)
    top[:5] = mask[:5]
    centre = (4, 4)
    for row, col in ((24, 34), (2, 34), (24, 68), (58, 1), (24, 35)):
        for lit in (None, top):
            for margin in (3, 4):
                got = contrast.window_second_metric(X, mask, centre, margin, row, col, dark, lit)
                inside, surround, seen = contrast.window_pixels(X, mask, centre, margin, row, col, lit)
                assert got == (_z2_by_numpy(inside, surround, dark, seen), seen)
                wide = inside.astype(np.float64) + 1e-9, surround.astype(np.float64)      # float64 values stay float64
                assert contrast.second_metric(*wide, dark, seen) == _z2_by_numpy(*wide, dark, seen)
    # the contrasting disk is judged clean and filled; a window on plain ground is not
    assert contrast.window_second_metric(X, mask, centre, 4, 24, 34, dark)[0] == 1.0
    assert contrast.window_second_metric(X, mask, centre, 4, 45, 12, dark)[0] < 0.8


def _enclosure_at(X, mask, row, col, margin=4, dark=False):
    from test_detect_support import window_centre
    anchor = window_centre(*mask.shape)
    return contrast.enclosure(X, contrast.sector_map(mask, anchor, margin), anchor, margin, row, col, dark)


def test_enclosure_is_the_least_contrasting_side_of_the_surround_as_a_share_of_the_whole():
    square = rectangle_mask(11, 11, 0.0)
    X = np.full((60, 60), 0.2, np.float32)
    paste(X, square, 30, 30, 0.8)
    assert _enclosure_at(X, square, 30, 30) == pytest.approx(0.99)          # every side dark: clipped
    assert _enclosure_at(np.float32(1) - X, square, 30, 30, dark=True) == pytest.approx(0.99)
    assert _enclosure_at(X, square, 30, 30, dark=True) == 0.0               # no dark target there
    bar = X.copy()                                        # the square is the end of a bar, going off
    u, v = np.mgrid[0:60, 0:60] - 30.0                    # along the middle of one sector
    along = np.cos(np.pi / 8) * v + np.sin(np.pi / 8) * u
    bar[(along >= 0) & (np.abs(np.cos(np.pi / 8) * u - np.sin(np.pi / 8) * v) <= 5.5)] = 0.8
    e = _enclosure_at(bar, square, 30, 30)
    assert -0.2 < e < 0.2
    assert contrast.enclosure_factor(e) < 0.95
    shadow = X.copy()
    shadow[25:36, 36:42] = 0.05                           # a darker cast shadow on one side: more contrast
    assert _enclosure_at(shadow, square, 30, 30) > 0.9
    assert contrast.enclosure_factor(_enclosure_at(shadow, square, 30, 30)) == 1.0
    # a sector left with too few pixels inside the image is not judged
    edge = np.full((60, 60), 0.2, np.float32)
    paste(edge, square, 30, 5, 0.8)
    assert _enclosure_at(edge, square, 30, 5) == pytest.approx(0.99)
    assert contrast.enclosure_factor(contrast.ENCLOSURE_FLOOR) == 1.0
    assert contrast.enclosure_factor(-1.0) == 0.0


def test_with_its_shadow_s_side_left_out_a_dark_target_fits_its_own_silhouette_best():
    """A dark disk of radius 6 with its cast shadow, as dark and as wide, joined to it on one side
    (blurred by the optics): z1 (the one-region fit over the whole window) favours a disk of
    radius 8, which takes in part of the shadow; the open-side fit (the least contrasting sector
    left out) favours the own silhouette."""
    from scipy.ndimage import gaussian_filter
    from test_detect_support import window_centre
    rng = np.random.default_rng(9)
    X = (0.75 + 0.01 * rng.standard_normal((80, 80))).astype(np.float32)
    own, larger = disk_mask(6), disk_mask(8)
    paste(X, own, 40, 40, 0.15)
    X[34:47, 40:49] = 0.15                                # the shadow, to the right
    X = gaussian_filter(X, 1.0).astype(np.float32)
    fits = {}
    for name, mask in (("own", own), ("larger", larger)):
        anchor, margin = window_centre(*mask.shape), 5
        e, open_fit = contrast.sector_fits(X, contrast.sector_map(mask, anchor, margin), anchor, margin, 40, 40, True)
        J, K = mask.shape
        win = X[40 - anchor[0] - margin:40 - anchor[0] - margin + J + 2 * margin,
                40 - anchor[1] - margin:40 - anchor[1] - margin + K + 2 * margin].astype(np.float64)
        z1 = -np.corrcoef(win.ravel(), (np.pad(mask, margin) > 0).ravel().astype(np.float64))[0, 1]
        fits[name] = (z1, open_fit, e)
    assert fits["larger"][0] > fits["own"][0] + 0.02     # z1: the larger silhouette
    assert fits["own"][1] > fits["larger"][1]            # the open side: the own
    assert fits["own"][2] < 0.9                          # the shadow's side encloses it least


def test_the_end_of_a_bar_is_scored_down_by_its_enclosure_and_a_box_is_not():
    """A square box, and the square end of a bright bar: the bar end still fits the box's
    silhouette (z1, z2 about 0.75), but has no contrast where the bar goes on, so its score is
    its dual statistic times the enclosure's factor; the box keeps its whole dual statistic."""
    rng = np.random.default_rng(8)
    X = (0.2 + 0.02 * rng.standard_normal((80, 160))).clip(0, 1).astype(np.float32)
    box = Template(rectangle_mask(12, 12, 0.0), 0.0, (0.0, 0.0))
    paste(X, box.mask, 40, 40, 0.8)
    paste(X, box.mask, 40, 110, 0.8)
    u, v = np.mgrid[0:80, 0:160] - np.array([40.0, 110.0])[:, None, None]
    along = np.cos(np.pi / 8) * v + np.sin(np.pi / 8) * u       # along the middle of one sector
    X[(along >= 0) & (np.abs(np.cos(np.pi / 8) * u - np.sin(np.pi / 8) * v) <= 6)] = 0.8
    cls = [ClassTemplates(0, "box", [box], t1=0.5, t2=0.3)]
    cfg = DetectorConfig(false_alarm_budget=0.0, polarity="bright")
    got = detect(X, cls, cfg)
    square = got[(got["row"] == 40) & (got["col"] == 40)][0]
    end = got[(got["row"] == 40) & (got["col"] == 110)][0]
    assert end["z1"] > 0.7 and end["z2"] > 0.7
    dual = lambda c: cfg.a * float(c["z1"]) + (1 - cfg.a) * float(c["z2"])
    assert square["score"] == pytest.approx(dual(square), rel=1e-5)
    assert end["score"] / dual(end) < 0.85


def test_a_candidate_whose_surround_is_mostly_outside_the_image_is_not_declared():
    rng = np.random.default_rng(6)
    X = (0.2 + 0.02 * rng.standard_normal((60, 60))).clip(0, 1).astype(np.float32)
    box = Template(rectangle_mask(14, 14, 0.0), 0.0, (0.0, 0.0))
    paste(X, box.mask, 30, 30, 0.8)                       # inside
    paste(X, box.mask, 2, 30, 0.8)                        # cut by the top border at its middle
    cls = [ClassTemplates(0, "box", [box], t1=0.5, t2=0.3)]
    got = detect(X, cls, DetectorConfig(min_surround_inside=0.7, false_alarm_budget=0.0))
    by_row = {int(round(r)): d for r, d in zip(got["row"], got["declared"])}
    assert by_row[30] == 1 and 2 in by_row and by_row[2] == 0
    lenient = detect(X, cls, DetectorConfig(min_surround_inside=0.3, false_alarm_budget=0.0))
    assert lenient[lenient["row"] == 2]["declared"].all()
    whole, cut = (lenient[lenient["row"] == r][0] for r in (30, 2))
    assert cut["score"] < whole["score"]                 # less evidence, honestly scored lower


def test_the_budget_declares_what_stands_out_of_its_textured_background():
    """Smooth ground texture at the target's scale holds blobs a box template fits (z1 >= t1): the
    thresholds alone declare them; the budget declares only what stands out of the ground's own
    contrast spread (the three boxes), whatever the texture's amplitude."""
    box = Template(rectangle_mask(12, 12, 0.0), 0.0, (0.0, 0.0))
    cls = [ClassTemplates(0, "box", [box], t1=0.5, t2=0.3)]
    for amplitude in (0.03, 0.08):
        rng = np.random.default_rng(7)
        X = textured_ground((200, 200), rng, mean=0.4, std=amplitude, noise=amplitude / 4, smooth=4.0)
        for r, c in ((40, 40), (40, 150), (150, 90)):
            paste(X, box.mask, r, c, 0.4 + 5 * amplitude)
        X = np.clip(X, 0, 1).astype(np.float32)
        got = detect(X, cls, DetectorConfig(false_alarm_budget=0.05, polarity="bright"))
        declared = {(int(r), int(c)) for r, c in zip(got["row"][got["declared"] == 1], got["col"][got["declared"] == 1])}
        assert declared == {(40, 40), (40, 150), (150, 90)}, (amplitude, declared)
        loose = detect(X, cls, DetectorConfig(false_alarm_budget=0.0, polarity="bright"))
        assert loose["declared"].sum() > 3, amplitude
    # expected false alarms fall as the contrast grows, by the tail model
    bg = contrast.Background(centre=0.0, scale=0.01, trials=1000.0)
    e = bg.expected_false_alarms(np.array([0.03, 0.06, 0.09]), 0)
    assert e[0] > e[1] > e[2] and e[1] / e[2] == pytest.approx(np.exp(3 / contrast.TAIL_SCALE))
    assert bg.expected_false_alarms(np.array([-0.09]), 1)[0] == pytest.approx(e[2])   # dark: the mirror
