"""Calibration of the evidence method's score -> log-likelihood-ratio mapping.

`evidence` maps a candidate's dual score s to slope * (s - s0). Fitted by logistic regression on
labelled candidates (hit = 1, false alarm = 0, e.g. from `atr_ros.core.evaluate.match` on a
simulated bag), slope * (s - s0) is the log-odds that a candidate with score s is a target;
with `prior_log_odds` 0 the fusion uses it as each frame's evidence. `detection_rate` estimates
p_detect: the fraction of present targets that got a candidate; `fit_detection_curve` how that
fraction depends on the target's apparent size (evidence.resolution_px, resolution_slope).
"""
from __future__ import annotations

import numpy as np


def _logistic_fit(X: np.ndarray, y: np.ndarray, iterations: int, ridge: float) -> np.ndarray:
    """Coefficients c of P(y = 1 | x) = 1 / (1 + exp(-x . c)) by Newton's method on the
    log-likelihood (a tiny ridge keeps separable data finite). ValueError unless y holds both
    classes."""
    if y.min() == y.max():
        raise ValueError("need both targets and false alarms to calibrate")
    coef = np.zeros(X.shape[1])
    for _ in range(iterations):
        p = 1.0 / (1.0 + np.exp(-(X @ coef)))
        grad = X.T @ (y - p) - ridge * coef
        H = (X * (p * (1 - p))[:, None]).T @ X + ridge * np.eye(X.shape[1])
        step = np.linalg.solve(H, grad)
        coef += step
        if np.max(np.abs(step)) < 1e-10:
            break
    return coef


def fit_score_llr(scores, is_target, iterations: int = 50, ridge: float = 1e-6) -> tuple[float, float]:
    """(s0, slope) of the logistic model P(target | s) = 1 / (1 + exp(-slope (s - s0))), by
    Newton's method on the log-likelihood (a tiny ridge keeps separable data finite).
    ValueError unless both classes are present and the scores are finite."""
    s = np.asarray(scores, dtype=float).ravel()
    y = np.asarray(is_target, dtype=float).ravel()
    if s.shape != y.shape or s.size == 0:
        raise ValueError("scores and labels must be non-empty and of the same length")
    if not np.all(np.isfinite(s)):
        raise ValueError("scores must be finite")
    b, slope = (float(c) for c in _logistic_fit(np.column_stack([np.ones_like(s), s]), y, iterations, ridge))
    if slope <= 0:
        raise ValueError(f"higher scores are not more often targets here (fitted slope {slope:.3g})")
    return -b / slope, slope


def fit_pair_llr(z1, z2, is_target, iterations: int = 50, ridge: float = 1e-6) -> tuple[float, float, float]:
    """(w, s0, slope) of P(target | z1, z2) = 1 / (1 + exp(-slope (w z1 + (1 - w) z2 - s0))): the
    logistic regression b0 + b1 z1 + b2 z2 (Newton's method) rewritten with slope = b1 + b2,
    w = b1 / slope, s0 = -b0 / slope. ValueError as `fit_score_llr`, and when w falls outside
    [0, 1] (one metric counting against targets)."""
    a, b = np.asarray(z1, float).ravel(), np.asarray(z2, float).ravel()
    y = np.asarray(is_target, float).ravel()
    if not (a.shape == b.shape == y.shape) or a.size == 0:
        raise ValueError("z1, z2 and labels must be non-empty and of the same length")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError("scores must be finite")
    coef = _logistic_fit(np.column_stack([np.ones_like(a), a, b]), y, iterations, ridge)
    slope = float(coef[1] + coef[2])
    if slope <= 0:
        raise ValueError(f"higher scores are not more often targets here (fitted slope {slope:.3g})")
    w = float(coef[1]) / slope
    if not 0.0 <= w <= 1.0:
        raise ValueError(f"the fitted z1 weight {w:.3g} is outside [0, 1]")
    return w, -float(coef[0]) / slope, slope


def detection_rate(hits: int, present: int) -> float:
    """Fraction of present targets that got a candidate (an estimate of p_detect)."""
    if present <= 0:
        raise ValueError("no present targets")
    return hits / present


def fit_detection_curve(apparent_px, detected, iterations: int = 4000) -> dict:
    """Maximum-likelihood fit of P(detected | a) = p_max / (1 + (a50 / a) ** k) (the evidence
    method's `detection_probability`) to present targets' apparent sizes a (pixels across) and
    whether a candidate found them. Returns {'p_detect': p_max, 'resolution_px': a50,
    'resolution_slope': k, 'gain': log-likelihood gained over one constant rate, 'smallest_px'}.
    A gain under ~2 (a likelihood-ratio test at 5 % with two more parameters gives 3.0) means
    the data show no size dependence: a50 then lies below the smallest size observed and is not
    identified by them. ValueError for empty, mismatched or non-positive sizes."""
    from scipy.optimize import minimize
    a = np.asarray(apparent_px, float).ravel()
    y = np.asarray(detected, float).ravel()
    if a.shape != y.shape or a.size == 0:
        raise ValueError("apparent sizes and detection flags must be non-empty and of the same length")
    if not np.all(np.isfinite(a) & (a > 0)):
        raise ValueError("apparent sizes must be finite and positive")

    def nll(theta):
        p_max, a50, k = 1.0 / (1.0 + np.exp(-theta[0])), np.exp(theta[1]), np.exp(theta[2])
        q = np.clip(p_max / (1.0 + (a50 / a) ** k), 1e-12, 1 - 1e-12)
        return -float(np.sum(y * np.log(q) + (1 - y) * np.log1p(-q)))

    rate = float(np.clip(y.mean(), 1e-6, 1 - 1e-6))
    const = -float(np.sum(y * np.log(rate) + (1 - y) * np.log1p(-rate)))
    best = None
    for a0 in np.quantile(a, [0.1, 0.5, 0.9]):       # a few starts: the likelihood is not convex
        r = minimize(nll, [np.log(rate / (1 - rate)), np.log(a0), np.log(3.0)], method="Nelder-Mead",
                     options={"maxiter": iterations, "xatol": 1e-6, "fatol": 1e-9})
        if best is None or r.fun < best.fun:
            best = r
    th = best.x
    return {"p_detect": float(1.0 / (1.0 + np.exp(-th[0]))), "resolution_px": float(np.exp(th[1])),
            "resolution_slope": float(np.exp(th[2])), "gain": const - float(best.fun),
            "smallest_px": float(a.min())}


