"""Hand-made detection frames for the fusion tests (no tests here; imported by test_fusion_*.py).

`thesis_ch5_frames()` is the thesis' chapter 5 case: one UAV flying left to right at constant
altitude over three spheres and a similar box, four frames, each displaced by a quarter of the
image width; the box scores high in the first two frames only, sphere c is half hidden by a tree
in the first frame (a lower first metric than the box and a failed second one).
"""
from __future__ import annotations

import numpy as np

from atr_ros.core.camera import CameraPose, PinholeCamera, project_world
from atr_ros.core.footprint import FrameView
from atr_ros.core.fusion import ClassInfo
from atr_ros.core.records import DETECTION_DTYPE

BOX, SPHERE = 0, 1
CLASSES = [ClassInfo("box", 2.0, np.pi / 2), ClassInfo("sphere", 1.6, 0.0)]
T1, T2 = 0.80, 0.70


def hand_params(**changes):
    """FusionParams for the hand-made frames: their scores are on the thesis' scale (single-frame
    pair T1, T2 = 0.8, 0.7), so the fusion's threshold pairs, miss pairs and score calibration are
    pinned to it here, whatever the shipped defaults (chosen on the real detector's output).
    Any namespace is fused (the default takes /uav* only)."""
    from atr_ros.core.fusion import FusionParams
    base = dict(uav_namespaces=("/**",),     # the node tests give each test UAV a namespace of its own
                geometric_t1=T1, geometric_t2=T2, geometric_miss_z1=0.6, geometric_miss_z2=0.5,
                relative_t1=T1, relative_t2=T2, relative_miss_z1=0.6, relative_miss_z2=0.5,
                evidence_z1_weight=0.5, evidence_score_offset=0.80, evidence_score_slope=20.0, evidence_max_llr=4.0,
                evidence_p_detect=0.7, evidence_source_correlation=0.25)
    base.update(changes)
    return FusionParams(**base)


def write_params_file(path, params=None) -> str:
    """A ROS params file (the node's and `atr fuse --params` layout) holding `params`
    (default: `hand_params()`), input_topics left out (the node declares it on its own)."""
    import yaml
    values: dict = {}
    for name, v in (params or hand_params()).to_ros().items():
        if name == "input_topics":
            continue
        group, _, key = name.rpartition(".")
        (values.setdefault(group, {}) if group else values)[key] = v
    with open(path, "w") as f:
        yaml.safe_dump({"/**": {"ros__parameters": values}}, f)
    return str(path)

# 320 x 240 nadir camera at 40 m: 0.125 m per pixel, 40 m x 30 m on the ground.
CAMERA = PinholeCamera(320.0, 320.0, 159.5, 119.5, 320, 240)
ALTITUDE = 40.0
STEP_M = 10.0            # a quarter of the 40 m footprint width (D = W / 4)

#: name -> (world x, y, class the detector reports)
OBJECTS = {
    "sphere_b": (14.0, 8.0, SPHERE),
    "box_a": (18.0, 4.0, SPHERE),       # a box that the sphere templates fit almost as well
    "sphere_c": (16.0, -2.0, SPHERE),   # half behind a tree in the first frame
    "sphere_d": (12.0, -9.0, SPHERE),
}
#: per frame (z1, z2) or None (no candidate: below the detector's T1)
SCORES = {
    "sphere_b": [(0.92, 0.88), (0.93, 0.90), (0.91, 0.87), (0.94, 0.90)],
    "box_a": [(0.90, 0.80), (0.86, 0.74), None, (0.81, 0.55)],
    "sphere_c": [(0.82, 0.65), (0.90, 0.86), (0.91, 0.88), (0.92, 0.87)],
    "sphere_d": [(0.91, 0.86), (0.92, 0.89), (0.93, 0.88), (0.90, 0.87)],
}
SPHERES = ("sphere_b", "sphere_c", "sphere_d")


def pose_at(k: int) -> CameraPose:
    return CameraPose.looking_down((STEP_M * k, 0.0, ALTITUDE), 90.0, 0.0)


def make_detections(items, pose: CameraPose | None, rng, pos_sigma=0.1, px_sigma=0.5,
                    camera: PinholeCamera = CAMERA) -> np.ndarray:
    """DETECTION_DTYPE records for [(x, y, class_id, z1, z2)], projected through `pose`."""
    out = np.zeros(len(items), DETECTION_DTYPE)
    for rec, (x, y, cls, z1, z2) in zip(out, items):
        if pose is not None:
            uv, _, _ = project_world(camera, pose, np.array([[x, y, 0.0]]))
            rec["u"], rec["v"] = uv[0] + rng.normal(0, px_sigma, 2)
        else:
            rec["u"] = rec["v"] = np.nan
        rec["x"], rec["y"] = np.array([x, y]) + rng.normal(0, pos_sigma, 2)
        rec["z"] = 0.0
        rec["z1"], rec["z2"] = z1, z2
        rec["score"] = 0.5 * z1 + 0.5 * z2
        rec["azimuth"] = 0.0
        rec["class_id"] = cls
        rec["declared"] = int(z1 >= T1 and z2 >= T2)
    return out


