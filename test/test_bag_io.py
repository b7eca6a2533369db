"""BagWriter / BagReader: rosbag2 layout, cross-checks with the independent `rosbags` library,
and bad input (truncated, corrupt, not MCAP, unknown types)."""
from __future__ import annotations

import array
import re
from pathlib import Path

import numpy as np
import pytest
import yaml
from builtin_interfaces.msg import Duration as DurationMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, PoseStamped
from mcap.reader import make_reader
from rclpy.duration import Duration
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, NavSatFix, NavSatStatus
from std_msgs.msg import ColorRGBA, String
from visualization_msgs.msg import Marker, MarkerArray

from atr_ros.bag import BagError
from atr_ros.bag import msgdefs
from atr_ros.bag.qos import (INFINITE_NS, dump_qos_profiles, load_qos_overrides,
                             offer_for_playback, parse_qos_profiles, request_for_recording)
from atr_ros.bag.reader import BagReader, require_topics
from atr_ros.bag.writer import BagWriter
from atr_ros.core.records import GROUND_TRUTH_DTYPE, empty
from atr_ros.interfaces.convert import (array_to_image, make_header, pointcloud2_to_records,
                                   records_to_pointcloud2)

T0 = 1_700_000_000_000_000_000


# --- sample messages ------------------------------------------------------------------------

def sample_messages(i: int) -> dict[str, object]:
    """One of each kind of field: fixed arrays, bounded/unbounded sequences, nested messages,
    strings, byte/int8/int64/bool/float32 fields, durations."""
    ns = T0 + i * 50_000_000
    rng = np.random.default_rng(i)
    img = array_to_image(rng.integers(0, 256, (12, 16), dtype=np.uint8), "mono8", make_header(ns, "cam"))
    info = CameraInfo(header=make_header(ns, "cam"), width=16, height=12, distortion_model="plumb_bob")
    info.d = [0.1, -0.01, 0.0, 0.0, 0.001 * i]
    info.k = [500.0 + i, 0.0, 8.0, 0.0, 500.0, 6.0, 0.0, 0.0, 1.0]
    info.roi.x_offset, info.roi.do_rectify = 3, True
    pose = PoseStamped(header=make_header(ns, "map"))
    pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = 1.5 * i, -2.0, 120.25
    pose.pose.orientation.w = 1.0
    gt = empty(GROUND_TRUTH_DTYPE, 2)
    gt["x"], gt["class_id"], gt["visible"] = [i, i + 1], [1, 2], [1.0, 0.25]
    cloud = records_to_pointcloud2(gt, make_header(ns, "map"))
    marker = Marker(header=make_header(ns, "map"), ns="atr", id=i, type=Marker.SPHERE_LIST,
                    action=Marker.ADD, text=f"target {i} \u00e9")
    marker.lifetime = DurationMsg(sec=1, nanosec=500)
    marker.points = [Point(x=float(k), y=2.0 * k, z=0.5) for k in range(3)]
    marker.colors = [ColorRGBA(r=1.0, g=0.5, b=0.0, a=1.0)]
    marker.frame_locked = True
    markers = MarkerArray(markers=[marker, Marker(id=-1, action=Marker.DELETEALL)])
    diag = DiagnosticArray(header=make_header(ns, ""))
    diag.status = [DiagnosticStatus(level=DiagnosticStatus.WARN, name="detector", message="slow",
                                    hardware_id="uav1", values=[KeyValue(key="rate", value="9.5")])]
    fix = NavSatFix(header=make_header(ns, "gps"), latitude=48.1 + i, longitude=-11.5,
                    altitude=500.0, position_covariance_type=NavSatFix.COVARIANCE_TYPE_APPROXIMATED)
    fix.status.status, fix.status.service = NavSatStatus.STATUS_NO_FIX, NavSatStatus.SERVICE_GPS
    fix.position_covariance = [float(k) for k in range(9)]
    clock = Clock()
    clock.clock.sec, clock.clock.nanosec = ns // 10**9, ns % 10**9
    return {
        "/uav1/camera/image_raw": img, "/uav1/camera/camera_info": info, "/uav1/pose": pose,
        "/uav1/ground_truth": cloud, "/uav1/atr/markers": markers, "/diagnostics": diag,
        "/gps/fix": fix, "/clock": clock, "/chatter": String(data=f"hello {i}"),
    }


