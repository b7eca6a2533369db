"""`BagReader`: read rosbag2 MCAP bags (ours, rosbag2's, rosbags') in log-time order.

A bag with an intact summary is read through its chunk indexes (messages merged across chunks
in log-time order). A bag without a usable summary, e.g. one whose writer was killed, is scanned
record by record: every complete chunk before the damage is readable. Such a bag raises
`BagError` unless `allow_truncated=True`, which reads up to the damage and records the problem in
`.warnings`.

Schemas may be ``ros2msg`` or ``ros2idl`` (rosbag2 falls back to IDL where no .msg file exists);
`decoded()` does not parse them: it imports the rclpy class named by the type and deserializes
the CDR bytes with it.
"""
from __future__ import annotations

import io
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator

from mcap.exceptions import EndOfFile
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Footer, Header, Message, Schema
from mcap.stream_reader import MAGIC_SIZE, StreamReader, breakup_chunk
from rclpy.serialization import deserialize_message

from atr_ros.bag import BagError
from atr_ros.bag.msgdefs import message_class, normalize_type_name
from atr_ros.bag.qos import parse_qos_profiles
from atr_ros.outputs import raise_if_stopped

MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass(frozen=True)
class BagMessage:
    """One message as stored: raw CDR bytes plus where and when."""
    topic: str
    type_name: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes
    sequence: int = 0


@dataclass(frozen=True)
class _ChannelInfo:
    id: int
    topic: str
    type_name: str
    message_encoding: str
    schema_encoding: str
    schema_text: str
    offered_qos: str


def _describe(e: BaseException) -> str:
    text = str(e).strip() or type(e).__name__
    return text.splitlines()[0]


