"""Helpers of the detector tests (no tests here): synthetic frames rendered through the real
camera from the target models, the messages of a frame, and a DDS peer that talks to a running
detector process (publishes its inputs, collects its outputs and diagnostics)."""
from __future__ import annotations

import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

from atr_ros.core.camera import CameraPose, PinholeCamera, project_world
from atr_ros.core.models import TargetModel
from atr_ros.core.records import DETECTION_DTYPE
from atr_ros.core.templates import TemplateBank
from atr_ros.core.types import Template
from atr_ros.core.operators import window_centre
from ros_peer import SpinningNode

REPO = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent
SMALL_TARGETS = """targets:
  - name: box
    shape: box
    size: [2.0, 2.0, 1.0]
    thresholds: {t1: 0.80, t2: 0.70}
  - name: sphere
    shape: sphere
    radius: 0.8
    thresholds: {t1: 0.80, t2: 0.70}
"""


def paste(image: np.ndarray, t: Template, u: float, v: float, value: float) -> None:
    """Draw silhouette `t` so that its footprint centre lands on pixel (u, v)."""
    J, K = t.mask.shape
    cj, ck = window_centre(J, K)
    r0 = int(round(v - t.offset[0])) - cj
    c0 = int(round(u - t.offset[1])) - ck
    H, W = image.shape
    rr0, cc0 = max(r0, 0), max(c0, 0)
    rr1, cc1 = min(r0 + J, H), min(c0 + K, W)
    if rr0 >= rr1 or cc0 >= cc1:
        return
    m = t.mask[rr0 - r0:rr1 - r0, cc0 - c0:cc1 - c0] > 0
    image[rr0:rr1, cc0:cc1][m] = value


def synthetic_frame(models: list[TargetModel], camera: PinholeCamera, pose: CameraPose,
                    targets: list[tuple[int, float, float, float]], seed: int = 0,
                    ground: float = 0.15, bright: float = 0.95, noise: float = 0.03) -> np.ndarray:
    """A float32 frame: dark noisy ground with bright targets (class_id, x, y, yaw) rendered
    through the camera from their meshes (TemplateBank.silhouette, uncached)."""
    bank = TemplateBank(models)
    rng = np.random.default_rng(seed)
    img = (ground + noise * rng.standard_normal((camera.height, camera.width))).astype(np.float32)
    for cid, x, y, yaw in targets:
        g = np.array([x, y, 0.0])
        t = bank.silhouette(models[cid], camera, pose, g, yaw)
        uv, _, _ = project_world(camera, pose, g[None])
        paste(img, t, uv[0, 0], uv[0, 1], bright)
    return np.clip(img, 0.0, 1.0)


def match(dets: np.ndarray, truth: list[tuple[int, float, float]], gate: float) -> tuple[int, int]:
    """(targets found, false alarms) among the declared detections: a target is found by a
    declared detection of its class within `gate` metres; every other declared one is false."""
    declared = dets[dets["declared"] == 1]
    used = np.zeros(len(declared), bool)
    found = 0
    for cid, x, y in truth:
        d = np.hypot(declared["x"] - x, declared["y"] - y)
        d[(declared["class_id"] != cid) | used] = np.inf
        if len(d) and d.min() <= gate:
            used[int(np.argmin(d))] = True
            found += 1
    return found, int((~used).sum())


# --- messages -------------------------------------------------------------------------------