def write_sample_bag(path: Path, frames: int = 5, **kw) -> list[tuple[str, object, int]]:
    written = []
    with BagWriter(path, **kw) as w:
        for i in range(frames):
            ns = T0 + i * 50_000_000
            for topic, msg in sample_messages(i).items():
                qos = qos_profile_sensor_data if topic.endswith("image_raw") else None
                w.write(topic, msg, ns, qos=qos)
                written.append((topic, msg, ns))
    return written


def as_plain(value):
    """A comparable form of a field value from rclpy or rosbags (messages -> dicts)."""
    if hasattr(value, "get_fields_and_field_types"):          # rclpy message
        # rclpy gives a `byte` field as a 1-byte bytes object, rosbags as an int
        return {k: getattr(value, k)[0] if t == "octet" else as_plain(getattr(value, k))
                for k, t in value.get_fields_and_field_types().items()}
    if hasattr(value, "__msgtype__") or hasattr(value, "__dataclass_fields__"):  # rosbags
        return {k: as_plain(getattr(value, k)) for k in value.__dataclass_fields__
                if k != "__msgtype__" and not k.isupper()}
    if isinstance(value, (bytes, bytearray, memoryview)):
        return np.frombuffer(bytes(value), np.uint8).tolist()
    if isinstance(value, (array.array, np.ndarray)):
        return np.asarray(value).tolist()
    if isinstance(value, (list, tuple)):
        return [as_plain(v) for v in value]
    if isinstance(value, (np.generic,)):
        return value.item()
    return value


# --- schemas --------------------------------------------------------------------------------

def _sections(text: str) -> list[str]:
    return re.findall(r"^={80}\nMSG: (\S+)\n", text, flags=re.M)


def test_schema_layout_is_rosbag2s():
    enc, text = msgdefs.message_definition("geometry_msgs/msg/PoseStamped")
    assert enc == "ros2msg"
    # rosbag2: dependencies depth first, each type's dependencies in sorted order, written once.
    assert _sections(text) == ["geometry_msgs/Pose", "geometry_msgs/Point",
                               "geometry_msgs/Quaternion", "std_msgs/Header", "builtin_interfaces/Time"]
    root_text, source = msgdefs.msg_text("geometry_msgs/msg/PoseStamped")
    assert text.startswith(root_text)
    # each section is "\n" + 80 '=' + "\nMSG: pkg/Type\n" + that type's text
    header_text, _ = msgdefs.msg_text("std_msgs/msg/Header")
    assert "\n" + "=" * 80 + "\nMSG: std_msgs/Header\n" + header_text in text
    assert "=" * 81 not in text
    _, img = msgdefs.message_definition("sensor_msgs/msg/Image")
    assert _sections(img) == ["std_msgs/Header", "builtin_interfaces/Time"]
    _, markers = msgdefs.message_definition("visualization_msgs/msg/MarkerArray")
    names = _sections(markers)
    assert len(names) == len(set(names)) == 12   # MarkerArray + 12 distinct dependencies
    assert msgdefs.type_hash("sensor_msgs/msg/Image").startswith("RIHS01_")


TYPES = ["sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo", "sensor_msgs/msg/PointCloud2",
         "geometry_msgs/msg/PoseStamped", "visualization_msgs/msg/MarkerArray",
         "diagnostic_msgs/msg/DiagnosticArray", "sensor_msgs/msg/NavSatFix",
         "rosgraph_msgs/msg/Clock", "std_msgs/msg/String"]


def _fields(types: dict) -> dict:
    return {name: [(f[0], repr(f[1])) for f in t[1]] for name, t in types.items()}


def _consts(types: dict) -> dict:
    return {name: sorted((c[0], c[2]) for c in t[0]) for name, t in types.items()}