class BagReader:
    """Read an MCAP bag. Use as a context manager (or call `close()`)."""

    def __init__(self, path: str | Path, allow_truncated: bool = False):
        self.path = Path(path)
        self.allow_truncated = bool(allow_truncated)
        self.warnings: list[str] = []
        self.profile = ""
        self.library = ""
        self.truncated = False   # the file ends early (killed writer, cut copy)
        self.damaged = False     # the file has damage of any kind (truncation included)
        self.recovered = ""      # for a damaged file read by a scan: what could be read, in words
        self._damage = ""
        self._damage_at = 0
        self._chunks = 0
        try:
            self._file = open(self.path, "rb")
        except FileNotFoundError:
            raise BagError(f"{self.path}: no such file") from None
        except IsADirectoryError:
            raise BagError(f"{self.path}: is a folder, not an MCAP file") from None
        except OSError as e:
            raise BagError(f"{self.path}: cannot open: {e.strerror or e}") from None
        try:
            self._open()
        except BaseException:
            self._file.close()
            raise

    # --- opening -----------------------------------------------------------------------------
    def _fail(self, problem: str):
        raise BagError(f"{self.path}: {problem}")

    def _open(self):
        f = self._file
        f.seek(0, io.SEEK_END)
        self.size = f.tell()
        f.seek(0)
        start = f.read(16)
        magic = start[:MAGIC_SIZE]
        if self.size == 0:
            self._fail("empty file, not an MCAP bag")
        if magic != MCAP_MAGIC:
            if start.startswith(b"SQLite format 3"):
                self._fail("is a rosbag2 SQLite3 (.db3) bag, not MCAP; only MCAP bags are supported")
            self._fail("not an MCAP file (bad magic bytes)")
        self._channels: dict[int, _ChannelInfo] = {}
        self._schemas: dict[int, Schema] = {}
        self._counts: dict[int, int] = {}
        self._start = 0
        self._end = 0
        self._indexed = False
        summary = None
        try:
            f.seek(0)
            header = next(StreamReader(f, skip_magic=False, record_size_limit=self.size).records)
            if isinstance(header, Header):
                self.profile, self.library = header.profile, header.library
            f.seek(0)
            reader = SeekingReader(f, validate_crcs=True, record_size_limit=self.size)
            summary = reader.get_summary()
        except Exception:
            summary = None  # no footer/summary: scan below says what is wrong
        stats = summary.statistics if summary is not None else None
        if summary is not None and stats is not None and (summary.chunk_indexes or stats.message_count == 0):
            self._indexed = True
            self._schemas = dict(summary.schemas)
            for cid, ch in summary.channels.items():
                self._add_channel(ch)
            self._counts = {cid: int(n) for cid, n in stats.channel_message_counts.items()}
            self._message_total = int(stats.message_count)
            self._start, self._end = int(stats.message_start_time), int(stats.message_end_time)
            self._sorted = True
        else:
            self._scan_summary()
        if self.profile and self.profile != "ros2":
            self.warnings.append(f"{self.path}: MCAP profile is '{self.profile}', not 'ros2'")

    def _add_channel(self, ch: Channel):
        schema = self._schemas.get(ch.schema_id)
        type_name = schema.name if schema is not None else ""
        try:
            type_name = normalize_type_name(type_name) if type_name else ""
        except ValueError:
            pass  # a non-ROS schema name: keep it, decoding will say it is unknown
        text = ""
        if schema is not None:
            text = schema.data.decode("utf-8", errors="replace")
        self._channels[ch.id] = _ChannelInfo(
            ch.id, ch.topic, type_name, ch.message_encoding,
            schema.encoding if schema is not None else "", text,
            ch.metadata.get("offered_qos_profiles", ""))

    def _records(self) -> Iterator[object]:
        """Every record in file order, chunks broken up; stops at the first damage (recorded
        in self._damage), or at the footer. Uses its own file handle, so two iterations can
        run side by side."""
        with open(self.path, "rb") as f:
            yield from self._records_from(f)

    def _records_from(self, f) -> Iterator[object]:
        reader = StreamReader(f, skip_magic=False, emit_chunks=True, validate_crcs=True,
                              record_size_limit=self.size)
        it = reader.records
        ok_until = MAGIC_SIZE
        while True:
            try:
                record = next(it)
                inner = breakup_chunk(record, validate_crc=True) if isinstance(record, Chunk) else None
            except StopIteration:
                return
            except (EndOfFile, struct.error) as e:
                self._note_damage(ok_until, truncated=True, detail=_describe(e))
                return
            except Exception as e:  # McapError, CRC mismatch, bad zstd frame, bad UTF-8, ...
                self._note_damage(ok_until, truncated=f.tell() >= self.size, detail=_describe(e))
                return
            ok_until = f.tell()
            if inner is not None:
                self._chunks += 1
                yield from inner
            else:
                yield record
            if isinstance(record, Footer):
                return

    def _note_damage(self, offset: int, truncated: bool, detail: str):
        self.damaged = True
        self._damage_at = offset
        self.truncated = self.truncated or truncated
        if truncated and offset >= self.size:
            self._damage = (f"truncated MCAP: the file ends after {self.size} bytes without a summary or "
                            "footer (its writer was stopped before it closed the file)")
        elif truncated:
            self._damage = (f"truncated MCAP: the file ends inside a record after byte {offset} "
                            f"of {self.size} (no footer)")
        else:
            self._damage = f"corrupt MCAP record after byte {offset} of {self.size}: {detail}"

    def _scan_summary(self):
        """Build channels, counts and times from a linear scan (no usable summary)."""
        total, last, ordered = 0, None, True
        start = end = 0
        self._chunks = 0
        for record in self._records():
            if isinstance(record, Schema):
                self._schemas[record.id] = record
            elif isinstance(record, Channel):
                self._add_channel(record)
            elif isinstance(record, Message):
                if record.channel_id not in self._channels:
                    continue
                self._counts[record.channel_id] = self._counts.get(record.channel_id, 0) + 1
                t = int(record.log_time)
                start = t if total == 0 else min(start, t)
                end = max(end, t)
                if last is not None and t < last:
                    ordered = False
                last = t
                total += 1
            elif isinstance(record, Header) and not self.profile:
                self.profile, self.library = record.profile, record.library
        self._message_total, self._start, self._end, self._sorted = total, start, end, ordered
        if self.damaged:
            topics = len({self._channels[c].topic for c, n in self._counts.items() if n})
            span = (end - start) / 1e9 if total else 0.0
            lost = self.size - self._damage_at
            self.recovered = (f"recovered {total} message(s) readable before the damage ({self._chunks} complete "
                              f"chunk(s), {topics} topic(s), {span:.3f} s of log time)"
                              + (f"; the last {lost} of {self.size} bytes are lost" if lost > 0 else ""))
            problem = f"{self._damage}; {self.recovered}"
            if not self.allow_truncated:
                self._fail(problem + " (allow_truncated=True / `atr play` read them)")
            self.warnings.append(f"{self.path}: {problem}")

    # --- context manager ---------------------------------------------------------------------
    def __enter__(self) -> "BagReader":
        return self

    def __exit__(self, *exc) -> bool:
        self.close()
        return False

    def close(self):
        self._file.close()

    # --- what is in the bag --------------------------------------------------------------------
    @property
    def topics(self) -> dict[str, str]:
        """topic -> 'pkg/msg/Type' for every channel in the bag."""
        out: dict[str, str] = {}
        for ch in self._channels.values():
            out.setdefault(ch.topic, ch.type_name)
        return out

    def _topic_channels(self, topic: str) -> list[_ChannelInfo]:
        chans = [c for c in self._channels.values() if c.topic == topic]
        if not chans:
            raise KeyError(f"{self.path}: no topic '{topic}' (topics: {', '.join(sorted(self.topics)) or 'none'})")
        return chans

    def offered_qos(self, topic: str) -> str:
        """The topic's `offered_qos_profiles` metadata (rosbag2 YAML; '' when absent)."""
        texts = [c.offered_qos for c in self._topic_channels(topic) if c.offered_qos]
        return texts[0] if texts else ""

    def qos_profiles(self, topic: str) -> list:
        """The topic's offered QoS as rclpy QoSProfiles (all channels of the topic)."""
        out = []
        for c in self._topic_channels(topic):
            try:
                out += parse_qos_profiles(c.offered_qos, f"topic {topic}: ")
            except ValueError as e:
                raise BagError(f"{self.path}: {e}") from None
        return out

    def schema(self, topic: str) -> tuple[str, str]:
        """(schema encoding, schema text) of the topic's type, as stored."""
        c = self._topic_channels(topic)[0]
        return c.schema_encoding, c.schema_text

    def message_encoding(self, topic: str) -> str:
        return self._topic_channels(topic)[0].message_encoding

    @property
    def start_ns(self) -> int:
        """log time of the first message (0 for an empty bag)."""
        return self._start

    @property
    def end_ns(self) -> int:
        """log time of the last message (0 for an empty bag)."""
        return self._end

    def message_count(self, topic: str | None = None) -> int:
        if topic is None:
            return self._message_total
        return sum(self._counts.get(c.id, 0) for c in self._channels.values() if c.topic == topic)

    # --- messages ----------------------------------------------------------------------------
    def messages(self, topics: Iterable[str] | str | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[BagMessage]:
        """Messages in log-time order (ties in file order); `start_ns`/`end_ns` are inclusive
        log-time bounds. Damage found while reading raises BagError, or, with
        allow_truncated, ends the iteration with a warning."""
        if isinstance(topics, str):
            topics = [topics]
        wanted = None if topics is None else set(topics)
        if self._indexed:
            yield from self._indexed_messages(wanted, start_ns, end_ns)
        else:
            yield from self._scanned_messages(wanted, start_ns, end_ns)

    def _make(self, channel: _ChannelInfo, m: Message) -> BagMessage:
        return BagMessage(channel.topic, channel.type_name, int(m.log_time), int(m.publish_time),
                          bytes(m.data), int(m.sequence))

    def _indexed_messages(self, wanted, start_ns, end_ns):
        # Its own handle: iterations may interleave (SeekingReader seeks the stream it reads).
        with open(self.path, "rb") as f:
            yield from self._indexed_from(f, wanted, start_ns, end_ns)

    def _indexed_from(self, f, wanted, start_ns, end_ns):
        reader = SeekingReader(f, validate_crcs=True, record_size_limit=self.size)
        it = reader.iter_messages(topics=None if wanted is None else sorted(wanted),
                                  starting_at=start_ns, ending_at=end_ns, log_time_order=True)
        while True:
            try:
                _, ch, m = next(it)
            except StopIteration:
                return
            except Exception as e:  # a damaged chunk behind an intact summary
                self.damaged = True
                problem = f"corrupt MCAP chunk: {_describe(e)}"
                if not self.allow_truncated:
                    self._fail(problem)
                self.warnings.append(f"{self.path}: {problem}; stopped reading there")
                return
            info = self._channels.get(ch.id)
            if info is not None:
                yield self._make(info, m)

    def _scanned_messages(self, wanted, start_ns, end_ns):
        def selected():
            for record in self._records():
                if not isinstance(record, Message):
                    continue
                info = self._channels.get(record.channel_id)
                if info is None or (wanted is not None and info.topic not in wanted):
                    continue
                if start_ns is not None and record.log_time < start_ns:
                    continue
                if end_ns is not None and record.log_time > end_ns:
                    continue
                yield self._make(info, record)

        if self._sorted:
            yield from selected()
        else:  # out-of-order log times without an index: sort in memory (stable: file order)
            yield from sorted(selected(), key=lambda m: m.log_time_ns)

    def decoded(self, topics: Iterable[str] | str | None = None, start_ns: int | None = None,
                end_ns: int | None = None) -> Iterator[tuple[str, object, int]]:
        """(topic, rclpy message, log_time_ns) in log-time order."""
        if isinstance(topics, str):
            topics = [topics]
        selected = set(self.topics) if topics is None else set(topics) & set(self.topics)
        classes = {t: self.message_class(t) for t in sorted(selected)}
        for m in self.messages(selected, start_ns, end_ns):
            try:
                msg = deserialize_message(m.data, classes[m.topic])
            except Exception as e:
                raise_if_stopped()      # a stop signal that landed inside the decoder
                raise BagError(f"{self.path}: message on {m.topic} at log time {m.log_time_ns} "
                               f"cannot be decoded as {m.type_name}: {_describe(e)}") from None
            yield m.topic, msg, m.log_time_ns

    def message_class(self, topic: str) -> type:
        """The rclpy class that decodes `topic`; BagError when it is not installed or the
        topic is not CDR."""
        c = self._topic_channels(topic)[0]
        if c.message_encoding != "cdr":
            raise BagError(f"{self.path}: topic {topic} is encoded as '{c.message_encoding}', not cdr")
        if not c.type_name:
            raise BagError(f"{self.path}: topic {topic} has no schema, so its type is unknown")
        try:
            return message_class(c.type_name)
        except (LookupError, ValueError) as e:
            raise BagError(f"{self.path}: topic {topic}: {e}") from None


def open_recovering(path: str | Path, warn) -> BagReader:
    """A bag for a tool to read whole: one cut short (a recorder that was killed, a copy that
    stopped) is read up to its last complete chunk and `warn(text)` is told how much was
    recovered; a corrupt bag, or one with nothing readable before the damage, is refused
    (BagError naming the file and the problem)."""
    reader = BagReader(path, allow_truncated=True)
    if reader.damaged:
        problem = reader.warnings[-1] if reader.warnings else f"{reader.path}: damaged MCAP"
        if not reader.truncated or reader.message_count() == 0:
            reader.close()
            raise BagError(problem)
        warn(f"{problem}; reading what was recovered")
    return reader


def require_topics(reader: BagReader, topics: Iterable[str]) -> None:
    """BagError naming the bag and the missing topics unless all are present."""
    missing = [t for t in topics if t not in reader.topics]
    if missing:
        raise BagError(f"{reader.path}: missing topic(s) {', '.join(missing)} "
                       f"(bag has: {', '.join(sorted(reader.topics)) or 'none'})")
