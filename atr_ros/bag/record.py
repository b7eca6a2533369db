"""`atr record -o OUT.mcap (TOPIC ... | --all)`: record DDS topics into a rosbag2 MCAP bag.

Subscriptions are raw (`raw=True`: the CDR bytes as they came off the wire) and each message is
written from its callback with the receive time as log time and the publisher's source
timestamp as publish time. Every ~0.5 s the graph is polled, so topics that appear later are
picked up; each subscription's QoS is adapted to the publishers (rosbag2's rules: reliable only
if every publisher is), and the publishers' offered QoS goes into the channel metadata. Ctrl-C,
SIGTERM (or another catchable stop signal) drains what DDS has already delivered, then closes
the file so it is complete.

The bag is written at OUT itself, one chunk at a time (`BagWriter(incremental=True)`): a chunk
is completed and handed to the operating system every `--flush-interval` seconds or
`--chunk-size` bytes, whichever comes first, so a recorder killed without warning (SIGKILL, a
power cut of the process) loses at most the open chunk; `atr play` and the other tools read
such a bag up to its last complete chunk and say how much they recovered.
"""
from __future__ import annotations

import argparse
import math
import re
import sys
import time
from pathlib import Path

from atr_ros.bag import BagError
from atr_ros.bag.session import eprint, ros_node, split_ros_args, stop_on_signals

POLL_PERIOD_S = 0.5
FLUSH_INTERVAL_S = 1.0   # default --flush-interval
CHUNK_SIZE = 1 << 20     # default --chunk-size
DRAIN_QUIET_S = 0.2      # on stop: keep taking messages until none came for this long
DRAIN_MAX_S = 2.0


class Recorder:
    """Subscribes `node` to the selected topics as they appear and writes to `writer`."""

    def __init__(self, node, writer: BagWriter, topics: list[str] | None = None,
                 exclude: str | None = None, depth: int = 100, log=eprint):
        self.node, self.writer, self.log = node, writer, log
        self.wanted = None if topics is None else [self._absolute(t) for t in topics]
        self.exclude = re.compile(exclude) if exclude else None
        self.depth = int(depth)
        self.subscriptions: dict[str, object] = {}
        self.counts: dict[str, int] = {}
        self.received = 0
        self.error: str | None = None     # set when a write fails; recording stops
        self._warned: set[str] = set()
        self._reliable: dict[str, bool] = {}

    @staticmethod
    def _absolute(topic: str) -> str:
        return topic if topic.startswith("/") else "/" + topic

    def _selected(self, topic: str) -> bool:
        if self.wanted is not None and topic not in self.wanted:
            return False
        if self.exclude is not None and self.exclude.search(topic):
            return False
        return True

    def poll_graph(self) -> None:
        """Subscribe to every selected topic that has a publisher and no subscription yet."""
        from atr_ros.bag.msgdefs import message_class
        from atr_ros.bag.qos import describe, request_for_recording
        for topic, types in self.node.get_topic_names_and_types():
            if not self._selected(topic):
                continue
            if topic in self.subscriptions:
                self._check_late_publishers(topic)
                continue
            infos = self.node.get_publishers_info_by_topic(topic)
            if not infos:
                continue   # only subscribers so far: nothing to record, and no QoS to match
            if len(types) > 1 and topic not in self._warned:
                self._warned.add(topic)
                self.log(f"[atr record] warning: {topic} has several types {types}; recording {types[0]}")
            type_name = types[0]
            try:
                cls = message_class(type_name)
            except (LookupError, ValueError) as e:
                if topic not in self._warned:
                    self._warned.add(topic)
                    self.log(f"[atr record] warning: cannot record {topic}: {e}")
                continue
            offered = [i.qos_profile for i in infos]
            qos = request_for_recording(offered, self.depth)
            self._reliable[topic] = qos.reliability == 1
            callback = self._make_callback(topic, type_name, offered)
            self.subscriptions[topic] = self.node.create_subscription(cls, topic, callback, qos, raw=True)
            self.counts[topic] = 0
            self.log(f"[atr record] subscribed to {topic} [{type_name}] ({describe(qos)})")

    def _check_late_publishers(self, topic: str) -> None:
        # A best-effort publisher that appears after we subscribed reliably cannot match.
        if not self._reliable.get(topic) or topic + "#qos" in self._warned:
            return
        infos = self.node.get_publishers_info_by_topic(topic)
        if any(i.qos_profile.reliability != 1 for i in infos):
            self._warned.add(topic + "#qos")
            self.log(f"[atr record] warning: a best-effort publisher joined {topic} after it was "
                     "subscribed reliably; its messages cannot be received")

    def _make_callback(self, topic: str, type_name: str, offered: list):
        writer, clock = self.writer, self.node.get_clock()

        def on_message(data: bytes, info) -> None:
            if self.error is not None:
                return
            recv = clock.now().nanoseconds
            sent = info.get("source_timestamp") if isinstance(info, dict) else None
            try:
                writer.write_raw(topic, type_name, data, recv, offered_qos_profiles=offered,
                                 publish_time_ns=sent if sent else recv)
            except Exception as e:   # e.g. disk full: stop, but keep what is already written
                self.error = f"cannot write {topic}: {e}"
                return
            self.counts[topic] += 1
            self.received += 1

        return on_message


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="atr record", description="Record DDS topics into a rosbag2 "
                                "MCAP bag (raw CDR, publisher QoS kept).")
    p.add_argument("-o", "--output", required=True, metavar="OUT.mcap", help="bag file to write")
    p.add_argument("topics", nargs="*", metavar="TOPIC", help="topics to record")
    p.add_argument("-a", "--all", action="store_true", help="record every topic")
    p.add_argument("--exclude", metavar="REGEX", help="skip topics matching REGEX (re.search)")
    p.add_argument("--depth", type=int, default=100, help="subscription queue depth (default 100)")
    p.add_argument("--compression", choices=["zstd", "lz4", "none"], default="zstd")
    p.add_argument("--chunk-size", type=int, default=CHUNK_SIZE, metavar="BYTES",
                   help=f"complete a chunk at this many bytes (default {CHUNK_SIZE})")
    p.add_argument("--flush-interval", type=float, default=FLUSH_INTERVAL_S, metavar="SEC",
                   help=f"complete a chunk at least every SEC seconds (default {FLUSH_INTERVAL_S:g}): "
                        "a killed recorder loses at most the last SEC seconds")
    p.add_argument("--use-sim-time", action="store_true",
                   help="stamp log times with /clock instead of the system clock")
    p.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")
    return p