def label_candidates(truth: np.ndarray, candidates: np.ndarray, models, camera=None, pose=None
                     ) -> tuple[np.ndarray, int, int]:
    """(outcome per candidate, present targets, present targets hit) of one frame, with the
    evaluation's matching (`atr_ros.core.evaluate`: class and gate, greedy by score; outcome
    HIT, FALSE_ALARM or DONT_CARE) applied to *every* candidate, declared or not: what the fusion
    receives is every candidate that passed T1."""
    from atr_ros.core.evaluate import HIT, ground_gates, match, pixel_gates, prepare_frame
    pg = pixel_gates(truth, models, camera, pose)
    fr = prepare_frame("", 0, truth, candidates, ground_gates(truth["class_id"], models), pg)
    out = match(fr)
    return out, fr.n_present, int(np.sum(out == HIT))


def present_target_sizes(truth: np.ndarray, candidates: np.ndarray, models, camera, pose
                         ) -> tuple[np.ndarray, np.ndarray]:
    """(apparent size in pixels, found by a HIT candidate) of each present target of one frame
    (the sizes as the fusion computes them: `FrameView.pixel_extent` of the class' longer side)."""
    from atr_ros.core.evaluate import assign, ground_gates, pixel_gates, prepare_frame
    from atr_ros.core.footprint import FrameView
    fr = prepare_frame("", 0, truth, candidates, ground_gates(truth["class_id"], models),
                       pixel_gates(truth, models, camera, pose))
    took = assign(fr)[1]
    found = np.zeros(len(truth), bool)
    found[took[took >= 0]] = True
    keep = fr.present
    xy = np.column_stack([truth["x"], truth["y"]]).astype(float)[keep]
    size = np.array([models[int(c)].longer_side for c in truth["class_id"][keep]], float)
    return FrameView(camera, pose).pixel_extent(xy, size), found[keep]


def fit_evidence(frames, models, statistic: str = "score") -> dict:
    """The evidence method's calibration from labelled detector output.

    `frames`: iterable of (truth GROUND_TRUTH_DTYPE, candidates DETECTION_DTYPE, camera, pose)
    per frame. Returns {'evidence.z1_weight', 'evidence.score_offset', 'evidence.score_slope',
    'evidence.p_detect', 'evidence.resolution_px', 'evidence.resolution_slope'} (ROS names,
    rounded), the sample sizes ('candidates', 'hits', 'false_alarms', 'present') and the size
    fit's 'resolution_gain' and 'smallest_px': (s0, slope) by `fit_score_llr` on the candidates'
    scores (statistic 'score'), or (w, s0, slope) by `fit_pair_llr` on their (z1, z2) ('pair'),
    the hits (1) and false alarms (0), don't-care candidates left out; p_detect = `detection_rate` of the
    present targets; the size curve by `fit_detection_curve` on the present targets' apparent
    sizes (with camera and pose; without a size dependence in the data, resolution_gain < 2,
    its resolution_px is only an upper bound below smallest_px)."""
    from atr_ros.core.evaluate import FALSE_ALARM, HIT
    z1, z2, score, labels, present, hit, sizes, found = [], [], [], [], 0, 0, [], []
    for truth, cands, camera, pose in frames:
        out, n, h = label_candidates(truth, cands, models, camera, pose)
        if camera is not None and pose is not None:
            a, f = present_target_sizes(truth, cands, models, camera, pose)
            sizes.append(a)
            found.append(f)
        keep = (out == HIT) | (out == FALSE_ALARM)
        z1.append(np.asarray(cands["z1"], float)[keep])
        z2.append(np.asarray(cands["z2"], float)[keep])
        score.append(np.asarray(cands["score"], float)[keep])
        labels.append((out[keep] == HIT).astype(float))
        present += n
        hit += h
    cat = lambda v: np.concatenate(v) if v else np.zeros(0)
    y = cat(labels)
    if statistic == "score":
        s0, slope = fit_score_llr(cat(score), y)
        fitted = {"evidence.statistic": "score"}
    else:
        w, s0, slope = fit_pair_llr(cat(z1), cat(z2), y)
        fitted = {"evidence.statistic": "pair", "evidence.z1_weight": round(w, 3)}
    p_detect = min(detection_rate(hit, present), 0.99)      # a miss must stay possible
    out = {**fitted, "evidence.score_offset": round(s0, 3),
           "evidence.score_slope": round(slope, 1), "evidence.p_detect": round(p_detect, 2),
           "candidates": int(y.size), "hits": int(y.sum()), "false_alarms": int(y.size - y.sum()),
           "present": int(present)}
    if sizes and sum(len(v) for v in sizes):
        curve = fit_detection_curve(cat(sizes), cat(found))
        out.update({"evidence.resolution_px": round(curve["resolution_px"], 2),
                    "evidence.resolution_slope": round(min(max(curve["resolution_slope"], 0.1), 100.0), 2),
                    "resolution_gain": round(curve["gain"], 3), "smallest_px": round(curve["smallest_px"], 1)})
    return out
