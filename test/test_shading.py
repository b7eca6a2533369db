"""Class decisions by shading (atr_ros.core.silhouette.Surface / surface_normals,
atr_ros.core.contrast.shaded_fit, atr_ros.core.detect.settle_by_shading): a template's surface
normals from the mesh, how much of a window a class's shaded surface explains, and the place
going to the class whose shading explains it clearly better."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import ndimage

from atr_ros.core import contrast, search
from atr_ros.core.camera import CameraPose, PinholeCamera
from atr_ros.core.detect import DetectorConfig, class_posterior, compete, competition_rank, rivals, \
    settle_by_evidence, settle_classes, shaded_evidence
from atr_ros.core.models import build_model
from atr_ros.core.silhouette import RenderModel, render_silhouettes, window_centre
from atr_ros.core.types import CANDIDATE_DTYPE

CAMERA = PinholeCamera.from_fov(320, 240, 60.0)


def one_template(spec, depression=70.0, yaw=0.3, at=(1.0, -0.5, 0.0)):
    model = build_model(spec)
    pose = CameraPose.looking_down([0.0, -8.0, 30.0], depression)
    t = render_silhouettes(RenderModel.from_model(model), CAMERA, pose, np.array(at), [yaw])[0]
    return model, pose, t


def pixel_rays(t, pose, at):
    """World rays through the template's pixel centres, from the template's offset."""
    uv_g = CAMERA.project(pose.world_to_camera(np.array([at]))[0])[0][0]
    wr, wc = window_centre(t.mask.shape)
    row0, col0 = round(uv_g[1] - t.offset[0]) - wr, round(uv_g[0] - t.offset[1]) - wc
    rr, cc = np.nonzero(t.mask > 0)
    d = CAMERA.rays(np.stack([col0 + cc, row0 + rr], 1).astype(float)) @ pose.R.T
    return rr, cc, d


def test_a_sphere_s_normals_point_from_its_centre_to_where_each_pixel_s_ray_meets_it():
    at = (1.0, -0.5, 0.0)
    r = 1.5
    _, pose, t = one_template({"name": "ball", "shape": "sphere", "radius": r}, at=at)
    assert not t.surface.normals.flags.writeable and t.surface.normals.shape == t.mask.shape + (3,)
    n = t.surface.normals @ pose.R.T                     # optical frame -> world
    rr, cc, d = pixel_rays(t, pose, at)
    centre = np.array(at) + [0.0, 0.0, r]
    # the ray's first meeting with the true sphere
    oc = pose.t - centre
    b = d @ oc
    disc = b * b - (oc @ oc - r * r)
    seen = disc > 0
    hit = pose.t + d * (-b - np.sqrt(np.where(seen, disc, 0)))[:, None]
    true = (hit - centre) / r
    got = n[rr, cc]
    found = np.linalg.norm(got, axis=1) > 0
    assert found.mean() > 0.95                           # the rim's half-covered pixels may miss
    cos = np.sum(got[found & seen] * true[found & seen], axis=1)
    assert np.median(cos) > 0.998 and np.quantile(cos, 0.05) > 0.99  # flat facets of an icosphere
    # outside the silhouette there is no surface
    assert not np.any(n[t.mask == 0])


def test_a_box_shows_its_top_and_two_sides_and_each_normal_is_a_face_s():
    _, pose, t = one_template({"name": "crate", "shape": "box", "size": [3.0, 2.0, 1.5]}, depression=55.0,
                              yaw=0.6)
    n = (t.surface.normals @ pose.R.T)[t.mask > 0]
    n = n[np.linalg.norm(n, axis=1) > 0]
    faces = np.unique(np.round(n, 6), axis=0)
    assert len(faces) == 3                              # the top and the two sides facing the camera
    assert np.any(np.isclose(faces[:, 2], 1.0))         # the top faces up
    c, s = math.cos(0.6), math.sin(0.6)
    sides = faces[~np.isclose(faces[:, 2], 1.0)]
    for f in sides:                                     # a side's normal: the box's axes turned by the yaw
        assert f[2] == pytest.approx(0.0, abs=1e-6)
        assert max(abs(f[0] * c + f[1] * s), abs(-f[0] * s + f[1] * c)) == pytest.approx(1.0, abs=1e-6)
    # computed once, then the same array
    assert t.surface.normals is t.surface.normals


def shaded_image(t, light, albedo=0.5, ground=0.2, size=(60, 60), at=(30, 30), noise=0.0, seed=0):
    """A window with the template's surface lit by `light` (optical frame, unclamped Lambertian)."""
    X = np.full(size, ground)
    J, K = t.mask.shape
    wr, wc = window_centre((J, K))
    r0, c0 = at[0] - wr, at[1] - wc
    shade = albedo + t.surface.normals @ np.asarray(light)
    X[r0:r0 + J, c0:c0 + K] = np.where(t.mask > 0, shade, X[r0:r0 + J, c0:c0 + K])
    if noise:
        X = X + np.random.default_rng(seed).normal(0, noise, X.shape)
    return X