def main(argv: list[str] | None = None) -> int:
    own, ros_args = split_ros_args(list(sys.argv[1:] if argv is None else argv))
    parser = build_parser()
    args = parser.parse_args(own)
    from atr_ros.bag.writer import BagWriter
    if bool(args.topics) == bool(args.all):
        eprint("atr record: give either TOPIC ... or --all")
        return 2
    if args.depth < 1:
        eprint(f"atr record: --depth must be >= 1, got {args.depth}")
        return 2
    if args.chunk_size < 1:
        eprint(f"atr record: --chunk-size must be >= 1 byte, got {args.chunk_size}")
        return 2
    if not (math.isfinite(args.flush_interval) and 0 < args.flush_interval <= 3600):
        eprint(f"atr record: --flush-interval must be a number of seconds in (0, 3600], got {args.flush_interval}")
        return 2
    if args.exclude:
        try:
            re.compile(args.exclude)
        except re.error as e:
            eprint(f"atr record: --exclude '{args.exclude}' is not a valid regex: {e}")
            return 2
    out = Path(args.output)
    if out.exists() and not args.overwrite:
        eprint(f"atr record: {out}: already exists (use --overwrite to replace it)")
        return 2
    try:
        writer = BagWriter(out, compression=args.compression, chunk_size=args.chunk_size,
                           incremental=True, flush_interval_s=args.flush_interval)
    except (BagError, ValueError) as e:
        eprint(f"atr record: {e}")
        return 2
    params = []
    if args.use_sim_time:
        from rclpy.parameter import Parameter
        params = [Parameter("use_sim_time", Parameter.Type.BOOL, True)]
    try:
        with stop_on_signals() as stop, ros_node("atr_record", ros_args, params) as (node, context):
            from rclpy.executors import SingleThreadedExecutor
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(node)
            recorder = Recorder(node, writer, None if args.all else args.topics, args.exclude,
                                args.depth)
            eprint(f"[atr record] recording to {out} "
                   f"({'all topics' if args.all else ', '.join(recorder.wanted)}); Ctrl-C to stop")
            next_poll = 0.0
            while not stop.is_set() and recorder.error is None:
                now = time.monotonic()
                if now >= next_poll:
                    recorder.poll_graph()
                    next_poll = now + POLL_PERIOD_S
                executor.spin_once(timeout_sec=0.05)
                writer.tick()        # a chunk is completed every --flush-interval, traffic or not
            # Drain: messages DDS already delivered to our readers are "received"; take them all.
            t_end = time.monotonic() + DRAIN_MAX_S
            quiet_since, seen = time.monotonic(), recorder.received
            while time.monotonic() < t_end:
                executor.spin_once(timeout_sec=0.02)
                if recorder.received != seen:
                    seen, quiet_since = recorder.received, time.monotonic()
                elif time.monotonic() - quiet_since >= DRAIN_QUIET_S:
                    break
            executor.remove_node(node)
            executor.shutdown()
    except BaseException as e:
        # Whatever went wrong, keep what was received: close the bag so it is complete.
        try:
            writer.close()
        except Exception:
            writer.abort()
        if isinstance(e, (BagError, ValueError, OSError)):
            eprint(f"atr record: {out}: {e}")
            return 1
        raise
    try:
        writer.close()
    except (BagError, OSError) as e:
        eprint(f"atr record: {e}")
        return 1
    counts = ", ".join(f"{t}: {n}" for t, n in sorted(recorder.counts.items())) or "nothing"
    eprint(f"[atr record] wrote {writer.message_count} messages to {out} ({counts})")
    if recorder.error is not None:
        eprint(f"atr record: {out}: {recorder.error}; stopped")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
