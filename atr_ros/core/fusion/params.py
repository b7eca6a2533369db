"""The fusion's parameters: one table (`atr_ros.core.params.ParamSpec`) that the node declares
(with descriptors and ranges), the offline tool reads from the same ROS params file, and the core
validates (`FusionParams`, made from the table), so a value the node refuses is refused offline too.

ROS names use dots for groups (``evidence.p_detect``; in a params file a nested mapping
``evidence: {p_detect: 0.7}``); the Python attribute replaces the dot with an underscore
(``params.evidence_p_detect``).
"""
from __future__ import annotations

from atr_ros.core.params import ParamSpec, params_class

METHODS = ("evidence", "geometric", "relative")


def _patterns(value: list[str]) -> str | None:
    bad = [p for p in value if not p.startswith("/") or any(c.isspace() for c in p)]
    if bad or not value:
        return (f"uav_namespaces must list absolute namespace patterns like /uav* (rcl wildcards), "
                f"got {value!r}")
    return None


def P(name: str, default, description: str, lo: float | None = None, hi: float | None = None, **kw) -> ParamSpec:
    return ParamSpec(name, default, description, range=None if lo is None else (lo, hi), **kw)


#: Every parameter of the fusion, in the order the node declares them.
PARAMETERS: tuple[ParamSpec, ...] = (
    P("method", "evidence", "fusion method: evidence (log-odds, default), geometric (thesis method 1 "
      "with pose), relative (thesis method 2, one UAV flying straight)", choices=METHODS, read_only=True),
    P("input_topics", [], "detection topics to fuse; empty: discover every PointCloud2 topic ending in "
      "/atr/detections as UAVs join, in the namespaces uav_namespaces allows", read_only=True, node_only=True),
    P("uav_namespaces", ["/uav*"], "namespaces of the UAVs whose detections are fused (rcl wildcards: * one "
      "name token, ** any number); detection topics elsewhere are never subscribed (offline: their frames "
      "are left out). input_topics, when given, are fused whatever their namespace", read_only=True,
      check=_patterns),
    P("max_frame_rate", 60.0, "most detection frames per second (fusion clock) taken from one UAV; "
      "more are refused (rate_limited)", 0.01, 10000.0),
    P("max_points_per_message", 500, "a detection frame with more candidates than this is refused "
      "(too_many_points; the detector's frames hold tens, the fused map max_tracks)", 1, 1000000),
    P("stamp_tolerance", 10.0, "a frame stamped more than this (s) ahead of the fusion's clock, or ahead "
      "of its UAV's newest accepted stamp (first frame: the swarm's) by more than this plus the clock "
      "time since, is refused (future_stamp, stamp_jump) and never moves the fusion's time", 0.001, 1.0e9),
    P("publish_rate", 2.0, "rate (Hz) of atr/fused and atr/fused_markers (offline: in bag time)", 0.1, 100.0),
    P("world_frame", "map", "frame_id of the fused output (the detections' world frame)", read_only=True),
    P("camera_mount", [0.0, 0.0, 0.0, 0.0, 0.0, 0.0], "body->optical transform [x, y, z, roll, pitch, "
      "yaw] (m, rad) when NS/pose is the body pose (as the detector's camera_mount); all zeros: NS/pose is "
      "the optical frame", length=(6,), read_only=True),
    P("ground_height", 0.0, "height (m) of the ground plane z = ground_height", -10000.0, 10000.0),
    P("targets_file", "", "targets file giving class names, sizes and symmetries; empty: the "
      "package's config/targets.yaml", read_only=True),
    P("input_deadline", 0.0, "DDS deadline (s) requested on the detection subscriptions; 0: none. "
      "A publisher must offer a deadline at most this long or DDS will not match it", 0.0, 3600.0,
      read_only=True, node_only=True),
    P("stale_timeout", 2.0, "a UAV with no detection message for this long (s, wall time) is stale",
      0.05, 3600.0, node_only=True),
    P("max_pose_age", 0.2, "largest stamp gap (s) between a detection frame and the pose used for its "
      "field of view", 0.0, 60.0),
    P("reorder_window", 0.5, "frames are held this long (s, stamp time) and fused in stamp order; "
      "later arrivals are fused out of order (late), or dropped when older than their UAV's last", 0.0, 60.0),
    P("max_age", 120.0, "a target not detected for this long (s, stamp time) is pruned", 0.1, 1.0e6),
    P("max_tracks", 500, "cap on live targets; beyond it the weakest targets of the UAV that started "
      "the most are pruned", 1, 100000),
    P("max_tracks_per_uav", 250, "cap on the live targets one UAV started (its budget); beyond it that "
      "UAV's weakest are pruned, never another UAV's", 1, 100000),
    P("max_range", 500.0, "slant range (m) beyond which a frame is not taken to have looked "
      "(match the detector's max_range)", 1.0, 1.0e6),
    P("edge_margin_px", 2.0, "a target must be this many pixels plus half its image size inside the "
      "image border for a frame to count as having seen it", 0.0, 1000.0),
    P("publish_tentative", True, "publish targets not (yet) declared, with declared = 0 and their "
      "soft score (for ROC sweeps); false: declared targets only"),
    P("suppress_overlaps", True, "when targets of different classes overlap, publish only the "
      "higher-scoring one (one object, one class)"),
    P("pixel_sigma", 1.5, "position noise (pixels) of a detection's footprint centre", 0.01, 100.0),
    P("attitude_sigma_deg", 0.3, "camera attitude noise (degrees) of the poses", 0.0, 45.0),
    P("min_position_sigma", 0.5, "isotropic floor (m) on a detection's position noise", 0.01, 100.0),
    P("default_position_sigma", 2.0, "position noise (m) of a detection whose frame has no known view",
      0.01, 1000.0),
    P("gate_sigma", 3.0, "association gate in standard deviations (Mahalanobis distance)", 0.5, 20.0),
    P("max_gate_distance", 6.0, "association gate cap (m), whatever the uncertainty", 0.1, 1000.0),
    # -- geometric: thesis method 1 generalised with pose
    P("geometric.t1", 0.75, "threshold on the averaged first metric z1 (normalised)", 0.0, 1.0),
    P("geometric.t2", 0.80, "threshold on the averaged second metric z2 (normalised)", 0.0, 1.0),
    P("geometric.miss_z1", 0.65, "z1 counted for a frame whose view covered the target but had no "
      "candidate there (the detector's T1 rejected it, so its z1 was lower)", 0.0, 1.0),
    P("geometric.miss_z2", 0.80, "z2 counted for such a frame (a missing candidate says z1 < T1, "
      "nothing of z2: the default, = t2, neither fails nor rescues a target's z2)", 0.0, 1.0),
    P("geometric.min_frames", 2, "a target is dropped for failing the averaged pair only after this "
      "many frames", 1, 1000),
    # -- relative: thesis method 2
    P("relative.t1", 0.75, "threshold on the averaged z1 of a label", 0.0, 1.0),
    P("relative.t2", 0.80, "threshold on the averaged z2 of a label", 0.0, 1.0),
    P("relative.miss_z1", 0.65, "z1 counted for a frame in which a label should be in the image but "
      "has no match", 0.0, 1.0),
    P("relative.miss_z2", 0.80, "z2 counted for such a frame (see geometric.miss_z2)", 0.0, 1.0),
    P("relative.min_frames", 2, "a label is dropped for failing the averaged pair only after this "
      "many frames", 1, 1000),
    P("relative.match_axis", "v", "the image coordinate the flight does not change (v: row, the "
      "thesis' x, for a UAV flying left to right)", choices=("u", "v")),
    P("relative.tolerance_px", 6.0, "largest change (pixels) of the matching coordinate between frames",
      0.1, 10000.0),
    P("relative.shift_tolerance_px", 20.0, "largest deviation (pixels) of an object's shift along the "
      "flight from the frame's common shift", 0.1, 10000.0),
    # -- evidence: log-odds existence (beyond the thesis)
    P("evidence.statistic", "score", "what a hit's log-likelihood ratio is computed from: score (the "
      "detector's own score, which weighs each candidate by its significance against its background) or "
      "pair (w * z1 + (1 - w) * z2 with w = z1_weight)", choices=("score", "pair")),
    P("evidence.score_offset", 0.789, "dual score s0 at which a candidate is as likely a target as not "
      "(its log-likelihood ratio is slope * (score - s0))", 0.0, 1.0),
    P("evidence.z1_weight", 0.239, "weight w of z1 in the calibrated score w * z1 + (1 - w) * z2 that a hit's "
      "log-likelihood ratio is computed from (0.5: the detector's default dual score)", 0.0, 1.0),
    P("evidence.score_slope", 21.0, "log-likelihood ratio per unit of score", 0.0, 1000.0),
    P("evidence.max_llr", 4.0, "clip of one frame's log-likelihood ratio (hit or miss)", 0.01, 100.0),
    P("evidence.p_detect", 0.95, "probability that a frame whose view covers a target yields a "
      "candidate on it when well resolved (a miss adds log(1 - p_d), p_d = p_detect / (1 + "
      "(resolution_px / a) ** resolution_slope), a = the target's apparent size in pixels)", 0.0, 0.999),
    P("evidence.resolution_px", 4.0, "apparent size (pixels across: f * longer side / slant range) at "
      "which a target's detection probability is half p_detect: a frame that cannot resolve a target "
      "gives (almost) no evidence against it; 0: p_detect at every size", 0.0, 1000.0),
    P("evidence.resolution_slope", 4.0, "steepness of the detection probability in log apparent size "
      "(the exponent of resolution_px / a)", 0.1, 100.0),
    P("evidence.source_correlation", 0.25, "correlation of one UAV's frames: n frames count as "
      "n / (1 + (n - 1) * rho) independent ones (0: all independent, 1: one UAV counts once)", 0.0, 1.0),
    P("evidence.prior_log_odds", 0.0, "log-odds of existence before the first detection", -20.0, 20.0),
    P("evidence.confirm_log_odds", 2.2, "declare a target at this log-odds (2.2: p = 0.9)", -20.0, 50.0),
    P("evidence.drop_log_odds", -2.2, "prune a target at this log-odds (must be below confirm)", -50.0, 20.0),
)
del P

SPECS: dict[str, ParamSpec] = {s.name: s for s in PARAMETERS}


def _check_log_odds(p) -> None:
    if p.evidence_drop_log_odds >= p.evidence_confirm_log_odds:
        raise ValueError(f"evidence.drop_log_odds ({p.evidence_drop_log_odds}) must be "
                         f"below evidence.confirm_log_odds ({p.evidence_confirm_log_odds})")


FusionParams = params_class(
    "FusionParams", PARAMETERS,
    "Validated values of every parameter in `PARAMETERS` (attribute = name with '.' -> '_'; "
    "defaults and limits from the table).", __name__,
    namespace={"__post_init__": _check_log_odds})