def test_a_lit_sphere_is_explained_by_its_shading_and_not_by_its_silhouette_alone():
    _, pose, t = one_template({"name": "ball", "shape": "sphere", "radius": 1.5}, depression=90.0)
    J, K = t.mask.shape
    anchor = window_centre((J, K))
    light = np.array([0.25, -0.15, -0.2])                # from the upper left, towards the camera
    X = shaded_image(t, light, noise=0.002)
    lit = contrast.shaded_fit(X, t.mask, t.surface.normals, anchor, 3, 30, 30)
    flat = contrast.shaded_fit(X, t.mask, np.zeros_like(t.surface.normals), anchor, 3, 30, 30)
    assert lit > 0.99 and flat < 0.9                    # the silhouette alone misses the shading
    # contrast-invariant, like z1: gain and offset change nothing
    assert contrast.shaded_fit(0.3 * X + 0.4, t.mask, t.surface.normals, anchor, 3, 30, 30) == pytest.approx(lit)
    # a window part outside the image is fitted on the pixels inside it
    part = contrast.shaded_fit(X, t.mask, t.surface.normals, anchor, 3, 30, 30 + 30 - 4)
    assert 0.0 <= part <= 1.0
    # a flat window explains nothing
    assert contrast.shaded_fit(np.full((60, 60), 0.5), t.mask, t.surface.normals, anchor, 3, 30, 30) == 0.0
    # one template's regressors serve all its windows, inside the image and cut by its border
    model = contrast.shaded_model(t.mask, t.surface.normals, 3)
    for col in (56, 30, 58, 31):
        assert contrast.shaded_fit_of(X, model, anchor, 3, 30, col, 2) == \
            contrast.shaded_fit(X, t.mask, t.surface.normals, anchor, 3, 30, col, 2)




def test_a_surround_that_darkens_towards_one_side_is_the_plane_s_not_the_target_s():
    """A light gradient (or a cast shadow's side) across the window is explained by the
    surround's plane, for every class alike: the lit sphere's fit stays whole, and a flat
    disk's stays as poor as on a level surround."""
    _, pose, t = one_template({"name": "ball", "shape": "sphere", "radius": 1.5}, depression=90.0)
    J, K = t.mask.shape
    anchor = window_centre((J, K))
    light = np.array([0.25, -0.15, -0.2])
    X = shaded_image(t, light, noise=0.002)
    ramp = 0.004 * (np.arange(60)[None, :] - 30.0)               # brighter to the right
    outside = np.ones((60, 60), bool)
    r0, c0 = 30 - anchor[0], 30 - anchor[1]
    outside[r0:r0 + J, c0:c0 + K] = t.mask <= 0
    tilted = X + np.where(outside, ramp, 0.0)
    lit = contrast.shaded_fit(X, t.mask, t.surface.normals, anchor, 3, 30, 30)
    assert contrast.shaded_fit(tilted, t.mask, t.surface.normals, anchor, 3, 30, 30) == pytest.approx(lit, abs=2e-3)
    flat = np.zeros_like(t.surface.normals)
    assert contrast.shaded_fit(tilted, t.mask, flat, anchor, 3, 30, 30) < 0.9

def test_the_shaded_fit_settles_where_the_surface_explains_the_window_best():
    """With a reach, the fit is the best over the window centres around the given one: every
    one of them fitted on its own gives the same best, inside the image and at its border."""
    _, pose, t = one_template({"name": "ball", "shape": "sphere", "radius": 1.5}, depression=90.0)
    J, K = t.mask.shape
    anchor = window_centre((J, K))
    X = shaded_image(t, np.array([0.25, -0.15, -0.2]), noise=0.01, seed=4)
    for row, col in ((30, 30), (31, 28), (28, 33), (30, 30 + 30 - 4)):       # the last reaches past the image
        each = [contrast.shaded_fit(X, t.mask, t.surface.normals, anchor, 3, row + dr, col + dc)
                for dr in range(-2, 3) for dc in range(-2, 3)]
        best = contrast.shaded_fit(X, t.mask, t.surface.normals, anchor, 3, row, col, reach=2)
        assert best == pytest.approx(max(each), abs=1e-12)
    # off the sphere by 2 pixels, the reach finds it where a single fit does not
    off = contrast.shaded_fit(X, t.mask, t.surface.normals, anchor, 3, 32, 31)
    assert contrast.shaded_fit(X, t.mask, t.surface.normals, anchor, 3, 32, 31, reach=2) > max(off, 0.99)
    assert contrast.shaded_fit(np.full((60, 60), 0.5), t.mask, t.surface.normals, anchor, 3, 30, 30, reach=2) == 0.0

