"""The swarm case with a modelled detector: three UAVs (a straight pass, a crossing pass, an
oblique orbit) over ten targets and eight target-like clutter sites, 3 Hz for 10 s.

The detector model: a target inside a frame's view yields a candidate with probability 0.8
(its second metric sometimes below T2, so the single frame does not always declare it); a
clutter site fools a given UAV or not (drawn once per UAV and site: clutter looks like a target
from some viewpoints only) and then fires in most of that UAV's frames; plus a few random false
candidates per frame. Positions carry the ray geometry's noise and 0.5 m of pose noise. Scored
per frame with the evaluation's matching: the fused picture inside the frame's view against
what that frame alone declares.
"""
from __future__ import annotations

import math

import numpy as np
from test_fusion_helpers import pd_fa, single_vs_fused

from atr_ros.core.camera import CameraPose, PinholeCamera, ground_points, project_world
from atr_ros.core.footprint import FrameView
from atr_ros.core.fusion import FusionParams
from atr_ros.core.models import load_targets
from atr_ros.core.records import DETECTION_DTYPE, GROUND_TRUTH_DTYPE
from atr_ros.tools.fuse import DetectionFrame

CAMERA = PinholeCamera.from_fov(640, 480, 60.0)
RATE_HZ, DURATION_S = 3.0, 10.0


def poses(uav: str, t: float) -> CameraPose:
    if uav == "/uav1":      # straight east
        return CameraPose.looking_down((-65.0 + 12.0 * t, 15.0, 60.0), 90.0, 90.0)
    if uav == "/uav2":      # straight north, crossing uav1's track
        return CameraPose.looking_down((-5.0, -35.0 + 12.0 * t, 55.0), 90.0, 0.0)
    a = 14.0 * t / 55.0     # orbit of radius 55 m around (0, 15), camera 50 deg down towards the centre
    pos = (55.0 * math.cos(a), 15.0 + 55.0 * math.sin(a), 70.0)
    heading = math.degrees(math.atan2(-math.cos(a), -math.sin(a)))   # compass heading to the centre
    return CameraPose.looking_down(pos, 50.0, heading)


def scene(rng):
    targets = [(float(x), float(y), int(c)) for (x, y), c in
               zip(rng.uniform((-55, -25), (55, 55), (10, 2)), [0, 0, 1, 1, 1, 2, 2, 3, 3, 4])]
    clutter = [(float(x), float(y), int(c)) for (x, y), c in
               zip(rng.uniform((-55, -25), (55, 55), (8, 2)), rng.integers(0, 5, 8))]
    return targets, clutter