def thesis_ch5_frames(seed: int = 0, stamp0_ns: int = 1_000_000_000, dt_ns: int = 1_000_000_000):
    """[(stamp_ns, detections, FrameView)] of the four frames."""
    rng = np.random.default_rng(seed)
    frames = []
    for k in range(4):
        pose = pose_at(k)
        items = [(x, y, cls, *SCORES[name][k]) for name, (x, y, cls) in OBJECTS.items()
                 if SCORES[name][k] is not None]
        frames.append((stamp0_ns + k * dt_ns, make_detections(items, pose, rng),
                       FrameView(CAMERA, pose, 0.0, 500.0)))
    return frames


def nearest(fused: np.ndarray, x: float, y: float) -> tuple[float, int]:
    """(distance, index) of the fused target nearest to (x, y); (inf, -1) when none."""
    if len(fused) == 0:
        return np.inf, -1
    d = np.hypot(fused["x"] - x, fused["y"] - y)
    i = int(np.nanargmin(d)) if np.isfinite(d).any() else -1
    return (float(d[i]), i) if i >= 0 else (np.inf, -1)


# --- a DDS peer for the node tests ------------------------------------------------------------------

def ros_env(tmp) -> dict:
    """The environment of a ROS child process: this one's (ROS_DOMAIN_ID included), logs in tmp."""
    import os
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    env["ROS_LOG_DIR"] = str(tmp / "roslog")
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return env


class FusionPeer:
    """A node in the test process that collects /atr/fused, /atr/fused_markers and the fusion's
    /diagnostics, and can publish UAV inputs (detections, pose, camera_info) in any namespace."""

    def __init__(self, name: str = "fusion_test_peer"):
        import threading

        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import PointCloud2
        from visualization_msgs.msg import MarkerArray

        from atr_ros.interfaces.qos import reliable_qos

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.lock = threading.Lock()
        self.fused: list[tuple[int, np.ndarray, str, int]] = []      # (stamp, records, frame_id, bytes)
        self.markers: list = []
        self.statuses: dict[str, dict] = {}                          # status name -> latest values
        self.publishers: dict[str, dict] = {}
        q = reliable_qos(depth=50)
        self.node.create_subscription(PointCloud2, "/atr/fused", self._on_fused, q)
        self.node.create_subscription(MarkerArray, "/atr/fused_markers", self._on_markers, q)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, q)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._running = True
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        while self._running and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def _on_fused(self, msg):
        from atr_ros.core.records import FUSED_DTYPE
        from atr_ros.interfaces.convert import pointcloud2_to_records, stamp_to_ns
        with self.lock:
            self.fused.append((stamp_to_ns(msg.header.stamp), pointcloud2_to_records(msg, FUSED_DTYPE),
                               msg.header.frame_id, len(bytes(msg.data))))

    def _on_markers(self, msg):
        with self.lock:
            self.markers.append(msg)

    def _on_diag(self, msg):
        from atr_ros.nodes.diagnostics import status_values
        for st in msg.status:
            if st.name.startswith("atr_ros fusion: "):
                with self.lock:
                    self.statuses[st.name[len("atr_ros fusion: "):]] = {
                        "level": int.from_bytes(st.level, "little") if isinstance(st.level, bytes) else int(st.level),
                        "message": st.message, **status_values(st)}

    def uav(self, ns: str):
        """Publishers of UAV `ns`: detections (reliable, as the detector), pose and camera_info."""
        from geometry_msgs.msg import PoseStamped
        from sensor_msgs.msg import CameraInfo, PointCloud2

        from atr_ros.interfaces.qos import reliable_qos
        if ns not in self.publishers:
            q = reliable_qos(depth=50)
            self.publishers[ns] = {
                "detections": self.node.create_publisher(PointCloud2, f"{ns}/atr/detections", q),
                "pose": self.node.create_publisher(PoseStamped, f"{ns}/pose", q),
                "camera_info": self.node.create_publisher(CameraInfo, f"{ns}/camera/camera_info", q)}
        return self.publishers[ns]

    def wait_matched(self, ns: str, timeout: float = 20.0) -> bool:
        import time
        pubs, end = self.uav(ns), time.monotonic() + timeout
        while time.monotonic() < end:
            if all(p.get_subscription_count() > 0 for p in pubs.values()):
                return True
            time.sleep(0.05)
        return False

    def send_frame(self, ns: str, stamp_ns: int, detections: np.ndarray, camera=None, pose=None,
                   frame_id: str = "map") -> None:
        """camera_info and pose (when given) first, then the detections, all stamped `stamp_ns`."""
        import time

        from atr_ros.interfaces.convert import (camera_pose_to_pose, camera_to_camera_info, make_header,
                                           records_to_pointcloud2)
        pubs = self.uav(ns)
        header = make_header(stamp_ns, frame_id)
        if camera is not None:
            pubs["camera_info"].publish(camera_to_camera_info(camera, header))
        if pose is not None:
            pubs["pose"].publish(camera_pose_to_pose(pose, header))
        if camera is not None or pose is not None:
            time.sleep(0.02)
        pubs["detections"].publish(records_to_pointcloud2(detections, header))

    def latest_fused(self):
        with self.lock:
            return self.fused[-1] if self.fused else None

    def wait_for(self, predicate, timeout: float = 15.0):
        """Wait until predicate(self) is truthy; returns its last value."""
        import time
        end = time.monotonic() + timeout
        while True:
            with self.lock:
                v = predicate(self)
            if v or time.monotonic() > end:
                return v
            time.sleep(0.05)

    def close(self):
        self._running = False
        self._thread.join(timeout=2.0)
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