def candidates(rows):
    """Candidate records from (row, col, class_id, z1) tuples (bright, declared), gates J + K = 20."""
    c = np.zeros(len(rows), CANDIDATE_DTYPE)
    for k, (r, q, cls, z1) in enumerate(rows):
        c[k]["row"], c[k]["col"], c[k]["class_id"], c[k]["z1"], c[k]["score"] = r, q, cls, z1, z1
        c[k]["declared"] = 1
    return c, np.full(len(rows), 20.0)


def test_the_class_of_the_larger_evidence_takes_the_place_and_the_posterior_weighs_it():
    # a cylinder (z1 0.91) wins the fit over a sphere (0.90) at one place; a box far away
    c, g = candidates([(50, 50, 2, 0.91), (51, 50, 1, 0.90), (120, 120, 0, 0.8)])
    keep = compete(c, g, 0.5, competition_rank(c, 0.7, "fit"), declared_first=False)
    assert keep.tolist() == [True, False, True]
    assert rivals(c, g, 0.5, 0) == {1: 1} and rivals(c, g, 0.5, 2) == {}
    # the sphere's shading explains the window 0.10 better: evidence 0.90 + 0.2 x 0.90 > 0.91 + 0.2 x 0.80
    fits = {0: 0.80, 1: 0.90, 2: 0.5}.get
    ev = shaded_evidence(c, fits, 0.2)
    own, others = ev(0, {1: 1})
    assert own == pytest.approx(0.91 + 0.16) and others == {1: pytest.approx(0.90 + 0.18)}
    new = settle_by_evidence(c, g, 0.5, keep, ev)
    assert new.tolist() == [False, True, True]
    p = class_posterior(c, g, 0.5, new, 0.01, ev)
    assert p[0] == pytest.approx(1.0 / (1.0 + math.exp(-0.01 / 0.01)), abs=1e-5)   # the lead of 0.01
    assert class_posterior(c, g, 0.5, new, 0.01)[0] < 0.5                # by z1 alone the cylinder's
    # a smaller lead in shading leaves the fit's decision
    ev = shaded_evidence(c, {0: 0.80, 1: 0.84}.get, 0.2)
    assert settle_by_evidence(c, g, 0.5, keep, ev).tolist() == keep.tolist()
    # a template without a surface (NaN) leaves the place to z1 alone
    ev = shaded_evidence(c, {0: 0.8, 1: float("nan")}.get, 0.2)
    assert ev(0, {1: 1}) == (pytest.approx(0.91), {1: pytest.approx(0.90)})
    assert settle_by_evidence(c, g, 0.5, keep, ev).tolist() == keep.tolist()


class _Fits:
    """Shaded fits by candidate and the IoU of every two candidates' silhouettes (`ShadedFits`'
    two calls)."""

    def __init__(self, fits, iou):
        self.fits, self.iou = fits, iou

    def __call__(self, i):
        return self.fits[i]

    def overlap(self, i, j):
        return self.iou


def test_a_gap_in_z1_counts_as_far_as_the_two_silhouettes_differ():
    # the cylinder fits the place 0.05 better (z1), the sphere's shading 0.03 better (weight 0.7)
    c, g = candidates([(50, 50, 2, 0.88), (51, 50, 1, 0.83)])
    keep = compete(c, g, 0.5, competition_rank(c, 0.7, "fit"), declared_first=False)
    fits = {0: 0.878, 1: 0.937}
    # silhouettes that nearly coincide (IoU 0.9): 2 x 0.1 of the gap counts, and shading decides
    ev = shaded_evidence(c, _Fits(fits, 0.9), 0.7)
    own, others = ev(0, {1: 1})
    assert own == pytest.approx(0.88 + 0.7 * 0.878)
    assert others[1] == pytest.approx(0.88 + 0.2 * (0.83 - 0.88) + 0.7 * 0.937)
    assert settle_by_evidence(c, g, 0.5, keep, ev).tolist() == [False, True]
    # silhouettes that differ (IoU under 1 - 1 / SILHOUETTE_GAP_GAIN): the whole gap, z1 decides
    ev = shaded_evidence(c, _Fits(fits, 0.4), 0.7)
    assert ev(0, {1: 1})[1][1] == pytest.approx(0.83 + 0.7 * 0.937)
    assert settle_by_evidence(c, g, 0.5, keep, ev).tolist() == keep.tolist() == [True, False]
    # without overlaps (fits as a plain function) the gap counts whole, as before
    assert settle_by_evidence(c, g, 0.5, keep, shaded_evidence(c, fits.get, 0.7)).tolist() == [True, False]
    # the posterior of a place whose silhouettes coincide says the class is unsure
    new = settle_by_evidence(c, g, 0.5, keep, shaded_evidence(c, _Fits(fits, 0.9), 0.7))
    p = class_posterior(c, g, 0.5, new, 0.01, shaded_evidence(c, _Fits(fits, 0.9), 0.7))
    assert 0.5 < p[0] < 0.99


