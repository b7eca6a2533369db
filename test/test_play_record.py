"""`atr play` into `atr record` over DDS, in separate processes (ROS_DOMAIN_ID inherited), and the
tools' bad-input behaviour."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import pytest
from std_msgs.msg import String

from atr_ros.bag.bench_play import build_bag
from atr_ros.bag.reader import BagReader
from atr_ros.bag.writer import BagWriter

ATR = [sys.executable, "-m", "atr_ros.cli"]
T0 = 1_700_000_000_000_000_000
UAV = ["/uav1/camera/image_raw", "/uav1/pose", "/uav1/ground_truth"]


@contextmanager
def background(args: list[str], log: Path):
    """A process in its own group, killed with its children however the block ends."""
    with open(log, "w") as out:
        p = subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        yield p
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
        p.wait(timeout=10)


def wait_for_text(log: Path, text: str, timeout: float = 20.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if log.exists() and text in log.read_text():
            return
        time.sleep(0.05)
    raise AssertionError(f"'{text}' did not appear in {log}:\n{log.read_text() if log.exists() else ''}")


def stop(p: subprocess.Popen, sig=signal.SIGINT, timeout: float = 20.0) -> int:
    os.killpg(p.pid, sig)
    return p.wait(timeout=timeout)


def play(*args, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run(ATR + ["play", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def by_topic(path: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with BagReader(path) as r:
        for m in r.messages():
            out.setdefault(m.topic, []).append(m)
    return out


def test_play_into_record_keeps_every_message_in_order_byte_identical(tmp_path):
    bag, recorded, stats_file = tmp_path / "in.mcap", tmp_path / "rec.mcap", tmp_path / "stats.json"
    total = build_bag(bag, seconds=2.0, hz=20, width=64, height=48, prefix="/uav1", depth=200)
    assert total == 123
    log = tmp_path / "record.log"
    with background(ATR + ["record", "-o", str(recorded), *UAV, "/clock"], log) as rec:
        wait_for_text(log, "recording to")
        res = play(bag, "--wait-for-subscribers", 20, "--clock", 20, "--stats", stats_file)
        assert res.returncode == 0, res.stderr
        assert stop(rec, signal.SIGINT) == 0, log.read_text()
    assert "subscribed to /uav1/pose [geometry_msgs/msg/PoseStamped] (reliable" in log.read_text()
    original, got = by_topic(bag), by_topic(recorded)
    for topic in UAV:
        assert len(got[topic]) == len(original[topic]) == 41, topic
        assert [m.data for m in got[topic]] == [m.data for m in original[topic]], topic
        times = [m.log_time_ns for m in got[topic]]
        assert times == sorted(times)
        assert all(m.publish_time_ns <= m.log_time_ns for m in got[topic])   # source stamp, then receipt
    # Across topics DDS guarantees no order (one reader per topic); frames are 50 ms apart, so
    # in recorded log-time order a frame may only trail the newest frame seen by a little.
    with BagReader(recorded) as r:
        index = {t: {m.data: k for k, m in enumerate(original[t])} for t in UAV}
        seq = [index[m.topic][m.data] for m in r.messages(UAV)]
        assert len(seq) == 123
        assert all(k >= max(seq[:i + 1]) - 3 for i, k in enumerate(seq))
        # The recorder kept the publishers' QoS in the channel metadata.
        assert r.qos_profiles("/uav1/pose")[0].reliability == 1
        assert "reliability: reliable" in r.offered_qos("/uav1/ground_truth")
    # rosbags reads the recorded bag too (publisher QoS with 'unknown' history, as rosbag2 keeps it).
    from rosbags.highlevel import AnyReader
    with AnyReader([recorded]) as ar:
        decoded = [ar.deserialize(raw, c.msgtype) for c, _, raw in ar.messages()
                   if c.topic == "/uav1/ground_truth"]
        qos = {c.topic: c.ext.offered_qos_profiles[0] for c in ar.connections}
    assert [int(d.width) for d in decoded] == [4] * 41
    assert qos["/uav1/pose"].depth == 0 and qos["/uav1/pose"].history.name == "UNKNOWN"
    # Pacing: the player's own deadline error, and the arrival span against the bag span.
    stats = json.loads(stats_file.read_text())
    assert stats["published"] == 123 and stats["loops"] == 1
    assert abs(stats["last_late_ms"]) < 250.0            # generous: CI machines are busy
    arrival = (got["/uav1/pose"][-1].log_time_ns - got["/uav1/pose"][0].log_time_ns) / 1e9
    assert abs(arrival - 2.0) < 0.3
    # /clock (best effort) carried the bag's time, monotonically.
    clock = [m for m in got.get("/clock", [])]
    assert stats["clock_published"] >= 30 and len(clock) >= 10
    from rclpy.serialization import deserialize_message
    from rosgraph_msgs.msg import Clock
    values = [deserialize_message(m.data, Clock).clock for m in clock]
    ns = [v.sec * 10**9 + v.nanosec for v in values]
    assert ns == sorted(ns) and T0 <= ns[0] and ns[-1] <= T0 + 2_000_000_000


def test_play_topics_remap_window_rate_and_qos_overrides(tmp_path):
    bag, recorded = tmp_path / "in.mcap", tmp_path / "rec.mcap"
    build_bag(bag, seconds=2.0, hz=20, width=16, height=8, prefix="/uav1")
    overrides = tmp_path / "qos.yaml"
    overrides.write_text("/uav1/pose:\n  history: keep_last\n  depth: 50\n  reliability: reliable\n"
                         "  durability: transient_local\n")
    log = tmp_path / "record.log"
    with background(ATR + ["record", "-o", str(recorded), "--all", "--exclude", "^/(rosout|parameter_events)$"],
                    log) as rec:
        wait_for_text(log, "recording to")
        res = play(bag, "--topics", "/uav1/pose", "--remap", "/uav1/pose:=/replay/pose", "--start", 0.5,
                   "--duration", 0.5, "--rate", 2, "--qos-overrides", overrides,
                   "--wait-for-subscribers", 20)
        assert res.returncode == 0, res.stderr
        assert stop(rec, signal.SIGTERM) == 0, log.read_text()
    original = by_topic(bag)["/uav1/pose"]
    want = [m for m in original if T0 + 500_000_000 <= m.log_time_ns <= T0 + 1_000_000_000]
    assert len(want) == 11
    got = by_topic(recorded)
    assert sorted(got) == ["/replay/pose"]          # only the selected topic, under its new name
    assert [m.data for m in got["/replay/pose"]] == [m.data for m in want]
    span = (got["/replay/pose"][-1].log_time_ns - got["/replay/pose"][0].log_time_ns) / 1e9
    assert abs(span - 0.25) < 0.2                  # 0.5 s of bag time at rate 2
    with BagReader(recorded) as r:
        assert "durability: transient_local" in r.offered_qos("/replay/pose")
    assert "transient_local" in log.read_text()


def test_play_truncated_bag_plays_up_to_the_damage(tmp_path):
    full, cut, stats_file = tmp_path / "full.mcap", tmp_path / "cut.mcap", tmp_path / "s.json"
    with BagWriter(full, chunk_size=2048) as w:
        for i in range(100):
            w.write("/chatter", String(data=f"{i:03d}" + "y" * 200), T0 + i * 1_000_000)
    data = full.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with BagReader(cut, allow_truncated=True) as r:
        readable = r.message_count()
    assert 10 < readable < 100
    res = play(cut, "--rate", 10, "--stats", stats_file, "--no-progress", "--wait-for-subscribers", 0)
    assert res.returncode == 0, res.stderr
    assert "warning" in res.stderr and "cut.mcap: truncated MCAP" in res.stderr
    assert json.loads(stats_file.read_text())["published"] == readable


def test_killed_recorder_leaves_its_bag_readable_up_to_the_last_chunk(tmp_path):
    """SIGKILL (no chance to close the file): OUT itself holds every chunk completed before the
    kill, at most --flush-interval behind; `atr play` plays it and says what it recovered."""
    bag, recorded, log = tmp_path / "in.mcap", tmp_path / "rec.mcap", tmp_path / "record.log"
    build_bag(bag, seconds=4.0, hz=20, width=64, height=48, prefix="/uav1")
    flush_s = 1.0                                        # the default --flush-interval
    with background(ATR + ["record", "-o", str(recorded), "/uav1/pose", "/uav1/camera/image_raw"], log) as rec:
        wait_for_text(log, "recording to")
        with background(ATR + ["play", str(bag), "--topics", "/uav1/pose", "/uav1/camera/image_raw",
                               "--wait-for-subscribers", "20", "--no-progress"], tmp_path / "play.log"):
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and sum(p.stat().st_size for p in tmp_path.glob("*rec.mcap*")) < 4096:
                time.sleep(0.05)                         # until the first chunk is written
            time.sleep(1.5)
            killed_ns = time.time_ns()
            os.killpg(rec.pid, signal.SIGKILL)
            rec.wait(timeout=10)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.mcap", "play.log", "rec.mcap", "record.log"]
    with BagReader(recorded, allow_truncated=True) as r:
        assert r.truncated and set(r.topics) == {"/uav1/pose", "/uav1/camera/image_raw"}
        n, end_ns = r.message_count(), r.end_ns
    # log times are the recorder's receive times (system clock): the last recovered message came
    # at most one flush interval (plus scheduling slack) before the kill
    assert n >= 20 and killed_ns - end_ns < (flush_s + 0.6) * 1e9, (n, (killed_ns - end_ns) / 1e9)
    res = play(recorded, "--rate", 10, "--no-progress", "--wait-for-subscribers", 0)
    assert res.returncode == 0, res.stderr
    assert f"recovered {n} message(s)" in res.stderr and f"published {n} messages" in res.stderr


def test_play_loop_repeats_and_sigint_stops_cleanly(tmp_path):
    bag, stats_file = tmp_path / "loop.mcap", tmp_path / "s.json"
    with BagWriter(bag) as w:
        for i in range(5):
            w.write("/chatter", String(data=str(i)), T0 + i * 20_000_000)
    log = tmp_path / "play.log"
    with background(ATR + ["play", str(bag), "--loop", "--rate", "2", "--stats", str(stats_file),
                           "--wait-for-subscribers", "0"], log) as p:
        wait_for_text(log, "loop 2")
        assert stop(p, signal.SIGINT) == 0, log.read_text()
    stats = json.loads(stats_file.read_text())
    assert stats["loops"] >= 2 and stats["published"] >= 6 and stats["interrupted"]


# --- bad input ------------------------------------------------------------------------------

def _one_line(res: subprocess.CompletedProcess, *parts: str):
    lines = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
    assert res.returncode != 0
    assert len(lines) == 1, res.stderr
    for part in parts:
        assert part in lines[0], lines[0]


def test_bad_input_gives_one_clear_line(tmp_path):
    _one_line(play(tmp_path / "absent.mcap"), "absent.mcap", "no such file")
    junk = tmp_path / "junk.mcap"
    junk.write_text("not a bag\n")
    _one_line(play(junk), "junk.mcap", "not an MCAP file")
    good = tmp_path / "good.mcap"
    with BagWriter(good) as w:
        w.write("/chatter", String(data="x"), T0)
    _one_line(play(good, "--remap", "/chatter=/x"), "--remap")
    _one_line(play(good, "--rate", 0), "--rate must be a finite number")
    _one_line(play(good, "--topics", "/nope", "--no-progress"), "good.mcap", "none of the requested topics")
    bad_qos = tmp_path / "qos.yaml"
    bad_qos.write_text("/chatter: [unclosed\n")
    _one_line(play(good, "--qos-overrides", bad_qos), "qos.yaml", "invalid YAML")
    fake = tmp_path / "fake.mcap"
    with BagWriter(fake) as w:
        w.write_raw("/fake", "fake_msgs/msg/Thing", b"\x00\x01\x00\x00", T0,
                    definition=("ros2msg", "int32 value\n"))
    _one_line(play(fake, "--no-progress"), "fake.mcap", "fake_msgs/msg/Thing", "not installed")
    out = tmp_path / "nowhere" / "rec.mcap"
    res = subprocess.run(ATR + ["record", "-o", str(out), "/chatter"], capture_output=True, text=True, timeout=30)
    _one_line(res, "rec.mcap", "does not exist")
    res = subprocess.run(ATR + ["record", "-o", str(tmp_path / "r.mcap")], capture_output=True, text=True, timeout=30)
    _one_line(res, "TOPIC ... or --all")
    res = subprocess.run(ATR + ["record", "-o", str(good), "/chatter"], capture_output=True, text=True, timeout=30)
    _one_line(res, "good.mcap", "already exists")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fake.mcap", "good.mcap", "junk.mcap", "qos.yaml"]


@pytest.mark.parametrize("args, option", [
    (["--start", "5"], "--start 5 is past the end"),
    (["--start", "nan"], "--start"),
    (["--start", "-1"], "--start"),
    (["--rate", "1e-300"], "--rate"),
    (["--rate", "inf"], "--rate"),
    (["--duration", "nan"], "--duration"),
    (["--loop", "--duration", "0"], "--loop"),
    (["--clock", "nan"], "--clock"),
    (["--wait-for-subscribers", "nan"], "--wait-for-subscribers"),
    (["--ack-timeout", "-1"], "--ack-timeout"),
    (["--linger", "inf"], "--linger"),
])
def test_every_play_option_is_checked_with_one_line_naming_it(tmp_path, args, option, capsys):
    """Through the command line's entry point in this process (each case is refused before any
    node starts); the bag spans 1 s."""
    bag = tmp_path / "two.mcap"
    with BagWriter(bag) as w:
        for i in range(2):
            w.write("/chatter", String(data=str(i)), T0 + i * 1_000_000_000)
    from atr_ros.cli import main
    rc = main(["play", str(bag), "--no-progress", *args])
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1, lines
    assert lines[0].startswith("atr play: ") and option in lines[0], lines[0]


def test_play_waits_for_subscribers_by_default_so_the_first_message_arrives(tmp_path):
    bag, recorded, log = tmp_path / "three.mcap", tmp_path / "rec.mcap", tmp_path / "record.log"
    with BagWriter(bag) as w:                 # reliable, volatile: a message sent before matching is lost
        for i in range(3):
            w.write("/first", String(data=f"m{i}"), T0 + i * 10_000_000)
    with background(ATR + ["record", "-o", str(recorded), "/first"], log) as rec:
        wait_for_text(log, "recording to")
        res = play(bag, "--no-progress")
        assert res.returncode == 0, res.stderr
        time.sleep(0.3)
        assert stop(rec, signal.SIGINT) == 0, log.read_text()
    assert [m.data for m in by_topic(recorded).get("/first", [])] == [m.data for m in by_topic(bag)["/first"]]


def test_simulated_bag_plays_into_record_every_message_byte_identical(tmp_path):
    """A bag written by `atr simulate` (the kept sample bags/ci_small.mcap),
    played over DDS into `atr record`, comes back complete, in order per topic, byte-identical."""
    bag = Path(__file__).resolve().parents[1] / "bags" / "ci_small.mcap"
    with BagReader(bag) as r:
        topics = sorted(t for t in r.topics if t.startswith("/uav"))
    recorded, log = tmp_path / "rec.mcap", tmp_path / "record.log"
    with background(ATR + ["record", "-o", str(recorded), *topics], log) as rec:
        wait_for_text(log, "recording to")
        res = play(bag, "--wait-for-subscribers", 20, "--qos-overrides", _reliable_overrides(tmp_path, topics))
        assert res.returncode == 0, res.stderr
        assert stop(rec, signal.SIGINT) == 0, log.read_text()
    original, got = by_topic(bag), by_topic(recorded)
    assert set(got) == set(topics)
    for topic in topics:
        assert [m.data for m in got[topic]] == [m.data for m in original[topic]], topic


def _reliable_overrides(tmp_path: Path, topics: list[str]) -> Path:
    """Images are offered best effort in simulated bags (sensor data); for a lossless check every
    topic is played reliable with a deep queue (rosbag2's --qos-profile-overrides-path form)."""
    path = tmp_path / "qos.yaml"
    path.write_text("".join(f"{t}:\n  history: keep_last\n  depth: 100\n  reliability: reliable\n"
                            f"  durability: volatile\n" for t in topics))
    return path
