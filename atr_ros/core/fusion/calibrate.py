"""Calibration of the evidence method's score -> log-likelihood-ratio mapping.

`evidence` maps a candidate's dual score s to slope * (s - s0). Fitted by logistic regression on
labelled candidates (hit = 1, false alarm = 0, e.g. from `atr_ros.core.evaluate.match` on a
simulated bag), slope * (s - s0) is the log-odds that a candidate with score s is a target;
with `prior_log_odds` 0 the fusion uses it as each frame's evidence. `detection_rate` estimates
p_detect: the fraction of present targets that got a candidate.
"""
from __future__ import annotations

import numpy as np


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
    if y.min() == y.max():
        raise ValueError("need both targets and false alarms to calibrate")
    X = np.column_stack([np.ones_like(s), s])
    w = np.zeros(2)
    for _ in range(iterations):
        p = 1.0 / (1.0 + np.exp(-(X @ w)))
        grad = X.T @ (y - p) - ridge * w
        H = (X * (p * (1 - p))[:, None]).T @ X + ridge * np.eye(2)
        step = np.linalg.solve(H, grad)
        w += step
        if np.max(np.abs(step)) < 1e-10:
            break
    b, slope = float(w[0]), float(w[1])
    if slope <= 0:
        raise ValueError(f"higher scores are not more often targets here (fitted slope {slope:.3g})")
    return -b / slope, slope


def detection_rate(hits: int, present: int) -> float:
    """Fraction of present targets that got a candidate (an estimate of p_detect)."""
    if present <= 0:
        raise ValueError("no present targets")
    return hits / present