def test_the_iou_of_two_placed_silhouettes():
    yy, xx = np.mgrid[:21, :21] - 10
    disk = (yy ** 2 + xx ** 2 <= 10 ** 2)
    small = (yy ** 2 + xx ** 2 <= 9 ** 2)
    assert search.mask_iou((disk, (10, 10), (40, 40)), (disk, (10, 10), (40, 40))) == 1.0
    assert search.mask_iou((disk, (10, 10), (40, 40)), (disk, (10, 10), (40, 70))) == 0.0
    assert search.mask_iou((disk, (10, 10), (40, 40)), (small, (10, 10), (40, 40))) == \
        pytest.approx(small.sum() / disk.sum())
    # the same disk one pixel lower: the rows it leaves and gains
    shifted = search.mask_iou((disk, (10, 10), (40, 40)), (disk, (10, 10), (41, 40)))
    both = (disk[1:] & disk[:-1]).sum()
    assert shifted == pytest.approx(both / (2 * disk.sum() - both))
    # a mask's centre element is where it lies: the same silhouette given from another centre
    assert search.mask_iou((disk, (10, 10), (40, 40)), (disk, (0, 0), (30, 30))) == 1.0


def test_settle_classes_weighs_shading_only_for_the_contrast_statistic_and_a_weight_above_zero():
    c, g = candidates([(50, 50, 2, 0.91), (51, 50, 1, 0.90)])
    fits = {0: 0.80, 1: 0.95}.get
    assert settle_classes(c, g, DetectorConfig(shading_weight=0.2), fits)["class_id"].tolist() == [1]
    for config in (DetectorConfig(shading_weight=0.0), DetectorConfig(statistic="thesis", shading_weight=0.2)):
        assert settle_classes(c, g, config, fits)["class_id"].tolist() == [2]
    # without shaded fits (the thesis statistic's path, templates made by hand) z1 decides
    assert settle_classes(c, g, DetectorConfig(), None)["class_id"].tolist() == [2]
    for bad in (-0.1, 11.0, float("nan")):
        with pytest.raises(ValueError, match="shading_weight"):
            DetectorConfig(shading_weight=bad)


def test_rendered_spheres_seen_from_above_are_named_by_their_shading():
    """End to end on the simulator's Lambertian renderer: two spheres and two slightly smaller
    upright cylinders at nadir under a 60 degree sun from four azimuths. The silhouette fit alone
    names the spheres cylinders (the dark limb leaves a smaller bright disk); with the shaded fit
    the spheres' shading names most of them, and no cylinder is lost."""
    from test_detector_support import named_at_nadir

    named = {weight: named_at_nadir({"shading_weight": weight}, (0.0, 90.0, 200.0, 300.0)) for weight in (0.0, 0.2)}
    assert named[0.2]["cylinder"] == named[0.0]["cylinder"] == 8
    assert named[0.2]["sphere"] >= 4 and named[0.2]["sphere"] > named[0.0]["sphere"]