def modelled_frames(models, seed=0):
    rng = np.random.default_rng(seed)
    targets, clutter = scene(rng)
    fooled = {(u, i): rng.uniform() < 0.35 for u in ("/uav1", "/uav2", "/uav3") for i in range(len(clutter))}
    half = [0.5 * m.longer_side for m in models]
    frames, truth = [], {}
    n = int(DURATION_S * RATE_HZ)
    for k, uav in enumerate(("/uav1", "/uav2", "/uav3")):
        for j in range(n):
            t = j / RATE_HZ + 0.11 * k
            stamp = int(round((100.0 + t) * 1e9))
            true_pose = poses(uav, t)
            view_true = FrameView(CAMERA, true_pose, 0.0, 500.0)
            # the UAV's own (noisy) estimate of its pose is what it publishes and geo-registers with
            noisy = CameraPose(true_pose.R, true_pose.t + rng.normal(0, 0.5, 3))
            view = FrameView(CAMERA, noisy, 0.0, 500.0)
            gt, items = [], []
            for x, y, c in targets:
                xy = np.array([[x, y]])
                if not view_true.contains(xy)[0]:
                    continue
                uv, _, _ = project_world(CAMERA, true_pose, np.array([[x, y, 0.0]]))
                gt.append((x, y, 0.0, uv[0, 0], uv[0, 1], 0.0, c, 1.0))
                inner = view_true.contains(xy, view_true.pixel_extent(xy, half[c]) + 2.0)[0]
                if inner and rng.uniform() < 0.8:
                    items.append((x, y, c, rng.uniform(0.82, 0.97), rng.uniform(0.6, 0.98)))
            for i, (x, y, c) in enumerate(clutter):
                if view_true.contains(np.array([[x, y]]), 20.0)[0]:
                    if fooled[(uav, i)] and rng.uniform() < 0.8:
                        items.append((x, y, c, rng.uniform(0.8, 0.95), rng.uniform(0.68, 0.9)))
            for _ in range(rng.poisson(0.4)):          # random false candidates anywhere in the image
                u, v = rng.uniform(20, 620), rng.uniform(20, 460)
                p, ok = ground_points(CAMERA, true_pose, np.array([[u, v]]))
                if ok[0]:
                    items.append((p[0, 0], p[0, 1], int(rng.integers(0, 5)), rng.uniform(0.8, 0.9), rng.uniform(0.55, 0.8)))
            dets = np.zeros(len(items), DETECTION_DTYPE)
            if items:
                xy = np.array([[it[0], it[1]] for it in items])
                cov = view.position_covariance(xy, 1.0 / CAMERA.fx, 0.5)
                noise = np.array([rng.multivariate_normal(np.zeros(2), c) for c in cov])
                for rec, it, e in zip(dets, items, noise):
                    x, y, c, z1, z2 = it
                    uv, _, _ = project_world(CAMERA, true_pose, np.array([[x, y, 0.0]]))
                    rec["x"], rec["y"], rec["z"] = x + e[0], y + e[1], 0.0
                    rec["u"], rec["v"] = uv[0]
                    rec["z1"], rec["z2"], rec["score"] = z1, z2, 0.5 * (z1 + z2)
                    rec["class_id"], rec["declared"] = c, int(z1 >= 0.8 and z2 >= 0.7)
            frames.append(DetectionFrame(stamp, stamp, len(frames), uav, dets, view))
            truth[(uav, stamp)] = np.array(gt, dtype=GROUND_TRUTH_DTYPE)
    frames.sort()
    return frames, truth


def calibrate(frames, truth, models) -> FusionParams:
    """The evidence method's mapping fitted on labelled candidates, as docs/fusion.md describes:
    (s0, slope) by logistic regression of hit (1) / false alarm (0) on the score, p_detect as
    the fraction of present targets that got a candidate."""
    from atr_ros.core.evaluate import HIT, ground_gates, match, pixel_gates, prepare_frame
    from atr_ros.core.fusion.calibrate import detection_rate, fit_score_llr
    scores, labels, hits, present = [], [], 0, 0
    for f in frames:
        gt = truth[(f.ns, f.stamp_ns)]
        fr = prepare_frame(f.ns, f.stamp_ns, gt, f.records, ground_gates(gt["class_id"], models),
                           pixel_gates(gt, models, f.view.camera, f.view.pose))
        out = match(fr)
        scores += list(f.records["score"])
        labels += list(out == HIT)
        hits += int((out == HIT).sum())
        present += fr.n_present
    s0, slope = fit_score_llr(scores, labels)
    return FusionParams(evidence_z1_weight=0.5, evidence_score_offset=round(s0, 3),
                        evidence_score_slope=round(slope, 1),
                        evidence_p_detect=round(detection_rate(hits, present), 2))


def test_modelled_swarm_fused_beats_every_single_uav():
    models = load_targets("config/targets.yaml")
    params = calibrate(*modelled_frames(models, seed=1), models)      # calibrated on another draw
    frames, truth = modelled_frames(models, seed=0)
    lines = [f"calibrated: s0 {params.evidence_score_offset}, slope {params.evidence_score_slope}, "
             f"p_detect {params.evidence_p_detect}"]
    ok = True
    for method in ("evidence", "geometric"):
        res = single_vs_fused(frames, truth, models, params, method)
        for ns, r in sorted(res.items()):
            (pd_s, fa_s), (pd_f, fa_f) = pd_fa(r["single"]), pd_fa(r["fused"])
            lines.append(f"{method} {ns}: single Pd {pd_s:.3f} FA/frame {fa_s:.3f} | fused Pd {pd_f:.3f} "
                         f"FA/frame {fa_f:.3f} ({r['single'][3]} frames, {r['single'][1]} targets present)")
            if method == "evidence":
                ok &= pd_f > pd_s and fa_f <= fa_s
    print("\n" + "\n".join(lines))
    assert ok, lines
