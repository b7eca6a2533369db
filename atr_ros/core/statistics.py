"""The two correlation metrics of the thesis' detector (chapter 3), raw and normalised.

For a J x K template T (1 inside the silhouette, 0 outside) with |T| ones and |T'| = JK - |T|
zeros, and an image X (mean-padded windows, eq. 2.2):

- first metric (section 3.1): Z(X', T) = JK - C(X', T), large when the template's inside is
  bright. Normalised:      z1 = 1 - C(X', T) / |T|  =  C(X, T) / |T|
  (the mean brightness inside the silhouette; 1 = all white), and
                           Z(X', T) = JK - |T| + |T| z1.
- second metric: Z(X-bar, T') = JK - C(X-bar, T'), large when the window has no bright pixel
  outside the silhouette. Normalised:
                           z2 = 1 - C(X-bar, T') / |T'|
  (1 = nothing bright outside the silhouette within the window), and
                           Z(X-bar, T') = |T| + |T'| z2.
  A template with no outside pixels (|T'| = 0) has z2 = 1 (C(X-bar, T') = 0 there); such a
  template cannot reject anything, so template banks should crop with a margin.
- score = a z1 + (1 - a) z2, the dual complementary statistic (eq. 2.4) with each metric
  divided by its own count; Z_d = a Z(X', T) + (1 - a) Z(X-bar, T') is its raw form.

Dividing by the template's own counts makes thresholds t1 (on z1) and t2 (on z2) in [0, 1]
carry across template sizes and views, which the raw Z (in [0, JK]) does not.

The binarisation threshold T of X-bar(T) is 0.5 by default; `binarization_threshold` also
resolves 'otsu' (Otsu's between-class-variance threshold of the frame) and 'mean+<k>std'
(mean + k standard deviations of the frame, clipped to [0, 1]) for textured ground.
"""
from __future__ import annotations

import math
import re

import numpy as np

from atr_ros.core.operators import as_image, check_weight, correlate, correlate_fft, inversion, threshold

_MEAN_STD = re.compile(r"^mean\s*\+\s*([0-9]*\.?[0-9]+)\s*\*?\s*std$")


def template_counts(T) -> tuple[float, float]:
    """(|T|, |T'|): the number of ones of a 0/1 template and of its zeros (JK - |T|)."""
    T = check_template(T)
    inside = float(T.sum(dtype=np.float64))
    return inside, float(T.size) - inside


def check_template(T, name: str = "template") -> np.ndarray:
    """A 0/1 template as float32, or ValueError (wrong dtype, NaN, empty, values not 0/1,
    no pixel inside)."""
    T = as_image(T, name)
    if not np.all((T == 0) | (T == 1)):
        raise ValueError(f"{name}: a template must hold only 0 and 1")
    if not T.any():
        raise ValueError(f"{name}: template has no pixel inside the silhouette (|T| = 0)")
    return T.astype(np.float32, copy=False)


def _corr(X, Y, method):
    if method == "fft":
        return correlate_fft(X, Y)
    if method == "direct":
        return correlate(X, Y)
    raise ValueError(f"method must be 'fft' or 'direct', got {method!r}")


def _check_fits(X, T):
    if T.shape[0] > X.shape[0] or T.shape[1] > X.shape[1]:
        raise ValueError(f"template larger than image: template {T.shape[0]}x{T.shape[1]}, "
                         f"image {X.shape[0]}x{X.shape[1]}")


def first_metric(X, T, method: str = "fft") -> np.ndarray:
    """Raw first metric Z(X', T) = JK - C(X', T) at every window centre (section 3.1), in [0, JK]."""
    X, T = as_image(X), check_template(T)
    _check_fits(X, T)
    return T.size - _corr(inversion(X), T, method)


def second_metric(X, T, binarize_threshold: float = 0.5, method: str = "fft") -> np.ndarray:
    """Raw second metric Z(X-bar, T') = JK - C(X-bar, T') at every window centre (eq. 3.3)."""
    X, T = as_image(X), check_template(T)
    _check_fits(X, T)
    return T.size - _corr(threshold(X, binarize_threshold), 1 - T, method)