@pytest.mark.parametrize("blur", [0.6, 1.0, 1.4])
def test_a_blurred_flat_disk_is_fitted_by_the_flat_top_not_by_a_sphere(blur, monkeypatch):
    """The optics soften every outline; a sphere's normals (n_z falling to its limb) would explain
    that softening of a flat disk (a cylinder seen from above) better than the flat top does,
    unless the fit carries the blur as a term of its own (contrast.OUTLINE_BLUR_PX)."""
    size = 25
    yy, xx = np.mgrid[:size, :size] - (size - 1) / 2
    top = (yy ** 2 + xx ** 2 <= 81).astype(np.float64)             # radius 9 px
    flat = np.zeros((size, size, 3), np.float32)
    flat[..., 2] = top
    sphere = (yy ** 2 + xx ** 2 <= 10.4 ** 2).astype(np.float64)    # a sphere of radius 10.4 px
    nz = np.sqrt(np.clip(1 - (yy ** 2 + xx ** 2) / 10.4 ** 2, 0, 1))
    normals = (np.stack([xx / 10.4, yy / 10.4, nz], -1) * sphere[..., None]).astype(np.float32)
    X = np.full((120, 120), 0.3)
    X[48:48 + size, 48:48 + size] += 0.5 * top
    X = (ndimage.gaussian_filter(X, blur) + np.random.default_rng(3).normal(0, 0.01, X.shape)).astype(np.float32)

    def fits():
        return [contrast.shaded_fit(X, mask, n, (12, 12), 5, 60, 60, 2) for mask, n in ((top, flat), (sphere, normals))]
    flat_fit, sphere_fit = fits()
    assert flat_fit > sphere_fit
    if blur >= 1.0:     # without the blur term the sphere wins
        monkeypatch.setattr(contrast, "OUTLINE_BLUR_PX", 1e-9)
        flat_fit, sphere_fit = fits()
        assert sphere_fit > flat_fit