@pytest.mark.parametrize("type_name", TYPES)
def test_generated_definition_equals_installed_msg(type_name, monkeypatch):
    """The class-based generator (used where a wheel ships no .msg) describes the same
    layout as the installed .msg files, as rosbags parses both."""
    installed = get_types_from_msg(msgdefs.full_definition(type_name), type_name)
    monkeypatch.setattr(msgdefs, "_interface_file", lambda *a: None)
    msgdefs.msg_text.cache_clear()
    try:
        text = msgdefs.full_definition(type_name)
    finally:
        msgdefs.msg_text.cache_clear()
    generated = get_types_from_msg(text, type_name)
    assert sorted(generated) == sorted(installed)
    assert _fields(generated) == _fields(installed)
    gen_c, inst_c = _consts(generated), _consts(installed)
    assert {k: [(n, int(v) if isinstance(v, (int, bytes)) and not isinstance(v, bool) else v)
                for n, v in c] for k, c in gen_c.items()} == \
        {k: [(n, int(v) if isinstance(v, (int, bytes)) and not isinstance(v, bool) else v)
             for n, v in c] for k, c in inst_c.items()}


def test_message_class_errors():
    assert msgdefs.message_class("sensor_msgs/Image").__name__ == "Image"
    with pytest.raises(LookupError, match="not installed"):
        msgdefs.message_class("no_such_msgs/msg/Thing")
    with pytest.raises(ValueError):
        msgdefs.split_type_name("not a type")


# --- our bags read by rosbags -----------------------------------------------------------------