def named_at_nadir(params: dict, azimuths) -> dict[str, int]:
    """Two spheres and two slightly smaller upright cylinders at nadir (the simulator's renderer,
    suite_targets.yaml's classes), lit by a 60 degree sun from each of `azimuths`: per class, how
    many of its targets the pipeline with these params-file values declares with their class."""
    from atr_ros.nodes.detector_step import step_from_params_file_values
    from atr_ros.sim.frames import Simulator
    from atr_ros.sim.render import Lighting, sun_vector
    from atr_ros.sim.scenario import scenario_from_dict

    targets = str(REPO / "config" / "suite_targets.yaml")
    classes = [{"name": "box", "shape": "box", "size": [2.0, 2.0, 1.0]},
               {"name": "sphere", "shape": "sphere", "radius": 0.8},
               {"name": "cylinder", "shape": "cylinder", "radius": 0.7, "height": 1.2}]
    placed = [("sphere", (-4.0, 0.0)), ("cylinder", (4.0, 0.0)), ("sphere", (0.0, 5.0)), ("cylinder", (0.0, -5.0))]
    doc = {"frames": 1, "ground": {"material": "grass", "albedo": 0.25, "variation": 0.0}, "classes": classes,
           "targets": [{"class": c, "position": list(p), "albedo": 0.8} for c, p in placed],
           "trees": [], "runways": [], "uavs": [{"trajectory": {"type": "straight", "start": [0, 0], "altitude": 30}}]}
    sim = Simulator(scenario_from_dict(doc, source="test.yaml"), seed=0)
    camera = PinholeCamera.from_fov(640, 480, 60.0)
    pose = CameraPose.looking_down([0.0, 0.0, 38.0], 90.0, 0.0)
    where = project_world(camera, pose, np.array([[x, y, 0.0] for _, (x, y) in placed]))[0]
    pipe = step_from_params_file_values(params, "test.yaml", targets, warn=lambda text: None).pipeline
    right = {"sphere": 0, "cylinder": 0}
    for azimuth in azimuths:
        light = Lighting(sun=sun_vector(azimuth, 60.0), intensity=0.7, ambient=0.25, shadows=True)
        image = np.round(np.clip(sim.renderer.render(camera, pose, light).radiance, 0, 1) * 255) / 255
        found = pipe.process(image.astype(np.float32), camera, pose)
        found = found[found["declared"] == 1]
        for (name, _), (u, v) in zip(placed, where):
            here = found[np.hypot(found["u"] - u, found["v"] - v) <= 4]
            right[name] += int(len(here) > 0 and pipe.models[int(here["class_id"][0])].name == name)
    return right


def frame_messages(gray, camera, pose, stamp_ns: int, encoding: str = "mono8", world="map"):
    """(camera_info, pose, image) messages of one frame, all stamped `stamp_ns`."""
    from atr_ros.interfaces.convert import array_to_image, camera_pose_to_pose, camera_to_camera_info, make_header
    if encoding == "mono8":
        arr = (np.clip(gray, 0, 1) * 255 + 0.5).astype(np.uint8)
    elif encoding == "32FC1":
        arr = gray.astype(np.float32)
    else:
        raise ValueError(encoding)
    info = camera_to_camera_info(camera, make_header(stamp_ns, "camera_optical"))
    pose_msg = camera_pose_to_pose(pose, make_header(stamp_ns, world))
    image = array_to_image(arr, encoding, make_header(stamp_ns, "camera_optical"))
    return info, pose_msg, image