def sphere_silhouette(size: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """A disk of `radius` px centred in a size x size box and a sphere's unit normals over it
    (zero outside), as a template's mask and surface normals."""
    yy, xx = np.mgrid[:size, :size] - (size - 1) / 2
    sphere = (yy ** 2 + xx ** 2 <= radius ** 2).astype(np.float64)
    nz = np.sqrt(np.clip(1 - (yy ** 2 + xx ** 2) / radius ** 2, 0, 1))
    return sphere, (np.stack([xx / radius, yy / radius, nz], -1) * sphere[..., None]).astype(np.float32)


@pytest.mark.parametrize("shift", [5, 7, 9])
def test_a_dark_disk_s_joined_shadow_is_left_out_of_the_shaded_fit(shift):
    """A dark flat disk (an upright cylinder's top from above) with its cast shadow joined to
    one side: a larger sphere's silhouette takes in part of the shadow, and over the whole window
    its fit is the better one. The second pass without the surround's worst-explained pixels
    (contrast.SHADED_TRIM) leaves the shadow out, and the flat top fits best."""
    size, radius = 25, 10.4
    yy, xx = np.mgrid[:size, :size] - (size - 1) / 2
    top = (yy ** 2 + xx ** 2 <= 81).astype(np.float64)             # radius 9 px
    flat = np.zeros((size, size, 3), np.float32)
    flat[..., 2] = top
    sphere, normals = sphere_silhouette(size, radius)
    rr, cc = np.mgrid[:120, :120]
    X = np.full((120, 120), 0.7)
    X[(rr - 60) ** 2 + (cc - 60 - shift) ** 2 <= 81] -= 0.25       # the shadow, offset to the right
    X[(rr - 60) ** 2 + (cc - 60) ** 2 <= 81] = 0.15                 # the dark top over it
    X = (ndimage.gaussian_filter(X, 1.0) + np.random.default_rng(3).normal(0, 0.01, X.shape)).astype(np.float32)

    def fits(trim):
        return [contrast.shaded_fit(X, mask, n, (12, 12), 5, 60, 60, 2, trim) for mask, n in ((top, flat), (sphere, normals))]
    flat_fit, sphere_fit = fits(0.0)
    assert sphere_fit > flat_fit
    flat_fit, sphere_fit = fits(contrast.SHADED_TRIM)
    assert flat_fit > sphere_fit > 0.9
    # without the shadow the trimmed fit is about the plain one: it drops noise, not the target
    clean = np.where((rr - 60) ** 2 + (cc - 60) ** 2 <= 81, 0.15, 0.7)
    clean = (ndimage.gaussian_filter(clean, 1.0) + np.random.default_rng(3).normal(0, 0.01, X.shape)).astype(np.float32)
    plain = contrast.shaded_fit(clean, top, flat, (12, 12), 5, 60, 60, 2)
    assert contrast.shaded_fit(clean, top, flat, (12, 12), 5, 60, 60, 2, contrast.SHADED_TRIM) == \
        pytest.approx(plain, abs=2e-3)
    # at the image's border the second pass fits the seen pixels only
    cut = contrast.shaded_fit(X[:, :70], top, flat, (12, 12), 5, 60, 60, 2, contrast.SHADED_TRIM)
    assert 0.9 < cut <= 1.0
    # a flat window explains nothing, trimmed or not
    assert contrast.shaded_fit(np.full((120, 120), 0.5), top, flat, (12, 12), 5, 60, 60, 2, 0.25) == 0.0


def _trimmed_by_least_squares(X, model, anchor, margin, row, col, trim):
    """The shaded fit's two passes spelt out: the seen pixels fitted by least squares, the
    surround's `trim` share of the largest residuals left out (a stable sort: ties in pixel
    order), fitted again; R^2 of the second fit."""
    k, H, W = model.shape
    r0, c0 = row - anchor[0] - margin, col - anchor[1] - margin
    rr, cc = np.mgrid[r0:r0 + H, c0:c0 + W]
    seen = ((rr >= 0) & (rr < X.shape[0]) & (cc >= 0) & (cc < X.shape[1])).ravel()
    A = model.A.T[seen]
    x = X[np.clip(rr, 0, X.shape[0] - 1), np.clip(cc, 0, X.shape[1] - 1)].ravel()[seen].astype(np.float64)

    def fit(use):
        D, y = A[use] - A[use].mean(axis=0), x[use] - x[use].mean()
        coef = np.linalg.lstsq(D, y, rcond=None)[0]
        return 1.0 - np.sum((y - D @ coef) ** 2) / np.sum(y ** 2), coef, A[use].mean(axis=0), x[use].mean()

    _, coef, am, xm = fit(np.ones(len(x), bool))
    surround = np.flatnonzero(A[:, 0] == 0)
    worst = np.abs(x[surround] - xm - (A[surround] - am) @ coef)
    use = np.ones(len(x), bool)
    use[surround[np.argsort(-worst, kind="stable")[:int(trim * len(surround))]]] = False
    return fit(use)[0]


def test_the_fits_inside_the_image_are_least_squares_fits_at_every_centre_of_the_reach():
    """The compiled fits of the windows within the reach (every window inside the image: sums
    and right-hand sides read from the frame, one eigen-decomposition of the template's normal
    equations) give each window's R^2 of plain least squares, and the border path's fits
    (normal equations window by window, from the integral images) agree where it is asked for
    windows inside the image; the best and its offset follow."""
    radius, margin, reach = 10.4, 6, 2
    sphere, normals = sphere_silhouette(25, radius)
    model = contrast.shaded_model(sphere, normals, margin)
    k, H, W = model.shape
    rng = np.random.default_rng(5)
    rr, cc = np.mgrid[:120, :120]
    X = 0.4 + 0.3 * ((rr - 61) ** 2 + (cc - 59) ** 2 <= radius ** 2) * (0.6 + 0.4 * (cc - 59) / radius)
    X = np.round((ndimage.gaussian_filter(X, 1.0) + rng.normal(0, 0.02, X.shape)) * 255).astype(np.uint8)
    row, col = 60, 60
    r0, c0 = row - 12 - margin - reach, col - 12 - margin - reach
    got = contrast._inside_r_squared(X, r0, c0, H, W, reach, model.A, model.col_mean, *model.eigen,
                                     contrast.FLAT_VARIANCE)
    A = model.A.T
    for o in range((2 * reach + 1) ** 2):
        dr, dc = divmod(o, 2 * reach + 1)
        x = X[r0 + dr:r0 + dr + H, c0 + dc:c0 + dc + W].ravel().astype(np.float64)
        D, y = A - A.mean(axis=0), x - x.mean()
        coef = np.linalg.lstsq(D, y, rcond=None)[0]
        assert got[o] == pytest.approx(1.0 - np.sum((y - D @ coef) ** 2) / np.sum(y ** 2), abs=1e-9)
    best, offset = contrast._shaded_fits_inside(X, model, (12, 12), margin, row, col, reach)
    assert (best, offset) == (float(got.max()), (int(np.argmax(got)) // 5 - reach, int(np.argmax(got)) % 5 - reach))
    border, border_offset = contrast._shaded_fits_at_border(X, model, (12, 12), margin, row, col, reach)
    assert border == pytest.approx(best, abs=1e-12) and border_offset == offset
    assert offset == (1, -1)            # the disk lies at (61, 59)


@pytest.mark.parametrize("row, col", [(60, 60), (14, 60), (60, 108), (8, 8)])
@pytest.mark.parametrize("quantised", [False, True])
def test_the_trimmed_fit_is_two_least_squares_passes(row, col, quantised):
    """contrast._trimmed_fit (normal equations from running sums, the left-out pixels chosen by a
    selection) gives the R^2 of two plain least-squares passes, wholly inside the image and where
    its border cuts the window; an 8-bit window's ties in the residuals break in pixel order."""
    radius = 10.4
    sphere, normals = sphere_silhouette(25, radius)
    model = contrast.shaded_model(sphere, normals, 6)
    rng = np.random.default_rng(11)
    rr, cc = np.mgrid[:120, :120]
    X = 0.4 + 0.001 * cc + 0.3 * ((rr - row) ** 2 + (cc - col) ** 2 <= radius ** 2)
    X[rr > cc + 30] += 0.2                                          # an edge across part of the surround
    X = ndimage.gaussian_filter(X, 1.0) + rng.normal(0, 0.02, X.shape)
    if quantised:
        X = np.round(X * 255) / 255
    X = X.astype(np.float32)
    got = contrast._trimmed_fit(X, model, (12, 12), 6, row, col, contrast.SHADED_TRIM)
    assert 0.0 < got <= 1.0
    assert got == pytest.approx(_trimmed_by_least_squares(X, model, (12, 12), 6, row, col, contrast.SHADED_TRIM),
                                abs=1e-9)


def test_the_border_fits_integrals_are_those_of_the_regressors_products():
    """The shaded model's integral images for windows the border cuts: of each regressor and of
    each pair's product, made pair by pair in one compiled pass, the values of numpy's cumulative
    sums over the product maps to the last bit; the pairs whose product vanishes everywhere (an
    inside regressor's with a surround one's) share one map of zeros instead of a map each."""
    size, radius = 40, 15.0
    yy, xx = np.mgrid[:size, :size] - (size - 1) / 2
    disk = (yy ** 2 + xx ** 2 <= radius ** 2).astype(np.float64)
    normals = np.zeros((size, size, 3), np.float32)
    normals[..., 0], normals[..., 1], normals[..., 2] = disk * xx / radius, disk * yy / radius, disk
    model = contrast.shaded_model(disk, normals, 9)
    k, H, W = model.shape
    regs_i, pairs_i, index_i = model.integrals
    regs = model.A.reshape(k, H, W)
    products = (regs[:, None] * regs[None, :]).reshape(k * k, H, W)
    expected = np.zeros((k * k, H + 1, W + 1))
    np.cumsum(products, axis=1, out=expected[:, 1:, 1:])
    np.cumsum(expected[:, 1:, 1:], axis=2, out=expected[:, 1:, 1:])
    vanishing = [(a, c) for a in range(k) for c in range(a, k) if not (regs[a] * regs[c]).any()]
    assert sorted(vanishing) == [(a, c) for a in range(4) for c in (4, 5)]
    assert pairs_i.shape == (k * (k + 1) // 2 - len(vanishing) + 1, H + 1, W + 1)
    assert np.array_equal(pairs_i[index_i.ravel()], expected)
    assert (index_i == index_i.T).all() and not pairs_i[-1].any()
    rect = (3, H - 5, 0, W - 2)
    assert np.array_equal(model.rect_products(*rect), contrast._rect_sums(
        expected, *rect).reshape(k, k))
    assert np.allclose(regs_i[:, -1, -1], regs.sum(axis=(1, 2)), rtol=1e-12, atol=1e-9)
    index = contrast.pair_index(4)
    assert (index == index.T).all() and sorted(set(index.ravel())) == list(range(10))


def test_boxes_and_upright_cylinders_are_walled_spheres_are_not():
    for spec, walled in (({"name": "b", "shape": "box", "size": [2.0, 2.0, 1.0]}, True),
                         ({"name": "c", "shape": "cylinder", "radius": 0.7, "height": 1.2}, True),
                         ({"name": "s", "shape": "sphere", "radius": 0.8}, False)):
        model, pose, t = one_template(spec)
        assert RenderModel.from_model(model).walled is walled
        assert t.surface.walled is walled


def test_a_walled_silhouettes_side_stands_out_of_the_ground_only_where_it_is_there():
    """`contrast.side_contrast` of a rendered cylinder (its top region and the wall below it)
    painted on flat ground: high when the wall has a brightness of its own, near 0 where the wall's
    pixels are the ground's (a cylinder's silhouette laid over a sphere's lit disk), NaN off the
    image."""
    model, pose, t = one_template({"name": "c", "shape": "cylinder", "radius": 0.7, "height": 1.2}, depression=55.0)
    assert t.top is not None and (t.mask > 0).sum() > t.top.sum() + 20
    m = 5
    anchor = window_centre(t.mask.shape)
    J, K = t.mask.shape
    row, col = 40, 40
    r0, c0 = row - anchor[0] - m, col - anchor[1] - m
    rng = np.random.default_rng(3)
    for wall, expect_high in ((0.55, True), (0.30, False)):
        X = (0.30 + rng.normal(0.0, 0.01, (90, 90))).astype(np.float32)
        inside = np.zeros_like(X, bool)
        inside[r0 + m:r0 + m + J, c0 + m:c0 + m + K] = t.mask > 0
        lit = np.zeros_like(X, bool)
        lit[r0 + m:r0 + m + J, c0 + m:c0 + m + K] = t.top
        X[inside] = wall
        X[lit] = 0.9
        v = contrast.side_contrast(X, t.mask, t.top, anchor, m, row, col)
        assert (v > 0.5) if expect_high else (v < 0.1), (wall, v)
    assert math.isnan(contrast.side_contrast(X, t.mask, t.top, anchor, m, 3, 3))


class _Sided(_Fits):
    """`_Fits` with each candidate's side contrast (`ShadedFits.side`)."""

    def __init__(self, fits, iou, sides):
        super().__init__(fits, iou)
        self.sides = sides

    def side(self, i):
        return self.sides[i]


def test_a_walled_class_gains_or_loses_evidence_by_its_sides_contrast():
    from atr_ros.core.detect import WALL_SIDE_GAIN, WALL_SIDE_LEVEL
    # a cylinder (z1 0.87) and a sphere (0.85) at one place, their shading alike: the cylinder's
    # side on the ground (contrast 0.05) costs it the place; a side of its own keeps it
    c, g = candidates([(50, 50, 2, 0.87), (51, 50, 1, 0.85)])
    keep = compete(c, g, 0.5, competition_rank(c, 0.7, "fit"), declared_first=False)
    assert keep.tolist() == [True, False]
    fits = {0: 0.92, 1: 0.92}
    plain = shaded_evidence(c, _Fits(fits, 0.85), 0.7)(0, {1: 1})
    ev = shaded_evidence(c, _Sided(fits, 0.85, {0: 0.05, 1: float("nan")}), 0.7)
    own, others = ev(0, {1: 1})
    assert own == pytest.approx(plain[0] + WALL_SIDE_GAIN[0] * (0.05 - WALL_SIDE_LEVEL[0]))
    assert others == {1: pytest.approx(plain[1][1])}
    assert settle_by_evidence(c, g, 0.5, keep, ev).tolist() == [False, True]
    ev = shaded_evidence(c, _Sided(fits, 0.85, {0: 1.5, 1: float("nan")}), 0.7)
    assert settle_by_evidence(c, g, 0.5, keep, ev).tolist() == [True, False]
    # a dark candidate's side is judged at the dark level
    c["polarity"] = 1
    ev = shaded_evidence(c, _Sided(fits, 0.85, {0: 0.05, 1: float("nan")}), 0.7)
    assert ev(0, {1: 1})[0] == pytest.approx(shaded_evidence(c, _Fits(fits, 0.85), 0.7)(0, {1: 1})[0] +
                                             WALL_SIDE_GAIN[1] * (0.05 - WALL_SIDE_LEVEL[1]))


def test_the_sides_contrast_is_its_definitions_the_ring_a_dilation_of_the_side():
    rng = np.random.default_rng(8)
    for _ in range(60):
        J, K, m = int(rng.integers(6, 30)), int(rng.integers(6, 30)), int(rng.integers(2, 8))
        mask = (rng.random((J, K)) < 0.8).astype(np.float32)
        top = (rng.random((J, K)) < 0.4) & (mask > 0)
        X = rng.random((80, 80)).astype(np.float32)
        anchor, row, col = (J // 2, K // 2), 40 + int(rng.integers(-3, 4)), 40 + int(rng.integers(-3, 4))
        H, W = J + 2 * m, K + 2 * m
        r0, c0 = row - anchor[0] - m, col - anchor[1] - m
        inside = np.zeros((H, W), bool)
        inside[m:m + J, m:m + K] = mask > 0
        lit = np.zeros((H, W), bool)
        lit[m:m + J, m:m + K] = top
        side = inside & ~lit
        ring = ndimage.binary_dilation(side, iterations=contrast.SIDE_RING_PX) & ~inside
        win = X[r0:r0 + H, c0:c0 + W].astype(np.float64)
        v = contrast.side_contrast(X, mask, top, anchor, m, row, col)
        if side.sum() < contrast.SIDE_MIN_PIXELS or ring.sum() < contrast.SIDE_MIN_PIXELS:
            assert math.isnan(v)
        else:
            assert v == pytest.approx(abs(win[side].mean() - win[ring].mean()) / (win.std() + 1e-6), abs=1e-9)