def test_rosbags_decodes_every_message_with_the_bags_own_schemas(tmp_path):
    path = tmp_path / "sample.mcap"
    written = write_sample_bag(path)
    # Typestore built only from the schemas inside the bag: rosbags parses each one.
    store = get_typestore(Stores.EMPTY)
    with open(path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        assert header.profile == "ros2"
        assert summary.statistics.message_count == len(written)
        assert summary.statistics.chunk_count >= 1
        assert all(c.compression == "zstd" for c in summary.chunk_indexes)
        for schema in summary.schemas.values():
            assert schema.encoding == "ros2msg"
            store.register(get_types_from_msg(schema.data.decode(), schema.name))
        for ch in summary.channels.values():
            assert ch.message_encoding == "cdr"
            profiles = yaml.safe_load(ch.metadata["offered_qos_profiles"])
            assert list(profiles[0]) == ["history", "depth", "reliability", "durability", "deadline",
                                         "lifespan", "liveliness", "liveliness_lease_duration",
                                         "avoid_ros_namespace_conventions"]
            assert ch.metadata["topic_type_hash"].startswith("RIHS01_")
        meta = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
        assert len(meta) == 1
        info = yaml.safe_load(meta[0].metadata["serialized_metadata"])
        assert info["version"] == 9 and info["storage_identifier"] == "mcap"
        assert info["message_count"] == len(written)
        assert info["duration"]["nanoseconds"] == 4 * 50_000_000
        counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
        assert counts["/uav1/pose"] == 5 and sum(counts.values()) == len(written)
        got = []
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            got.append((channel.topic, store.deserialize_cdr(message.data, schema.name), message.log_time))
    assert len(got) == len(written)
    for (t1, m1, ns1), (t2, m2, ns2) in zip(written, got):
        assert (t1, ns1) == (t2, ns2)
        assert as_plain(m1) == as_plain(m2), t1


def test_rosbags_anyreader_reads_our_bag_and_qos(tmp_path):
    from rosbags.highlevel import AnyReader
    from rosbags.interfaces import QosReliability

    path = tmp_path / "sample.mcap"
    written = write_sample_bag(path, frames=3)
    with AnyReader([path]) as ar:
        conns = {c.topic: c for c in ar.connections}
        assert conns["/uav1/pose"].msgtype == "geometry_msgs/msg/PoseStamped"
        assert conns["/uav1/pose"].msgcount == 3
        img_qos = conns["/uav1/camera/image_raw"].ext.offered_qos_profiles[0]
        assert img_qos.reliability == QosReliability.BEST_EFFORT and img_qos.depth == 5
        assert conns["/uav1/pose"].ext.offered_qos_profiles[0].reliability == QosReliability.RELIABLE
        got = [(c.topic, ar.deserialize(raw, c.msgtype), ts) for c, ts, raw in ar.messages()]
    assert [(t, ns) for t, _, ns in got] == [(t, ns) for t, _, ns in written]
    assert all(as_plain(a) == as_plain(b) for (_, a, _), (_, b, _) in zip(written, got))


# --- bags rosbags writes, read by us ------------------------------------------------------------

def test_we_read_a_bag_rosbags_writes(tmp_path):
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                    QosReliability, QosTime)
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = get_typestore(Stores.ROS2_JAZZY)
    Image = store.types["sensor_msgs/msg/Image"]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    Pose = store.types["geometry_msgs/msg/PoseStamped"]
    inf = QosTime(sec=9223372036, nsec=854775807)
    qos = Qos(QosHistory.KEEP_LAST, 7, QosReliability.BEST_EFFORT, QosDurability.TRANSIENT_LOCAL,
              inf, inf, QosLiveliness.AUTOMATIC, inf, False)
    bagdir = tmp_path / "rosbags_bag"
    expected = []
    with Writer(bagdir, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c_img = w.add_connection("/cam/image_raw", Image.__msgtype__, typestore=store,
                                 offered_qos_profiles=[qos])
        c_pose = w.add_connection("/pose", Pose.__msgtype__, typestore=store)
        for i in range(4):
            ns = T0 + i * 100_000_000
            hdr = Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="cam")
            img = Image(header=hdr, height=2, width=3, encoding="mono8", is_bigendian=0, step=3,
                        data=np.arange(6, dtype=np.uint8) + i)
            pose = store.types["geometry_msgs/msg/PoseStamped"](
                header=hdr, pose=store.types["geometry_msgs/msg/Pose"](
                    position=store.types["geometry_msgs/msg/Point"](x=float(i), y=0.0, z=1.0),
                    orientation=store.types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)))
            # rosbags' pose written first at a later time: our reader must sort by log time
            w.write(c_pose, ns + 1, store.serialize_cdr(pose, Pose.__msgtype__))
            w.write(c_img, ns, store.serialize_cdr(img, Image.__msgtype__))
            expected += [("/cam/image_raw", img, ns), ("/pose", pose, ns + 1)]
    files = list(bagdir.glob("*.mcap"))
    assert len(files) == 1
    with BagReader(files[0]) as r:
        assert r.topics == {"/cam/image_raw": "sensor_msgs/msg/Image", "/pose": "geometry_msgs/msg/PoseStamped"}
        assert r.message_count() == 8 and r.message_count("/pose") == 4
        assert r.start_ns == T0 and r.end_ns == T0 + 300_000_001
        (p,) = r.qos_profiles("/cam/image_raw")
        assert p.depth == 7 and p.reliability == ReliabilityPolicy.BEST_EFFORT
        assert p.durability == DurabilityPolicy.TRANSIENT_LOCAL
        assert p.deadline.nanoseconds == INFINITE_NS
        got = list(r.decoded())
    assert [(t, ns) for t, _, ns in got] == [(t, ns) for t, _, ns in sorted(expected, key=lambda e: e[2])]
    for (t, ours, _), (_, theirs, _) in zip(got, sorted(expected, key=lambda e: e[2])):
        assert as_plain(ours) == as_plain(theirs), t


def test_ros2idl_schema_decodes_by_class(tmp_path):
    """rosbag2 writes `ros2idl` schemas where no .msg exists; we decode by the type's class."""
    idl = msgdefs._interface_file("geometry_msgs/msg/Point", ".idl").read_text()
    path = tmp_path / "idl.mcap"
    with BagWriter(path) as w:
        w.write_raw("/p", "geometry_msgs/msg/Point", serialize_message(Point(x=1.0, y=2.0, z=3.0)), T0,
                    definition=("ros2idl", "=" * 80 + "\nIDL: geometry_msgs/msg/Point\n" + idl))
    with BagReader(path) as r:
        assert r.schema("/p")[0] == "ros2idl"
        (_, msg, _), = list(r.decoded())
    assert (msg.x, msg.y, msg.z) == (1.0, 2.0, 3.0)


