"""`atr simulate` end to end: the bag's contract, determinism, the rosbags cross-check, ground
truth against the true pose, the chapter 5 geometry, and clean failures."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from atr_ros.bag.reader import BagReader
from atr_ros.core.camera import PinholeCamera, project_world
from atr_ros.core.records import GROUND_TRUTH_DTYPE
from atr_ros.interfaces.convert import (camera_info_to_camera, image_to_array, pointcloud2_to_records,
                                   pose_to_camera_pose, stamp_to_ns)
from atr_ros.paths import config_path
from atr_ros.sim import load_scenario, simulate
from atr_ros.sim.frames import Simulator
from atr_ros.sim.scenario import scenario_from_dict

CI = config_path("scenarios", "ci_small.yaml")
ATR = [sys.executable, "-m", "atr_ros.cli"]
PER_FRAME = ("camera/image_raw", "camera/camera_info", "pose", "ground_truth")


@pytest.fixture(scope="module")
def ci_bag(tmp_path_factory):
    out = tmp_path_factory.mktemp("a") / "ci.mcap"
    simulate(load_scenario(CI), str(out), seed=7, progress=False)
    return out


def messages(path):
    with BagReader(path) as r:
        return [(m.topic, m.log_time_ns, bytes(m.data)) for m in r.messages()]


def test_bag_follows_the_contract(ci_bag):
    sc = load_scenario(CI)
    with BagReader(ci_bag) as r:
        want = {"/scenario/targets"} | {f"/{u.name}/{t}" for u in sc.uavs for t in PER_FRAME}
        assert set(r.topics) == want
        # what a camera driver offers (image_transport's default): reliable, keep last 10
        assert "reliability: reliable" in r.offered_qos("/uav1/camera/image_raw")
        assert "depth: 10" in r.offered_qos("/uav1/camera/image_raw")
        for t in ("/uav1/camera/camera_info", "/uav1/pose", "/uav1/ground_truth"):
            assert "reliability: reliable" in r.offered_qos(t)
        assert "transient_local" in r.offered_qos("/scenario/targets")
        by_stamp = {}
        scene = []
        for topic, msg, log_ns in r.decoded():
            if topic == "/scenario/targets":
                scene.append(pointcloud2_to_records(msg, GROUND_TRUTH_DTYPE))
                continue
            assert stamp_to_ns(msg.header.stamp) == log_ns            # log time = stamp
            ns, rest = topic[1:].split("/", 1)
            by_stamp.setdefault((ns, log_ns), {})[rest] = msg
    assert len(scene) == 1 and len(scene[0]) == 2
    assert np.all(np.isnan(scene[0]["u"])) and np.all(scene[0]["visible"] == 1.0)
    assert len(by_stamp) == 6                                         # 2 UAVs x 3 frames
    for (ns, stamp), msgs in by_stamp.items():
        assert set(msgs) == set(PER_FRAME)                            # all four, same stamp
        img, info = msgs["camera/image_raw"], msgs["camera/camera_info"]
        assert img.encoding == "mono8" and (img.width, img.height) == (160, 120)
        assert img.header.frame_id == info.header.frame_id == f"{ns}/camera_optical"
        assert msgs["pose"].header.frame_id == msgs["ground_truth"].header.frame_id == "map"
        cam = camera_info_to_camera(info)
        assert cam == PinholeCamera.from_fov(160, 120, 60.0)
        assert info.distortion_model == "plumb_bob" and list(info.d) == [0.0] * 5
        gt = pointcloud2_to_records(msgs["ground_truth"], GROUND_TRUTH_DTYPE)
        assert sorted(gt["class_id"].tolist()) == [0, 1]               # box and sphere in view
        pixels = image_to_array(img)
        background = np.median(pixels)
        for rec in gt[gt["visible"] > 0.9]:
            v, u = int(round(float(rec["v"]))), int(round(float(rec["u"])))
            assert pixels[v, u] > background + 25                     # lands on the target
        box, sphere = gt[gt["class_id"] == 0][0], gt[gt["class_id"] == 1][0]
        assert box["visible"] == pytest.approx(1.0)
        if ns == "uav1":                                              # nadir: under the canopy
            assert 0.1 < sphere["visible"] < 0.7


def test_a_reliable_image_view_shows_every_image_atr_play_publishes(ci_bag, tmp_path):
    """RViz's image display subscribes reliable: it gets what a simulated bag plays only when the
    bag offers images reliable, as a camera driver does."""
    from sensor_msgs.msg import Image

    from atr_ros.interfaces.qos import reliable_qos
    from ros_peer import SpinningNode

    class ImageView(SpinningNode):
        def __init__(self):
            super().__init__("image_view")
            self.stamps = []
            self.node.create_subscription(Image, "/uav1/camera/image_raw",
                                          lambda m: self.stamps.append(stamp_to_ns(m.header.stamp)), reliable_qos())
            self.start()

    with BagReader(ci_bag) as r:
        want = [log_ns for _, _, log_ns in r.decoded("/uav1/camera/image_raw")]
    env = dict(os.environ, ROS_LOG_DIR=str(tmp_path / "log"))
    with ImageView() as view:
        res = subprocess.run(ATR + ["play", str(ci_bag), "--topics", "/uav1/camera/image_raw",
                                    "--wait-for-subscribers", "10", "--no-progress"],
                             capture_output=True, text=True, timeout=60, env=env)
        assert res.returncode == 0, res.stderr
        end = time.monotonic() + 5
        while len(view.stamps) < len(want) and time.monotonic() < end:
            time.sleep(0.05)
        assert sorted(view.stamps) == want


def test_rosbags_reads_and_decodes_every_message(ci_bag):
    from rosbags.highlevel import AnyReader
    ours = messages(ci_bag)
    seen = []
    with AnyReader([Path(ci_bag)]) as reader:
        for conn, ts, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            seen.append((conn.topic, ts, bytes(raw)))
            if conn.msgtype == "sensor_msgs/msg/Image":
                assert msg.encoding == "mono8" and len(msg.data) == msg.step * msg.height
    assert sorted(seen) == sorted(ours)


def test_same_seed_same_bytes_other_seed_other_images(ci_bag, tmp_path):
    again = tmp_path / "ci.mcap"                     # same file name: the metadata names it
    simulate(load_scenario(CI), str(again), seed=7, progress=False)
    assert messages(again) == messages(ci_bag)
    assert again.read_bytes() == Path(ci_bag).read_bytes()
    other = tmp_path / "other.mcap"
    simulate(load_scenario(CI), str(other), seed=8, progress=False)
    a = {(t, n): d for t, n, d in messages(ci_bag)}
    b = {(t, n): d for t, n, d in messages(other)}
    assert a.keys() == b.keys()
    images = [k for k in a if k[0].endswith("image_raw")]
    assert all(a[k] != b[k] for k in images)


def test_ground_truth_uses_the_true_pose_and_the_bag_the_noisy_one(ci_bag):
    sc = load_scenario(CI)
    sim = Simulator(sc, 7)
    with BagReader(ci_bag) as r:
        poses = {stamp_to_ns(m.header.stamp): pose_to_camera_pose(m) for _, m, _ in r.decoded("/uav2/pose")}
        truths = {stamp_to_ns(m.header.stamp): pointcloud2_to_records(m, GROUND_TRUTH_DTYPE)
                  for _, m, _ in r.decoded("/uav2/ground_truth")}
        clean = [pose_to_camera_pose(m) for _, m, _ in r.decoded("/uav1/pose")]
    uav2 = sc.uavs[1]
    for k, stamp in enumerate(sorted(poses)):
        true = sim.true_pose(uav2, uav2.time_offset_s + k / uav2.camera.rate_hz)
        err = np.linalg.norm(poses[stamp].t - true.t)
        assert 0 < err < 5 * 0.3 * np.sqrt(3)
        gt = truths[stamp]
        pts = np.stack([gt["x"], gt["y"], gt["z"]], axis=1).astype(float)
        uv_true = project_world(sim.cameras[1], true, pts)[0]
        uv_pub = project_world(sim.cameras[1], poses[stamp], pts)[0]
        assert np.allclose(np.stack([gt["u"], gt["v"]], axis=1), uv_true, atol=1e-3)
        assert not np.allclose(uv_true, uv_pub, atol=0.05)
    for k, pose in enumerate(clean):                                  # uav1 has no pose noise
        assert np.allclose(pose.t, sim.true_pose(sc.uavs[0], k / 2.0).t, atol=1e-9)


def test_chapter5_frames_shift_by_a_quarter_of_the_image_width():
    sc = load_scenario(config_path("scenarios", "ch5_four_frames.yaml"))
    sim = Simulator(sc)
    frames = [sim.frame(0, k) for k in range(4)]
    W = frames[0].camera.width
    b = [f.ground_truth[np.isclose(f.ground_truth["x"], 2.0)] for f in frames]   # sphere b
    assert all(len(x) == 1 for x in b)
    shifts = np.diff([float(x["u"][0]) for x in b])
    assert np.allclose(shifts, -W / 4, atol=0.05)                    # left to right flight
    assert np.allclose([float(x["v"][0]) for x in b], float(b[0]["v"][0]), atol=1e-6)
    # sphere c is partly hidden by the tree wherever it is fully inside the image
    c = [f.ground_truth[np.isclose(f.ground_truth["x"], 8.0)] for f in frames[1:]]
    assert all(0.2 < float(x["visible"][0]) < 0.9 for x in c[1:])
    # the similar box is a distractor: drawn, but not in the ground truth
    assert all(set(f.ground_truth["class_id"].tolist()) == {1} for f in frames)
    assert len(sim.scene.objects) == 5 and sum(o.kind == "distractor" for o in sim.scene.objects) == 1


def test_rgb8_has_the_mono_image_as_its_luma():
    doc = {"frames": 1, "ground": {"material": "grass", "patches": {"coverage": 0.5}},
           "runways": [{"center": [0, -6], "length": 60, "width": 8}],
           "targets": [{"class": "tank", "position": [0, 0]}],
           "trees": [{"position": [5, 4]}],
           "sensor": {"noise_std": 0.0, "blur_sigma_px": 0.0},
           "uavs": [{"camera": {"width": 160, "height": 120},
                     "trajectory": {"type": "straight", "start": [0, 0], "altitude": 25}}]}
    mono = Simulator(scenario_from_dict(doc, "m.yaml"), 1).frame(0, 0).image
    doc["sensor"]["encoding"] = "rgb8"
    rgb = Simulator(scenario_from_dict(doc, "c.yaml"), 1).frame(0, 0).image
    assert rgb.shape == (120, 160, 3) and mono.shape == (120, 160)
    luma = rgb.astype(float) @ [0.299, 0.587, 0.114]
    assert np.abs(luma - mono).max() <= 1.5
    assert np.abs(rgb[..., 1].astype(int) - rgb[..., 2]).mean() > 3     # grass is green


# --- the command line --------------------------------------------------------------------------

def run_atr(args, timeout=60):
    return subprocess.run(ATR + args, capture_output=True, text=True, timeout=timeout,
                          cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_cli_writes_the_same_bag(tmp_path, ci_bag):
    out = tmp_path / "ok.mcap"
    p = run_atr(["simulate", CI, "-o", str(out), "--seed", "7", "--quiet"])
    assert p.returncode == 0, p.stderr
    assert messages(out) == messages(ci_bag)


def test_cli_refuses_bad_input_with_one_line_and_no_file(tmp_path, capsys):
    from atr_ros.sim.cli import main
    bad = tmp_path / "bad.yaml"
    bad.write_text(Path(CI).read_text().replace("hfov_deg: 60, rate_hz: 2}", "hfov_deg: 200, rate_hz: 2}", 1))
    broken = tmp_path / "broken.yaml"
    broken.write_text("uavs:\n  - camera: {width: 160\n")
    crowded = tmp_path / "crowded.yaml"
    crowded.write_text(Path(CI).read_text().replace(
        "targets:\n", "targets:\n  - {class: truck, count: 50, area: [0, 0, 12, 12]}\n", 1))
    for args, text in [([str(bad)], f"{bad}: uavs[0].camera.hfov_deg must be in (0, 170), got 200"),
                       ([str(broken)], f"{broken}: not valid YAML"),
                       ([str(crowded)], f"{crowded}: targets[0]: cannot place another object"),
                       ([str(tmp_path / "none.yaml")], "none.yaml: scenario file not found"),
                       ([CI, "-o", str(tmp_path / "no" / "x.mcap")], "folder"),
                       ]:
        argv = args if "-o" in args else args + ["-o", str(tmp_path / "x.mcap")]
        assert main(argv) != 0
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and text in lines[0], lines
    assert sorted(os.listdir(tmp_path)) == ["bad.yaml", "broken.yaml", "crowded.yaml"]


def test_interrupted_run_leaves_no_file(tmp_path):
    out = tmp_path / "swarm.mcap"
    proc = subprocess.Popen(ATR + ["simulate", config_path("scenarios", "swarm3.yaml"), "-o", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not any(n.endswith(".tmp") for n in os.listdir(tmp_path)):
            time.sleep(0.05)
        assert any(n.endswith(".tmp") for n in os.listdir(tmp_path)), "writer never started"
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
        assert proc.returncode == 130
        assert os.listdir(tmp_path) == []
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def test_sample_bags_match_their_scenarios():
    bags = sorted((Path(__file__).resolve().parents[1] / "bags").glob("*.mcap"))
    assert {"ci_small.mcap", "single_box.mcap", "ch5_four_frames.mcap"} <= {b.name for b in bags}
    for bag in bags:
        scenario = Path(config_path("scenarios", bag.stem + ".yaml"))
        if not scenario.is_file():
            continue
        sc = load_scenario(str(scenario))
        with BagReader(bag) as r:
            want = {"/scenario/targets"} | {f"/{u.name}/{t}" for u in sc.uavs for t in PER_FRAME}
            assert set(r.topics) == want, bag
            for u in sc.uavs:
                for t in PER_FRAME:
                    assert r.message_count(f"/{u.name}/{t}") == sc.frame_count(u), (bag, t)
            (_, scene, _), = r.decoded("/scenario/targets")
            assert scene.width == len(Simulator(sc).scene.targets)


def test_progress_bar_is_throttled_and_finishes():
    import io
    from atr_ros.sim.progress import Progress
    out = io.StringIO()
    bar = Progress(5, label="simulate x", stream=out, log_interval=0.0)
    for _ in range(5):
        bar.update()
    bar.close()
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("simulate x [") and "1/5 frames" in lines[0]
    assert "5/5 frames" in lines[-1] and len(lines) == 5
    quiet = io.StringIO()
    bar = Progress(1000, stream=quiet, log_interval=60.0)
    for _ in range(1000):
        bar.update()
    bar.close()
    assert quiet.getvalue() == ""          # a fast run prints nothing
