"""`simulate(scenario, out_path, seed)`: render a scenario into a rosbag2-compatible MCAP bag.

Per UAV namespace /NAME (default /uav1, /uav2, ...), for every frame, all stamped alike and
logged at that stamp:

- ``NAME/camera/image_raw``  sensor_msgs/Image (mono8 or rgb8), frame ``NAME/camera_optical``,
  offered as a camera driver offers it (`camera_qos`: reliable, keep last 10), so a reliable
  image view (RViz) shows what `atr play` publishes and the best-effort detector takes it too;
- ``NAME/camera/camera_info`` sensor_msgs/CameraInfo (K from resolution and horizontal FOV,
  plumb_bob, D = 0), same frame;
- ``NAME/pose`` geometry_msgs/PoseStamped of the optical frame in the world frame, *with* the
  scenario's pose noise (what an autopilot would report);
- ``NAME/ground_truth`` sensor_msgs/PointCloud2 (GROUND_TRUTH_DTYPE) in the world frame: every
  target with part of its silhouette in the image, u, v from the *true* pose, and the visible
  fraction from the render.

Plus ``/scenario/targets`` once, at the start (reliable, transient-local): every target of the
scene with u = v = NaN and visible = 1, the full truth for evaluating fused maps.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

from atr_ros.bag.writer import BagWriter
from atr_ros.interfaces.convert import (array_to_image, camera_pose_to_pose, camera_to_camera_info,
                                   make_header, records_to_pointcloud2)
from atr_ros.interfaces.qos import camera_qos, latched_qos, reliable_qos
from atr_ros.sim.frames import Simulator
from atr_ros.sim.progress import Progress
from atr_ros.sim.scenario import Scenario

SCENE_TOPIC = "/scenario/targets"


def topics_of(uav_name: str) -> dict[str, str]:
    ns = "/" + uav_name
    return {"image": f"{ns}/camera/image_raw", "camera_info": f"{ns}/camera/camera_info",
            "pose": f"{ns}/pose", "ground_truth": f"{ns}/ground_truth"}


@dataclass
class SimulationSummary:
    path: str
    frames: int
    messages: int
    targets: int
    uavs: list[str]
    seconds: float


def _write_frames(bag: BagWriter, scenario: Scenario, sim: Simulator, schedule, bar: Progress) -> None:
    enc = scenario.sensor.encoding
    for stamp, ui, k in schedule:
        f = sim.frame(ui, k)
        name = f.uav.name
        tp = topics_of(name)
        cam_header = make_header(stamp, f"{name}/camera_optical")
        map_header = make_header(stamp, scenario.frame_id)
        bag.write(tp["image"], array_to_image(f.image, enc, cam_header), stamp, qos=camera_qos())
        bag.write(tp["camera_info"], camera_to_camera_info(f.camera, cam_header), stamp, qos=camera_qos())
        bag.write(tp["pose"], camera_pose_to_pose(f.pose, map_header), stamp, qos=reliable_qos())
        bag.write(tp["ground_truth"], records_to_pointcloud2(f.ground_truth, map_header), stamp,
                  qos=reliable_qos())
        bar.update()


def simulate(scenario: Scenario, out_path: str, seed: int | None = None,
             progress: bool = True) -> SimulationSummary:
    """Render every frame of `scenario` into the bag `out_path` (written to a temporary file
    and renamed on success: a failure leaves no partial bag). Raises ValueError (BagError,
    ScenarioError) with a message naming the file and the problem."""
    import time
    t0 = time.monotonic()
    sim = Simulator(scenario, seed)
    schedule = sim.schedule()
    bar = Progress(len(schedule), label=f"simulate {scenario.name}", enabled=progress)
    truth = sim.scene_truth()
    with BagWriter(out_path) as bag:
        start = schedule[0][0] if schedule else scenario.start_time_ns
        bag.write(SCENE_TOPIC, records_to_pointcloud2(truth, make_header(start, scenario.frame_id)),
                  start, qos=latched_qos())
        _write_frames(bag, scenario, sim, schedule, bar)
        messages = bag.message_count
    bar.close()
    return SimulationSummary(path=os.fspath(out_path), frames=len(schedule), messages=messages,
                             targets=len(truth), uavs=[u.name for u in scenario.uavs],
                             seconds=time.monotonic() - t0)


def simulate_scenes(scenarios: list[Scenario], out_path: str, progress: bool = True,
                    label: str = "simulate") -> SimulationSummary:
    """Render several scenarios (each a scene of its own, with its own seed) into one bag, one
    after the other: their UAV names must differ (each UAV keeps its namespace) and each
    scenario's frames must start after the previous one's last frame, so the bag stays in time
    order. There is no /scenario/targets (the scenes do not share a world); per-frame ground
    truth is as `simulate` writes it. Same scenarios, same bytes."""
    import time
    t0 = time.monotonic()
    names: set[str] = set()
    sims, schedules, last = [], [], None
    for sc in scenarios:
        own = [u.name for u in sc.uavs]
        if names & set(own):
            raise ValueError(f"{sc.source}: UAV name(s) {', '.join(sorted(names & set(own)))} used by "
                             "another scenario of the same bag")
        names |= set(own)
        sim = Simulator(sc)
        schedule = sim.schedule()
        if schedule and last is not None and schedule[0][0] <= last:
            raise ValueError(f"{sc.source}: its first frame ({schedule[0][0]} ns) is not after the previous "
                             f"scenario's last ({last} ns); give it a later start_time_s")
        if schedule:
            last = schedule[-1][0]
        sims.append(sim)
        schedules.append(schedule)
    bar = Progress(sum(len(s) for s in schedules), label=label, enabled=progress)
    with BagWriter(out_path) as bag:
        for sc, sim, schedule in zip(scenarios, sims, schedules):
            _write_frames(bag, sc, sim, schedule, bar)
        messages = bag.message_count
    bar.close()
    return SimulationSummary(path=os.fspath(out_path), frames=sum(len(s) for s in schedules),
                             messages=messages, targets=sum(len(sim.scene.targets) for sim in sims),
                             uavs=sorted(names), seconds=time.monotonic() - t0)