# --- single frame against fused, scored per frame ------------------------------------------------

def load_truth(sim_bag: str) -> tuple[dict, np.ndarray | None]:
    """{(ns, stamp_ns): GROUND_TRUTH_DTYPE records} of a simulated bag, and its /scenario/targets."""
    from atr_ros.bag.reader import BagReader
    from atr_ros.core.records import GROUND_TRUTH_DTYPE
    from atr_ros.interfaces.convert import pointcloud2_to_records, stamp_to_ns
    truth, scenario = {}, None
    with BagReader(sim_bag) as r:
        topics = [t for t in r.topics if t.endswith("/ground_truth")]
        for topic, msg, _ in r.decoded(topics=topics):
            truth[(topic[: -len("/ground_truth")], stamp_to_ns(msg.header.stamp))] = \
                pointcloud2_to_records(msg, GROUND_TRUTH_DTYPE)
        if "/scenario/targets" in r.topics:
            for _, msg, _ in r.decoded(topics=["/scenario/targets"]):
                scenario = pointcloud2_to_records(msg)
    return truth, scenario


def _score(ns, stamp, truth, cands, models, view):
    from atr_ros.core.evaluate import FALSE_ALARM, HIT, ground_gates, match, pixel_gates, prepare_frame
    pg = pixel_gates(truth, models, view.camera, view.pose) if view is not None else np.full(len(truth), np.nan)
    fr = prepare_frame(ns, stamp, truth, cands, ground_gates(truth["class_id"], models), pg)
    out = match(fr)
    return int((out == HIT).sum()), int((out == FALSE_ALARM).sum()), fr.n_present


def single_vs_fused(frames, truth: dict, models, params, method: str | None = None) -> dict:
    """Per UAV: (hits, present, false alarms, frames) of its own declared detections and of the
    fused declared targets inside the same frame's view at that moment (fused from every frame
    stamped up to then, any UAV). Frames: `atr_ros.tools.fuse.load_detection_frames` output."""
    from atr_ros.core.fusion import class_infos, make_fuser
    fuser = make_fuser(method or params.method, params, class_infos(models))
    half = np.array([0.5 * m.longer_side for m in models])
    res: dict[str, dict[str, list[int]]] = {}
    i = 0
    while i < len(frames):
        j = i
        while j < len(frames) and frames[j].stamp_ns == frames[i].stamp_ns:
            fuser.add_frame(frames[j].ns, frames[j].stamp_ns, frames[j].records, frames[j].view)
            j += 1
        fuser.flush()
        fused = fuser.fused(frames[i].stamp_ns)
        fused = fused[fused["declared"] == 1]
        for f in frames[i:j]:
            gt = truth.get((f.ns, f.stamp_ns))
            if gt is None or f.view is None:
                continue
            r = res.setdefault(f.ns, {"single": [0, 0, 0, 0], "fused": [0, 0, 0, 0]})
            single = f.records[f.records["declared"] == 1]
            xy = np.column_stack([fused["x"], fused["y"]]).astype(float)
            # the fused targets whose centre projects into this image: the truth lists every target
            # in the image (the partly visible as don't care), so this is the frame's own footing
            seen = f.view.contains(xy, 0.0) if len(fused) else np.zeros(0, bool)
            cands = np.zeros(int(seen.sum()), DETECTION_DTYPE)
            for name in ("x", "y", "z", "score", "azimuth", "class_id", "declared"):
                cands[name] = fused[name][seen]
            if len(cands):
                uv, _ = f.view.pixels(xy[seen])
                cands["u"], cands["v"] = uv[:, 0], uv[:, 1]
            for key, c in (("single", single), ("fused", cands)):
                h, fa, n = _score(f.ns, f.stamp_ns, gt, c, models, f.view)
                r[key][0] += h
                r[key][1] += n
                r[key][2] += fa
                r[key][3] += 1
        i = j
    return res


def pd_fa(counts) -> tuple[float, float]:
    hits, present, fa, frames = counts
    return (hits / present if present else float("nan")), (fa / frames if frames else float("nan"))
