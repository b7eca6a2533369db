"""What `atr demo` writes after the run (see atr_ros/tools/demo.py and docs/demo.md): the bags
`atr evaluate` scores, the annotated frames, and the one-page summary.
"""
from __future__ import annotations

import math
import os

import numpy as np

#: per-frame topics of a simulated bag (suffixes of a UAV namespace)
TRUTH_SUFFIX, IMAGE_SUFFIX = "/ground_truth", "/camera/image_raw"


# --- the bags that are scored ----------------------------------------------------------------------

def scoring_bags(sim_bag: str, rec_bag: str, truth_out: str, rec_out: str, processed: set,
                 start_ns: int, end_ns: int) -> dict:
    """Write the two bags `atr evaluate` reads:

    - `truth_out`: the simulated bag less the ground truth and images of the frames no detector
      processed (dropped under load): the ROC curves then compare the detectors on the frames they
      looked at, and the demo reports the dropped frames beside them. Sim bags log every message
      at its stamp, so a frame is known by (namespace, log time).
    - `rec_out`: the recording less the `/atr/fused` messages the fusion published before it had
      any frame: those carry the wall clock's stamp, not bag time, and would be scored as maps
      that saw every target and found none.

    Every other message is copied byte for byte with its schema and QoS. Returns the counts."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import PointCloud2

    from atr_ros.bag.reader import BagReader
    from atr_ros.bag.writer import BagWriter
    from atr_ros.interfaces.convert import stamp_to_ns

    per_frame = (TRUTH_SUFFIX, IMAGE_SUFFIX)
    out = {"frames_scored": 0, "frames_not_scored": 0, "fused_maps": 0, "fused_maps_left_out": 0}
    with BagReader(sim_bag) as r, BagWriter(truth_out) as w:
        for m in r.messages():
            suffix = next((s for s in per_frame if m.topic.endswith(s)), None)
            if suffix is not None:
                seen = (m.topic[: -len(suffix)], m.log_time_ns) in processed
                if suffix == per_frame[0]:
                    out["frames_scored" if seen else "frames_not_scored"] += 1
                if not seen:
                    continue
            w.write_raw(m.topic, m.type_name, m.data, m.log_time_ns, offered_qos_profiles=r.offered_qos(m.topic),
                        publish_time_ns=m.publish_time_ns, definition=r.schema(m.topic))
    with BagReader(rec_bag) as r, BagWriter(rec_out) as w:
        for m in r.messages():
            if m.topic == "/atr/fused":
                stamp = stamp_to_ns(deserialize_message(bytes(m.data), PointCloud2).header.stamp)
                if not start_ns <= stamp <= end_ns:
                    out["fused_maps_left_out"] += 1
                    continue
                out["fused_maps"] += 1
            w.write_raw(m.topic, m.type_name, m.data, m.log_time_ns, offered_qos_profiles=r.offered_qos(m.topic),
                        publish_time_ns=m.publish_time_ns, definition=r.schema(m.topic))
    return out


# --- annotated frames ------------------------------------------------------------------------------

#: BGR of the ground truth drawn on the annotated frames (present; partly hidden)
TRUTH_BGR, HIDDEN_BGR = (255, 0, 255), (170, 170, 170)
#: annotated frames are scaled up to at least this many rows, so labels stay legible
MIN_ROWS = 480
#: undeclared candidates drawn per annotated frame (the best by score): a bright building can
#: hold dozens, whose labels would hide the frame
MAX_UNDECLARED_DRAWN = 8


def annotated_frame(gray: np.ndarray, detections: np.ndarray, truth: np.ndarray, camera, pose,
                    models, caption: str) -> np.ndarray:
    """The detector's annotated image (`atr_ros.interfaces.markers.annotate_image`: declared
    candidates as green squares with class and score, the others as amber circles, each sized
    like its class's footprint at its range) with the ground truth added as crosses (magenta:
    present, grey: partly hidden) and a caption strip; small frames are scaled up. Only the
    MAX_UNDECLARED_DRAWN best undeclared candidates are drawn. BGR uint8."""
    import cv2

    from atr_ros.interfaces.markers import annotate_image

    scale = max(1, MIN_ROWS // max(gray.shape[0], 1))
    undeclared = np.flatnonzero(detections["declared"] == 0)
    drop = undeclared[np.argsort(-detections["score"][undeclared], kind="stable")][MAX_UNDECLARED_DRAWN:]
    det = np.delete(detections, drop)
    radii = np.full(len(det), 10.0)
    if pose is not None and len(det):
        pts = np.stack([det["x"], det["y"], det["z"]], axis=1).astype(float)
        depth = pose.world_to_camera(pts)[:, 2]
        half = np.array([models[int(c)].longer_side / 2.0 if int(c) < len(models) else 1.0 for c in det["class_id"]])
        with np.errstate(invalid="ignore", divide="ignore"):
            radii = np.where(depth > 0, camera.fx * half / depth, 10.0)
    for k in ("u", "v"):           # pixel centres scale about the pixel's centre
        det[k] = (det[k] + 0.5) * scale - 0.5
    big = cv2.resize(np.asarray(gray, np.float32), None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    img = annotate_image(big, det, [m.name for m in models], radii * scale)
    for row in truth:
        u, v = (float(row["u"]) + 0.5) * scale - 0.5, (float(row["v"]) + 0.5) * scale - 0.5
        if math.isfinite(u) and math.isfinite(v):
            col = TRUTH_BGR if float(row["visible"]) >= 0.5 else HIDDEN_BGR
            cv2.drawMarker(img, (int(round(u)), int(round(v))), col, cv2.MARKER_CROSS, 16, 2, cv2.LINE_AA)
    strip = np.zeros((22, img.shape[1], 3), np.uint8)
    cv2.putText(strip, caption, (5, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return np.vstack([strip, img])


def pick_frames(keys: list, truth_frames: dict, detections: dict, per_uav: int) -> list:
    """Up to `per_uav` processed frames per namespace: those with the most targets present, then
    the most declared detections, earliest first on ties."""
    by_ns: dict[str, list] = {}
    for key in keys:
        if key in truth_frames:
            by_ns.setdefault(key[0], []).append(key)
    chosen = []
    for ns, ks in sorted(by_ns.items()):
        def rank(k):
            present = int((truth_frames[k].truth["visible"] >= 0.5).sum())
            return (-present, -int(detections[k]["declared"].sum()), k[1])
        chosen += sorted(sorted(ks, key=rank)[:per_uav], key=lambda k: k[1])
    return chosen


def draw_annotated(truth, detections: dict, models, folder: str, per_uav: int) -> list[tuple[str, str]]:
    """Annotated PNGs of a few processed frames per UAV in `folder`; [(file relative to the
    report, caption)]."""
    import cv2

    os.makedirs(folder, exist_ok=True)
    t0 = min((k[1] for k in truth.frames), default=0)
    chosen = pick_frames(sorted(detections), truth.frames, detections, per_uav)
    out = []
    for frame, gray, _ in truth.images(chosen):
        det = detections[frame.key]
        t = (frame.stamp_ns - t0) / 1e9
        present = int((frame.truth["visible"] >= 0.5).sum())
        undeclared = len(det) - int(det["declared"].sum())
        shown = f" ({MAX_UNDECLARED_DRAWN} best drawn)" if undeclared > MAX_UNDECLARED_DRAWN else ""
        caption = (f"{frame.source.lstrip('/')}  t = {t:.2f} s: {int(det['declared'].sum())} declared, "
                   f"{undeclared} others{shown}; {present} targets (+)")
        img = annotated_frame(gray, det, frame.truth, frame.camera, frame.pose, models, caption)
        name = f"{frame.source.strip('/').replace('/', '_')}_t{t:05.2f}.png"
        if not cv2.imwrite(os.path.join(folder, name), img):
            raise OSError(f"{os.path.join(folder, name)}: cannot write the annotated frame")
        out.append((os.path.join(os.path.basename(folder), name), caption))
    return sorted(out)


# --- the summary ---------------------------------------------------------------------------------

def _fmt(v, fmt=".3f") -> str:
    return "N/A" if v is None or (isinstance(v, float) and v != v) else format(v, fmt)


def summary_blocks(demo) -> list[tuple]:
    """The one-page summary (report.write_summary blocks) of a finished `Demo` run."""
    ev = demo.evaluation
    m = ev["methods"]
    sc = demo.scenario
    info = demo.info
    dual = m["dual"]
    blocks: list[tuple] = [
        ("h1", f"atr demo: {sc.name}"),
        ("p", (sc.description.strip() + " ") if sc.description else ""),
        ("p", f"Simulated **{info['frames']} frames** from {len(demo.uavs)} UAVs ({info['bag_span_s']:.1f} s of bag "
              f"time, seed {demo.args.seed if demo.args.seed is not None else sc.seed}), played over DDS at "
              f"x{demo.args.rate:g} to {len(demo.uavs)} `detector` processes, one `fusion` and `atr record` "
              f"(ROS_DOMAIN_ID {info['ros_domain_id']}); the recording scored by `atr evaluate`. "
              f"The whole run took **{demo.steps.elapsed():.0f} s**."),
        ("h2", "Results"),
    ]
    rows = [[f"single frame, {s.lstrip('/')}", _fmt(p["pd"]), _fmt(p["fa_per_frame"]), p["frames"], ""]
            for s, p in dual["per_source"].items() if p]
    op = dual["operating"]
    rows.append(["single frame, all UAVs", _fmt(op["pd"]), _fmt(op["fa_per_frame"]), op["frames"], _fmt(dual["auc"])])
    if "fused" in m:
        fu = m["fused"]
        if fu.get("final_map"):
            fm = fu["final_map"]
            rows.append(["fused, final map", _fmt(fm["pd"]), _fmt(fm["fa_per_frame"]), "1 map",
                         _fmt((m.get("fused_final") or {}).get("auc"))])
        if fu.get("operating"):
            rows.append(["fused, every map", _fmt(fu["operating"]["pd"]), _fmt(fu["operating"]["fa_per_frame"]),
                         f"{fu['operating']['frames']} maps", _fmt(fu["auc"])])
    for name, label in (("single", "single statistic S (same frames)"),
                        ("matchtemplate", "OpenCV matchTemplate (same frames)"),
                        ("haar", "Haar cascade (same frames)")):
        if name in m:
            rows.append([label, "", "", "", _fmt(m[name]["auc"])])
    blocks += [
        ("table", ["output", "Pd at the configured thresholds", "false alarms per frame (or map)", "frames",
                   f"ROC area (≤ {ev['fa_max']:g} FA per frame or map)"], rows),
        ("p", f"{ev['frames']} frames scored, {ev['present']} targets present in them (visible ≥ 0.5). "
              "Thresholds (t1, t2) per class: " + ", ".join(f"{c} ({t[0]:.2f}, {t[1]:.2f})"
                                                          for c, t in zip(ev["classes"], ev["thresholds"])) + "."),
        ("img", "evaluation/roc.png", "ROC: Pd against false alarms per frame; stars: the configured thresholds"),
    ]
    if os.path.exists(os.path.join(demo.report, "evaluation", "roc_fused.png")):
        blocks.append(("img", "evaluation/roc_fused.png", "Single-frame detections against the fused maps"))
    if demo.map_counts is not None:
        c = demo.map_counts
        blocks += [("h2", "Fused map"),
                   ("img", "fused_map.png",
                    f"The last fused map over the truth: {c.hits} of {c.present} seen targets found, "
                    f"{c.false_alarms} declared false alarms, {c.tentative} tentative; {c.unseen} targets no UAV saw. "
                    "Lines: the UAVs' camera positions; shading: the ground the processed frames covered.")]
    else:
        blocks += [("h2", "Fused map"), ("p", "The fusion published no map with a stamp in bag time.")]
    urows = []
    for u in demo.uavs.values():
        skipped = ", ".join(f"{k} {v}" for k, v in sorted(u.skipped.items()) if v) or "0"
        urows.append([u.ns.lstrip("/"), u.played, u.received, u.processed, u.dropped, skipped,
                      _fmt(u.frame_time_ms, ".0f"), _fmt(u.latency_ms, ".0f"), u.recorded, u.declared,
                      u.fused_frames, u.fused_late, u.dropped_late])
    sc_counts = info.get("scoring", {})
    blocks += [
        ("h2", "Frames through the live pipeline"),
        ("table", ["UAV", "images played", "received", "processed", "dropped", "skipped", "frame time ms",
                   "latency ms", "detection msgs recorded", "declared", "fused", "of them out of order",
                   "dropped as late"], urows),
        ("p", "Each detector keeps only the newest image: one that arrives while it is busy replaces the "
              "waiting one, which counts as dropped (its /diagnostics say so). Frame time is the pipeline's "
              "time per frame, latency from receipt to publication (means, from the detectors' last "
              f"/diagnostics). Scored: the {sc_counts.get('frames_scored', 0)} processed frames; the "
              f"{sc_counts.get('frames_not_scored', 0)} frames no detector processed are left out of the ROC "
              "curves (the comparison methods run on the same frames). The fusion holds frames for "
              f"{demo.info['fusion_overrides']['reorder_window']:.1f} s of bag time to fuse them in stamp "
              "order; a frame later than that is fused out of order, one older than its own UAV's last "
              "fused frame is dropped."),
        ("h2", "Annotated frames"),
        ("p", "Green squares: declared (class, score); amber circles: candidates below a threshold (score; "
              f"the {MAX_UNDECLARED_DRAWN} best per frame); "
              "magenta crosses: true targets present (visible ≥ 0.5), grey: partly hidden."),
    ]
    blocks += [("img", f, cap) for f, cap in demo.annotated]
    blocks += [
        ("h2", "Steps"),
        ("table", ["step", "seconds"], [[n, f"{d:.1f}"] for n, d in demo.steps.durations]),
        ("h2", "Files"),
        ("p", "`evaluation/summary.html`: the full evaluation (every ROC, the threshold sweeps, the per-frame "
              "table of thesis Table 3.1, CSV of every point); `fused_map.png`; `annotated/`; `logs/`: every "
              "process' log; `run.json`: the numbers of this page"
              + ("; `bags/`: the simulated bag and the recording." if demo.args.keep_bags else ".")),
    ]
    notes = list(ev.get("notes", [])) + list(demo.notes)
    if sc_counts.get("fused_maps_left_out"):
        notes.append(f"{sc_counts['fused_maps_left_out']} /atr/fused message(s) published before the fusion had "
                     "any frame (stamped with the wall clock, not bag time) are not scored.")
    if notes:
        blocks += [("h2", "Notes")] + [("p", n) for n in notes]
    return [b for b in blocks if not (b[0] == "p" and not b[1])]