# --- reader behaviour ---------------------------------------------------------------------------

def test_reader_filters_and_orders(tmp_path):
    path = tmp_path / "order.mcap"
    with BagWriter(path, chunk_size=200) as w:   # many small chunks
        for i in [3, 0, 2, 1, 4]:                # written out of log-time order
            w.write("/a", String(data=f"a{i}"), T0 + i * 10, publish_time_ns=T0 + i * 10 - 5)
            w.write("/b", String(data=f"b{i}"), T0 + i * 10 + 1)
    with BagReader(path) as r:
        msgs = list(r.messages())
        assert [m.log_time_ns - T0 for m in msgs] == [0, 1, 10, 11, 20, 21, 30, 31, 40, 41]
        assert msgs[0].publish_time_ns == T0 - 5 and msgs[1].publish_time_ns == T0 + 1
        only_a = [m.log_time_ns - T0 for m in r.messages(topics="/a", start_ns=T0 + 10, end_ns=T0 + 30)]
        assert only_a == [10, 20, 30]
        assert [msg.data for _, msg, _ in r.decoded(["/b"])] == [f"b{i}" for i in range(5)]
        assert r.start_ns == T0 and r.end_ns == T0 + 41
        require_topics(r, ["/a", "/b"])
        with pytest.raises(BagError, match=r"order\.mcap.*missing topic\(s\) /c"):
            require_topics(r, ["/a", "/c"])


def test_point_cloud_layout_survives_the_bag(tmp_path):
    gt = empty(GROUND_TRUTH_DTYPE, 3)
    gt["x"], gt["u"], gt["class_id"], gt["visible"] = [1, 2, 3], [10.5, 20.5, 30.5], [0, 1, 2], [1, 0.5, 0]
    path = tmp_path / "gt.mcap"
    with BagWriter(path) as w:
        w.write("/uav1/ground_truth", records_to_pointcloud2(gt, make_header(T0, "map")), T0)
    with BagReader(path) as r:
        (_, msg, _), = list(r.decoded())
    back = pointcloud2_to_records(msg, GROUND_TRUTH_DTYPE)
    assert back.tobytes() == gt.tobytes()


# --- QoS ------------------------------------------------------------------------------------------

def test_qos_yaml_round_trip_and_old_forms(tmp_path):
    p = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=3, reliability=ReliabilityPolicy.BEST_EFFORT,
                   durability=DurabilityPolicy.TRANSIENT_LOCAL, deadline=Duration(seconds=1, nanoseconds=5))
    text = dump_qos_profiles([p])
    assert text.startswith("- history: keep_last\n  depth: 3\n  reliability: best_effort\n"
                           "  durability: transient_local\n  deadline:\n    sec: 1\n    nsec: 5\n")
    (q,) = parse_qos_profiles(text)
    assert (q.depth, q.reliability, q.durability, q.deadline.nanoseconds) == \
        (3, ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.TRANSIENT_LOCAL, 1_000_000_005)
    # rosbag2 <= v8 wrote enum integers; Foxy's fastrtps wrote {2147483647, 4294967295} for infinity
    v8 = ("- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n"
          "  deadline: {sec: 2147483647, nsec: 4294967295}\n  lifespan: {sec: 0, nsec: 0}\n"
          "  liveliness: 1\n  liveliness_lease_duration: {sec: 0, nsec: 0}\n"
          "  avoid_ros_namespace_conventions: false\n")
    (old,) = parse_qos_profiles(v8)
    assert old.history == HistoryPolicy.UNKNOWN and old.deadline.nanoseconds == INFINITE_NS
    # play: history unknown (not sent over discovery) becomes keep_last 10, policies kept
    offer = offer_for_playback([old, old])
    assert (offer.history, offer.depth, offer.reliability) == (HistoryPolicy.KEEP_LAST, 10, ReliabilityPolicy.RELIABLE)
    mixed = offer_for_playback([old, q])
    assert mixed.reliability == ReliabilityPolicy.RELIABLE and mixed.deadline.nanoseconds == 0
    # record: reliable only when every publisher is
    assert request_for_recording([old]).reliability == ReliabilityPolicy.RELIABLE
    assert request_for_recording([old, q]).reliability == ReliabilityPolicy.BEST_EFFORT
    assert request_for_recording([q]).durability == DurabilityPolicy.TRANSIENT_LOCAL
    with pytest.raises(ValueError, match="reliability 'sometimes'"):
        parse_qos_profiles("- reliability: sometimes\n")
    with pytest.raises(ValueError, match="not valid YAML"):
        parse_qos_profiles("- history: [keep_last\n")
    f = tmp_path / "overrides.yaml"
    f.write_text("/uav1/pose:\n  reliability: best_effort\n  depth: 2\n")
    assert load_qos_overrides(f)["/uav1/pose"].depth == 2
    f.write_text("/uav1/pose:\n  reliabilty: best_effort\n")
    with pytest.raises(ValueError, match=r"overrides\.yaml.*unknown QoS key"):
        load_qos_overrides(f)


