"""`BagWriter`: single-file MCAP bags as rosbag2 (Jazzy) writes them.

Layout (rosbag2_storage_mcap): header profile ``ros2``; one Schema per message type (name
'pkg/msg/Type', encoding ``ros2msg``, the full definition with its dependencies, see msgdefs);
one Channel per topic (message encoding ``cdr``, metadata ``offered_qos_profiles`` in the v9 YAML
form and ``topic_type_hash``); zstd-compressed chunks with message indexes; a ``rosbag2`` Metadata
record holding the bag's metadata.yaml (version 9) as ``serialized_metadata``; a summary with
Statistics, chunk/metadata indexes and summary offsets.

Where the bag goes follows `atr_ros.outputs.output_file`: `path` must be a regular file or
absent (a FIFO or a device is refused), a symbolic link is followed, and an input of the run is
never the output. Two ways of writing:

- atomic (the default, for the tools that make a bag from other files): written under a hidden
  temporary name beside `path` and renamed to `path` only on a clean close, so a crash or an
  exception inside the ``with`` block never leaves a partial bag;
- incremental (``incremental=True``, for `atr record`): written at `path` itself, each chunk
  handed to the operating system as soon as it is complete, and a chunk completed at least
  every `flush_interval_s` seconds (`tick()`) as well as at `chunk_size` bytes. A process that
  is killed leaves a bag that lacks only its summary and the open chunk; `BagReader(path,
  allow_truncated=True)` reads every complete chunk of it (what rosbag2's MCAP storage does).
"""
from __future__ import annotations

import math
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import yaml
from mcap.writer import CompressionType, Writer
from rclpy.serialization import serialize_message

from atr_ros.bag import BagError
from atr_ros.bag.cdr import pad_to_4, zero_padding
from atr_ros.bag.msgdefs import message_definition, normalize_type_name, type_hash, type_name_of
from atr_ros.bag.qos import as_qos_profiles, dump_qos_profiles, qos_to_dict
from atr_ros.outputs import output_file, temp_beside

try:  # the library string rosbag2 writes is "libmcap <version>"; ours says who wrote the file
    from importlib.metadata import version as _pkg_version
    _MCAP_VERSION = _pkg_version("mcap")
except Exception:  # pragma: no cover - metadata missing in odd installs
    _MCAP_VERSION = "unknown"

LIBRARY = f"atr_ros rosbag2_storage_mcap-compatible writer (python mcap {_MCAP_VERSION})"
ROSBAG2_METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE, "": CompressionType.NONE}
_MAX_TIME = 2**64 - 1


@dataclass
class _Channel:
    id: int
    type_name: str
    qos_profiles: list          # list[QoSProfile] (for the metadata record)
    qos_yaml: str
    count: int = 0