def normalized_first(X, T, method: str = "fft") -> np.ndarray:
    """z1 = 1 - C(X', T)/|T| = C(X, T)/|T| (module docstring): mean brightness inside T."""
    X, T = as_image(X), check_template(T)
    _check_fits(X, T)
    inside, _ = template_counts(T)
    return 1 - _corr(inversion(X), T, method) / inside


def normalized_second(X, T, binarize_threshold: float = 0.5, method: str = "fft") -> np.ndarray:
    """z2 = 1 - C(X-bar, T')/|T'| (module docstring); 1 everywhere when |T'| = 0."""
    X, T = as_image(X), check_template(T)
    _check_fits(X, T)
    _, outside = template_counts(T)
    if outside == 0:
        return np.ones(X.shape, dtype=np.result_type(X, np.float32))
    return 1 - _corr(threshold(X, binarize_threshold), 1 - T, method) / outside


def raw_first(z1, J: int, K: int, inside: float):
    """Z(X', T) from z1: JK - |T| + |T| z1."""
    return J * K - inside + inside * np.asarray(z1)


def raw_second(z2, J: int, K: int, inside: float):
    """Z(X-bar, T') from z2: |T| + |T'| z2, with |T'| = JK - |T|."""
    return inside + (J * K - inside) * np.asarray(z2)


def dual_score(z1, z2, a: float):
    """Normalised dual complementary statistic a z1 + (1 - a) z2 (eq. 2.4 with each metric
    divided by its own count), in [0, 1]."""
    a = check_weight(a)
    return a * np.asarray(z1) + (1 - a) * np.asarray(z2)


def otsu_threshold(X, bins: int = 256) -> float:
    """Otsu's threshold of an image in [0, 1]: the T maximising the between-class variance of
    {x < T} and {x >= T} over a `bins`-level histogram. A constant image gives its value."""
    X = as_image(X)
    idx = np.clip((X.ravel() * bins).astype(np.int64), 0, bins - 1)
    hist = np.bincount(idx, minlength=bins).astype(np.float64)
    total = hist.sum()
    levels = (np.arange(bins) + 0.5) / bins
    w0 = np.cumsum(hist)[:-1]                     # pixels below threshold k+1, k = 0..bins-2
    s0 = np.cumsum(hist * levels)[:-1]
    w1 = total - w0
    s1 = (hist * levels).sum() - s0
    with np.errstate(divide="ignore", invalid="ignore"):
        between = w0 * w1 * (s0 / w0 - s1 / w1) ** 2
    between = np.where((w0 > 0) & (w1 > 0), between, -1.0)
    if between.max() < 0:                         # one populated level only
        return float(X.max())
    # empty levels between the modes make a plateau of equal variance: take its middle
    top = np.flatnonzero(between >= between.max() * (1 - 1e-9))
    k = (int(top[0]) + int(top[-1])) / 2.0
    return (k + 1) / bins                         # x >= T is the bright class


def binarization_threshold(X, rule) -> float:
    """The T of X-bar(T) for a frame: a number in [0, 1] as given, 'otsu' (`otsu_threshold`),
    or 'mean+<k>std' (mean + k standard deviations of X, clipped to [0, 1])."""
    check_binarization_rule(rule)
    if not isinstance(rule, str):
        return float(rule)
    X = as_image(X)
    if rule == "otsu":
        return otsu_threshold(X)
    k = float(_MEAN_STD.match(rule.replace(" ", "")).group(1))
    return float(np.clip(X.mean(dtype=np.float64) + k * X.std(dtype=np.float64), 0.0, 1.0))


def check_binarization_rule(rule) -> None:
    """ValueError unless `rule` is a number in [0, 1], 'otsu' or 'mean+<k>std'."""
    if isinstance(rule, str):
        if rule == "otsu" or _MEAN_STD.match(rule.replace(" ", "")):
            return
        raise ValueError(f"binarize_threshold must be a number in [0, 1], 'otsu' or 'mean+<k>std', got {rule!r}")
    if isinstance(rule, bool) or not isinstance(rule, (int, float, np.floating, np.integer)) or \
            not math.isfinite(float(rule)) or not 0.0 <= float(rule) <= 1.0:
        raise ValueError(f"binarize_threshold must be a number in [0, 1], 'otsu' or 'mean+<k>std', got {rule!r}")