# --- writer guarantees -------------------------------------------------------------------------

def test_writer_leaves_nothing_when_the_block_raises(tmp_path):
    path = tmp_path / "out.mcap"
    with pytest.raises(RuntimeError):
        with BagWriter(path) as w:
            w.write("/chatter", String(data="x"), T0)
            raise RuntimeError("simulated failure")
    assert list(tmp_path.iterdir()) == []


def test_writer_rejects_bad_input(tmp_path):
    path = tmp_path / "out.mcap"
    with BagWriter(path) as w:
        w.write("/chatter", String(data="x"), T0)
        with pytest.raises(BagError, match="already carries std_msgs/msg/String"):
            w.write("/chatter", Point(), T0)
        with pytest.raises(BagError, match="must be absolute"):
            w.write("chatter", String(), T0)
        with pytest.raises(ValueError, match="log_time_ns"):
            w.write("/chatter", String(), float("nan"))
        with pytest.raises(ValueError, match="log_time_ns"):
            w.write("/chatter", String(), -1)
        with pytest.raises(BagError, match="no message definition for fake_msgs/msg/Thing"):
            w.write_raw("/fake", "fake_msgs/msg/Thing", b"\x00\x01\x00\x00", T0)
        with pytest.raises(BagError, match="invalid|not one of"):
            w.write("/other", String(), T0, qos="- reliability: sometimes")
    assert [p.name for p in tmp_path.iterdir()] == ["out.mcap"]
    with BagReader(path) as r:
        assert r.message_count() == 1 and list(r.topics) == ["/chatter"]
    with pytest.raises(BagError, match="already closed"):
        w.write("/chatter", String(), T0)
    with pytest.raises(BagError, match="does not exist"):
        BagWriter(tmp_path / "missing" / "x.mcap")


# --- bad input ----------------------------------------------------------------------------------

def test_truncated_bag(tmp_path):
    path = tmp_path / "full.mcap"
    with BagWriter(path, chunk_size=4096) as w:
        for i in range(200):
            w.write("/chatter", String(data=f"message {i:04d} " + "x" * 100), T0 + i)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    with pytest.raises(BagError, match=r"cut\.mcap: truncated MCAP.*recovered \d+ message\(s\) readable"):
        BagReader(cut)
    with BagReader(cut, allow_truncated=True) as r:
        assert r.truncated and r.warnings and "cut.mcap" in r.warnings[0]
        n = r.message_count()
        got = [msg.data for _, msg, _ in r.decoded()]
    assert 50 < n < 200 and len(got) == n
    assert got == [f"message {i:04d} " + "x" * 100 for i in range(n)]   # a clean prefix