def ros_env(tmp: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    env["ROS_LOG_DIR"] = str(tmp / "roslog")
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return env


class DetectorPeer(SpinningNode):
    """A node in the test process: publishes a detector's inputs in namespace `ns` and collects
    its detections (by stamp), annotated images and diagnostics."""

    def __init__(self, ns: str, name: str = "detector_test_peer"):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped
        from sensor_msgs.msg import CameraInfo, Image, PointCloud2
        from visualization_msgs.msg import MarkerArray

        from atr_ros.interfaces.qos import reliable_qos

        super().__init__(name, namespace=ns)
        self.ns = ns
        q = reliable_qos(depth=50)
        self.pub_info = self.node.create_publisher(CameraInfo, "camera/camera_info", q)
        self.pub_pose = self.node.create_publisher(PoseStamped, "pose", q)
        self.pub_image = self.node.create_publisher(Image, "camera/image_raw", q)
        self.lock = threading.Lock()
        self.detections: dict[int, np.ndarray] = {}
        self.markers: dict[int, object] = {}
        self.annotated: dict[int, object] = {}
        self.diagnostics: list[dict] = []
        self.node.create_subscription(PointCloud2, "atr/detections", self._on_det, q)
        self.node.create_subscription(MarkerArray, "atr/markers", self._on_markers, q)
        self.node.create_subscription(Image, "atr/annotated", self._on_annotated, q)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, q)
        self.start()

    def _on_det(self, msg):
        from atr_ros.interfaces.convert import pointcloud2_to_records, stamp_to_ns
        with self.lock:
            self.detections[stamp_to_ns(msg.header.stamp)] = (pointcloud2_to_records(msg, DETECTION_DTYPE),
                                                              msg.header.frame_id)

    def _on_markers(self, msg):
        from atr_ros.interfaces.convert import stamp_to_ns
        with self.lock:
            if msg.markers:
                self.markers[stamp_to_ns(msg.markers[0].header.stamp)] = msg

    def _on_annotated(self, msg):
        from atr_ros.interfaces.convert import stamp_to_ns
        with self.lock:
            self.annotated[stamp_to_ns(msg.header.stamp)] = msg

    def _on_diag(self, msg):
        from atr_ros.nodes.diagnostics import status_values
        for st in msg.status:
            if st.name.endswith(f"{self.ns}/detector"):
                with self.lock:
                    self.diagnostics.append({"level": st.level, "message": st.message,
                                             "hardware_id": st.hardware_id, **status_values(st)})

    def wait_for_subscribers(self, timeout: float = 15.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if (self.pub_image.get_subscription_count() and self.pub_pose.get_subscription_count()
                    and self.pub_info.get_subscription_count()):
                return True
            time.sleep(0.05)
        return False

    def send(self, info=None, pose=None, image=None, gap: float = 0.01) -> None:
        for pub, msg in ((self.pub_info, info), (self.pub_pose, pose), (self.pub_image, image)):
            if msg is not None:
                pub.publish(msg)
                time.sleep(gap)

    def wait_detections(self, stamp_ns: int, timeout: float = 15.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self.lock:
                if stamp_ns in self.detections:
                    return self.detections[stamp_ns]
            time.sleep(0.02)
        return None

    def counter(self, key: str) -> int:
        with self.lock:
            if not self.diagnostics:
                return 0
            return int(float(self.diagnostics[-1].get(key, 0)))

    def latest_diagnostics(self) -> dict:
        with self.lock:
            return dict(self.diagnostics[-1]) if self.diagnostics else {}

    def wait_counter(self, key: str, above: int, timeout: float = 10.0) -> int:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            v = self.counter(key)
            if v > above:
                return v
            time.sleep(0.05)
        return self.counter(key)


# --- bags ----------------------------------------------------------------------------------

BAG_START_NS = 1_700_000_000_000_000_000
BAG_PERIOD_NS = 100_000_000


def uav_pose(k: int, ns_index: int) -> CameraPose:
    """UAV `ns_index` flying east at 10 m/s, 30 m up, camera 70 degrees down, heading north."""
    return CameraPose.looking_down([-4.0 + 1.0 * k + 3.0 * ns_index, -14.0 - 2.0 * ns_index, 30.0], 70.0)


def write_synthetic_bag(path, models, truth, frames: int = 6, namespaces=("/uav1", "/uav2"),
                        camera: PinholeCamera | None = None, spoil: dict | None = None) -> list[int]:
    """A bag like the simulator's (per namespace camera_info, pose, image with the same stamp,
    log time = stamp) of synthetic frames of `truth` [(class_id, x, y, yaw)]; returns the
    stamps. `spoil` = {(ns, k): 'nan_pose'} damages single frames' poses."""
    from atr_ros.bag.writer import BagWriter
    camera = camera or PinholeCamera.from_fov(320, 240, 60.0)
    spoil = spoil or {}
    stamps = [BAG_START_NS + k * BAG_PERIOD_NS for k in range(frames)]
    with BagWriter(path) as w:
        for k, stamp in enumerate(stamps):
            for i, ns in enumerate(namespaces):
                pose = uav_pose(k, i)
                gray = synthetic_frame(models, camera, pose, truth, seed=100 * i + k)
                info, pose_msg, image = frame_messages(gray, camera, pose, stamp)
                if spoil.get((ns, k)) == "nan_pose":
                    pose_msg.pose.orientation.w = float("nan")
                w.write(f"{ns}/camera/camera_info", info, stamp)
                w.write(f"{ns}/pose", pose_msg, stamp)
                w.write(f"{ns}/camera/image_raw", image, stamp)
    return stamps