def _check_time(value, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{what} must be an integer number of nanoseconds, got {value!r}")
    if isinstance(value, float):
        if not math.isfinite(value) or value != int(value):
            raise ValueError(f"{what} must be an integer number of nanoseconds, got {value!r}")
        value = int(value)
    if not 0 <= value <= _MAX_TIME:
        raise ValueError(f"{what} {value} is outside 0 .. 2^64-1 ns")
    return int(value)


class BagWriter:
    """Write a rosbag2-compatible MCAP file.

    >>> with BagWriter("out.mcap") as w:
    ...     w.write("/uav1/pose", pose_msg, log_time_ns=stamp_ns)

    `write` registers a schema and a channel from the message's type on a topic's first use.
    Thread-safe (the recorder writes from subscription callbacks).
    """

    def __init__(self, path: str | Path, compression: str = "zstd", chunk_size: int = 1 << 20,
                 inputs=(), incremental: bool = False, flush_interval_s: float | None = None):
        self.path = Path(path)
        if compression not in _COMPRESSION:
            raise ValueError(f"unknown compression '{compression}' (zstd, lz4 or none)")
        if not (isinstance(chunk_size, int) and chunk_size > 0):
            raise ValueError(f"chunk_size must be a positive number of bytes, got {chunk_size!r}")
        if flush_interval_s is not None and not (math.isfinite(flush_interval_s) and flush_interval_s > 0):
            raise ValueError(f"flush_interval_s must be a positive number of seconds, got {flush_interval_s!r}")
        self.compression = "" if compression == "none" else compression
        self.incremental = bool(incremental)
        self.flush_interval_s = flush_interval_s
        try:
            real = Path(output_file(self.path, inputs, what="bag"))
        except ValueError as e:
            raise BagError(str(e)) from None
        self._real = real
        self._lock = threading.Lock()
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, _Channel] = {}
        self._start_ns: int | None = None
        self._end_ns = 0
        self._count = 0
        self._unflushed = 0              # messages in the open chunk (incremental writing)
        self._last_flush = time.monotonic()
        self._open = False
        self._file = None
        self._tmp = None if self.incremental else Path(temp_beside(str(real)))
        # from the file's creation to a started writer, whatever stops it (an OSError, a signal
        # raised as outputs.Stopped) takes the file with it
        try:
            try:
                self._file = open(real, "wb") if self.incremental else open(self._tmp, "xb")
            except OSError as e:
                self._tmp = None            # not ours: nothing to take away
                raise BagError(f"{self.path}: cannot write bag: {e.strerror or e}") from None
            try:
                self._mcap = Writer(self._file, chunk_size=int(chunk_size),
                                    compression=_COMPRESSION[compression], enable_crcs=True)
                self._mcap.start(profile="ros2", library=LIBRARY)
                self._file.flush()
            except Exception as e:
                raise BagError(f"{self.path}: cannot start MCAP writer: {e}") from None
            self._open = True
        except BaseException:
            self._discard()
            raise

    # --- context manager -------------------------------------------------------------------
    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False

    @property
    def message_count(self) -> int:
        return self._count

    @property
    def topics(self) -> dict[str, str]:
        return {t: c.type_name for t, c in self._channels.items()}

    # --- writing ---------------------------------------------------------------------------
    def write(self, topic: str, msg, log_time_ns: int, qos=None, publish_time_ns: int | None = None):
        """Serialize an rclpy message (CDR with zeroed alignment gaps, padded to 4 bytes as DDS
        delivers it, see cdr.py) and write it. `qos` (a QoSProfile, a list of them or a rosbag2 YAML string) is recorded as the
        topic's offered QoS on its first message."""
        try:
            type_name = type_name_of(msg)
        except ValueError as e:
            raise BagError(f"{self.path}: topic {topic}: {e}") from None
        # Zeroed alignment gaps (deterministic bytes) and DDS's 4-byte tail padding: see cdr.py.
        data = pad_to_4(zero_padding(serialize_message(msg), type(msg)))
        self.write_raw(topic, type_name, data, log_time_ns, offered_qos_profiles=qos,
                       publish_time_ns=publish_time_ns)

    def write_raw(self, topic: str, type_name: str, cdr_bytes: bytes, log_time_ns: int,
                  offered_qos_profiles=None, publish_time_ns: int | None = None,
                  definition: tuple[str, str] | None = None):
        """Write already-serialized CDR bytes. `definition` = (schema encoding, text) overrides
        the locally generated schema (to copy a schema from another bag verbatim)."""
        log_time = _check_time(log_time_ns, "log_time_ns")
        pub_time = log_time if publish_time_ns is None else _check_time(publish_time_ns, "publish_time_ns")
        if not isinstance(cdr_bytes, (bytes, bytearray, memoryview)):
            raise BagError(f"{self.path}: topic {topic}: data must be bytes, got {type(cdr_bytes).__name__}")
        with self._lock:
            if not self._open:
                raise BagError(f"{self.path}: bag is already closed")
            channel = self._channels.get(topic)
            if channel is None:
                channel = self._add_channel(topic, type_name, offered_qos_profiles, definition)
            else:
                try:
                    same = normalize_type_name(type_name) == channel.type_name
                except ValueError:
                    same = False
                if not same:
                    raise BagError(f"{self.path}: topic {topic} already carries {channel.type_name}, "
                                   f"cannot write {type_name}")
            channel.count += 1
            self._mcap.add_message(channel.id, log_time=log_time, data=bytes(cdr_bytes),
                                   publish_time=pub_time, sequence=channel.count)
            self._count += 1
            self._start_ns = log_time if self._start_ns is None else min(self._start_ns, log_time)
            self._end_ns = max(self._end_ns, log_time)
            if self.incremental:
                # a chunk the size limit completed goes to the OS now, not when Python's buffer fills
                self._file.flush()
                self._unflushed += 1
                self._flush_if_due()

    def _add_channel(self, topic, type_name, offered_qos_profiles, definition) -> _Channel:
        if not isinstance(topic, str) or len(topic) < 2 or topic[0] != "/" or topic[-1] == "/" \
                or any(ch.isspace() for ch in topic):
            raise BagError(f"{self.path}: topic name {topic!r} must be absolute, like /uav1/pose")
        try:
            type_name = normalize_type_name(type_name)
        except ValueError as e:
            raise BagError(f"{self.path}: topic {topic}: {e}") from None
        try:
            profiles = as_qos_profiles(offered_qos_profiles, f"topic {topic}: ")
        except ValueError as e:
            raise BagError(f"{self.path}: {e}") from None
        qos_yaml = offered_qos_profiles if isinstance(offered_qos_profiles, str) \
            else dump_qos_profiles(profiles)
        schema_id = self._schemas.get(type_name)
        if schema_id is None:
            if definition is None:
                try:
                    definition = message_definition(type_name)
                except (LookupError, ValueError, OSError) as e:
                    raise BagError(f"{self.path}: topic {topic}: no message definition for "
                                   f"{type_name}: {e}") from None
            encoding, text = definition
            schema_id = self._mcap.register_schema(name=type_name, encoding=encoding,
                                                   data=text.encode("utf-8"))
            self._schemas[type_name] = schema_id
        channel_id = self._mcap.register_channel(
            topic=topic, message_encoding="cdr", schema_id=schema_id,
            metadata={"offered_qos_profiles": qos_yaml, "topic_type_hash": type_hash(type_name)})
        channel = _Channel(channel_id, type_name, profiles, qos_yaml)
        self._channels[topic] = channel
        return channel

    # --- finishing -------------------------------------------------------------------------
    def _rosbag2_metadata(self) -> str:
        """metadata.yaml's content (without the top-level key), as rosbag2 stores it in MCAP."""
        start = self._start_ns or 0
        duration = max(0, self._end_ns - start) if self._count else 0
        info = {
            "version": ROSBAG2_METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": self._count,
            "topics_with_message_count": [
                {"topic_metadata": {
                    "name": topic, "type": c.type_name, "serialization_format": "cdr",
                    "offered_qos_profiles": [qos_to_dict(p) for p in c.qos_profiles],
                    "type_description_hash": type_hash(c.type_name)},
                 "message_count": c.count}
                for topic, c in self._channels.items()],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self._real.name],
            "files": [{"path": self._real.name,
                       "starting_time": {"nanoseconds_since_epoch": start},
                       "duration": {"nanoseconds": duration},
                       "message_count": self._count}],
            "custom_data": None,
            "ros_distro": ROS_DISTRO,
        }
        return yaml.safe_dump(info, sort_keys=False, default_flow_style=False)

    def flush(self):
        """Complete the open chunk and hand everything written so far to the operating system
        (incremental writing; an atomic writer only pushes Python's buffer, its open chunk
        stays in memory until it is full)."""
        with self._lock:
            if not self._open:
                return
            if self.incremental:
                self._flush_chunk()
            else:
                self._file.flush()

    def tick(self) -> None:
        """Complete the open chunk when it is older than `flush_interval_s` (incremental
        writing): call it now and then when messages may stop coming."""
        with self._lock:
            if self._open and self.incremental:
                self._flush_if_due()

    def _flush_if_due(self) -> None:
        if self.flush_interval_s is not None and self._unflushed \
                and time.monotonic() - self._last_flush >= self.flush_interval_s:
            self._flush_chunk()

    def _flush_chunk(self) -> None:
        if self._unflushed:
            self._mcap.flush()           # completes the chunk, writes it and its message indexes
        self._file.flush()
        self._unflushed = 0
        self._last_flush = time.monotonic()

    def close(self):
        """Finish the summary and move the file to `path` (atomic writing). Idempotent."""
        with self._lock:
            if not self._open:
                return
            self._open = False
            try:
                self._mcap.add_metadata("rosbag2", {"serialized_metadata": self._rosbag2_metadata()})
                self._mcap.finish()
                self._file.flush()
                os.fsync(self._file.fileno())
                self._file.close()
                if self._tmp is not None:
                    os.replace(self._tmp, self._real)
            except BaseException as e:
                self._discard()
                if isinstance(e, OSError):
                    raise BagError(f"{self.path}: cannot finish bag: {e.strerror or e}") from None
                raise

    def abort(self):
        """Atomic writing: drop the bag, nothing is left at `path` or beside it. Incremental
        writing: stop, keeping every chunk already written (the file stays readable with
        allow_truncated, as after a crash). Idempotent."""
        with self._lock:
            self._open = False
            self._discard()

    def _discard(self):
        try:
            if self._file is not None and not self._file.closed:
                if self.incremental:
                    self._file.flush()
                self._file.close()
        except OSError:
            pass
        if self._tmp is not None:
            try:
                self._tmp.unlink()
            except FileNotFoundError:
                pass

    def __del__(self):  # an unfinished writer that is garbage-collected leaves no temp file
        try:
            if getattr(self, "_open", False):
                self.abort()
        except Exception:
            pass