def test_corrupt_chunk_behind_an_intact_summary(tmp_path):
    path = tmp_path / "bad.mcap"
    with BagWriter(path, compression="none") as w:
        for i in range(50):
            w.write("/chatter", String(data=f"payload-{i:03d}"), T0 + i)
    data = bytearray(path.read_bytes())
    k = data.index(b"payload-025")
    data[k:k + 11] = b"PAYLOAD-XXX"           # chunk CRC no longer matches
    path.write_bytes(bytes(data))
    with BagReader(path) as r:
        with pytest.raises(BagError, match=r"bad\.mcap: corrupt MCAP chunk: crc"):
            list(r.messages())
    with BagReader(path, allow_truncated=True) as r:
        assert list(r.messages()) == [] and r.damaged and "corrupt" in r.warnings[-1]


@pytest.mark.parametrize("content, problem", [
    (b"", "empty file"),
    (b"hello, this is not a bag at all", "not an MCAP file"),
    (b"SQLite format 3\x00" + b"\x00" * 100, "SQLite3"),
    (b"\x89MCAP0\r\n" + b"\xff" * 64, "corrupt MCAP record|truncated MCAP"),
])
def test_not_a_bag(tmp_path, content, problem):
    path = tmp_path / "junk.mcap"
    path.write_bytes(content)
    with pytest.raises(BagError, match=rf"junk\.mcap: .*({problem})"):
        BagReader(path)
    with pytest.raises(BagError, match="no such file"):
        BagReader(tmp_path / "absent.mcap")


def test_unknown_type_is_a_clear_error(tmp_path):
    path = tmp_path / "fake.mcap"
    with BagWriter(path) as w:
        w.write_raw("/fake", "fake_msgs/msg/Thing", b"\x00\x01\x00\x00\x05\x00\x00\x00", T0,
                    definition=("ros2msg", "int32 value\n"))
    with BagReader(path) as r:
        assert r.topics == {"/fake": "fake_msgs/msg/Thing"}
        assert len(list(r.messages())) == 1          # raw access still works
        with pytest.raises(BagError, match=r"fake\.mcap: topic /fake: message type 'fake_msgs/msg/Thing' is not installed"):
            list(r.decoded())


# --- deterministic CDR ----------------------------------------------------------------------------

def test_zeroed_cdr_is_deterministic_and_matches_an_independent_serializer():
    from atr_ros.bag.cdr import pad_to_4, zero_padding

    store = get_typestore(Stores.ROS2_JAZZY)
    changed_some = False
    for topic, msg in list(sample_messages(3).items()) + [("/empty", CameraInfo())]:
        raw = serialize_message(msg)
        zeroed = zero_padding(raw, type(msg))
        assert len(zeroed) == len(raw)
        changed_some |= zeroed != raw
        # only alignment gaps differ: rosbags (which writes zero padding) produces the same bytes
        type_name = msgdefs.type_name_of(msg)
        theirs = bytes(store.serialize_cdr(store.deserialize_cdr(zeroed, type_name), type_name))
        assert theirs == zeroed, topic
        assert as_plain(deserialize_message(zeroed, type(msg))) == as_plain(msg)
        assert pad_to_4(zeroed)[len(zeroed):] == b"\0" * (-len(zeroed) % 4)
    assert changed_some          # rclpy leaves garbage in the gaps of at least some of these
    # data that does not fit the class's layout is left alone
    junk = b"\x00\x01\x00\x00" + b"\xff" * 9
    assert zero_padding(junk, CameraInfo) == junk


def test_same_messages_give_the_same_bag_bytes_in_two_processes(tmp_path):
    import subprocess
    import sys

    script = ("import sys; sys.path.insert(0, 'test'); from pathlib import Path;"
              "from test_bag_io import write_sample_bag; write_sample_bag(Path(sys.argv[1]))")
    for name in ("a", "b"):   # same file name (it is in the rosbag2 metadata), two folders
        (tmp_path / name).mkdir()
        subprocess.run([sys.executable, "-c", script, str(tmp_path / name / "bag.mcap")], check=True,
                       timeout=60, cwd=Path(__file__).resolve().parent.parent)
    a, b = ((tmp_path / n / "bag.mcap").read_bytes() for n in ("a", "b"))
    assert a == b
