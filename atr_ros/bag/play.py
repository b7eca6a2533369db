"""`atr play BAG`: publish a bag's messages over DDS with the bag's timing.

The CDR bytes from the bag are published as they are (`Publisher.publish(bytes)`, no decode /
encode round trip). Each message's due time is an absolute deadline on the monotonic clock,
``t0 + (log_time - start) / rate``, so timing errors never accumulate: the player sleeps until
~1 ms before a deadline and spins the rest. QoS per topic comes from the bag's
`offered_qos_profiles` (rosbag2's rules, see qos.offer_for_playback) unless `--qos-overrides`
gives one. A truncated bag plays up to the damage, with a warning saying how much was
recovered. Before the first message the player waits (by default up to
`WAIT_FOR_SUBSCRIBERS_S`) for every topic to have a subscriber, so the first messages are not
lost to DDS discovery. Every option is checked first: a bad value is refused with one line
naming the option (`PlayOptions.check`).
"""
from __future__ import annotations

import argparse
import itertools
import json
import math
import queue
import sys
import threading
import time
from dataclasses import dataclass, field

from atr_ros.bag import BagError
from atr_ros.bag.session import eprint, ros_node, split_ros_args, stop_on_signals
from atr_ros.outputs import atomic_file, output_file

SPIN_MARGIN_NS = 1_000_000      # busy-wait the last millisecond before a deadline
PROGRESS_PERIOD_S = 0.5
WAIT_FOR_SUBSCRIBERS_S = 5.0    # default --wait-for-subscribers: discovery takes ~0.1-2 s on a loaded machine
RATE_RANGE = (1e-3, 1e3)        # --rate: slower than 1/1000 or faster than 1000x is not playback
CLOCK_HZ_RANGE = (1e-3, 1e4)
MAX_WAIT_S = 24 * 3600.0        # the longest any of the waiting options may be


@dataclass
class PlayOptions:
    rate: float = 1.0
    loop: bool = False
    start_s: float = 0.0
    duration_s: float | None = None
    topics: list[str] | None = None
    remap: dict[str, str] = field(default_factory=dict)
    clock_hz: float | None = None
    qos_overrides: dict = field(default_factory=dict)
    wait_for_subscribers_s: float = WAIT_FOR_SUBSCRIBERS_S
    ack_timeout_s: float = 5.0
    #: seconds the node stays up after the last message: Fast DDS sends asynchronously, and a
    #: best-effort sample (images, sensor-data QoS) still queued when the participant is destroyed
    #: is lost without a trace (measured: the last image lost in 4 of 28 one-frame plays)
    linger_s: float = 0.5
    progress: bool = True

    def check(self) -> None:
        """ValueError naming the first option with a bad value (NaN, infinite, out of range,
        or a combination that cannot play)."""
        def number(option, value, lo, hi, lo_open=False):
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value) \
                    or value < lo or value > hi or (lo_open and value == lo):
                low = f"> {lo:g}" if lo_open else f">= {lo:g}"
                raise ValueError(f"{option} must be a finite number {low} and <= {hi:g}, got {value!r}")
        number("--rate", self.rate, *RATE_RANGE)
        number("--start", self.start_s, 0.0, 1e9)
        if self.duration_s is not None:
            number("--duration", self.duration_s, 0.0, 1e9)
            if self.loop and self.duration_s == 0:
                raise ValueError("--loop with --duration 0 would replay one instant without end; "
                                 "give a --duration > 0")
        if self.clock_hz is not None:
            number("--clock", self.clock_hz, *CLOCK_HZ_RANGE)
        number("--wait-for-subscribers", self.wait_for_subscribers_s, 0.0, MAX_WAIT_S)
        number("--ack-timeout", self.ack_timeout_s, 0.0, MAX_WAIT_S)
        number("--linger", self.linger_s, 0.0, MAX_WAIT_S)


@dataclass
class PlayStats:
    published: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)
    loops: int = 0
    clock_published: int = 0
    max_late_ms: float = 0.0
    mean_late_ms: float = 0.0
    last_late_ms: float = 0.0      # the pacing figure: last message's send time - its due time
    span_s: float = 0.0            # bag time covered by the selection
    wall_s: float = 0.0            # wall time from t0 to the last message
    interrupted: bool = False
    warnings: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def parse_remaps(items: list[str] | None) -> dict[str, str]:
    out = {}
    for item in items or []:
        src, sep, dst = item.partition(":=")
        if not sep or not src or not dst:
            raise ValueError(f"--remap '{item}' is not FROM:=TO")
        for name in (src, dst):
            if not name.startswith("/"):
                raise ValueError(f"--remap '{item}': topic names must be absolute (start with /)")
        out[src] = dst
    return out


def prefetched(iterable, max_items: int = 512):
    """Iterate `iterable` on a reader thread, `max_items` ahead, so chunk decompression never
    delays a message that is due (zstd and crc32 release the GIL). Exceptions are re-raised."""
    q: queue.Queue = queue.Queue(maxsize=max_items)
    done = object()
    cancelled = threading.Event()

    def feed():
        try:
            for item in iterable:
                while not cancelled.is_set():
                    try:
                        q.put((True, item), timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if cancelled.is_set():
                    return
            q.put((True, done))
        except BaseException as e:  # handed to the consumer
            q.put((False, e))

    t = threading.Thread(target=feed, name="atr-play-prefetch", daemon=True)
    t.start()
    try:
        while True:
            ok, item = q.get()
            if not ok:
                raise item
            if item is done:
                return
            yield item
    finally:
        cancelled.set()
        t.join(timeout=1.0)


def _sleep_until(deadline_ns: int, stop) -> bool:
    """Wait until the monotonic clock reaches `deadline_ns`; False if `stop` was set."""
    while True:
        remaining = deadline_ns - time.monotonic_ns()
        if remaining <= 0:
            return not stop.is_set()
        if stop.is_set():
            return False
        if remaining > SPIN_MARGIN_NS:
            stop.wait((remaining - SPIN_MARGIN_NS) / 1e9)


def play_window(reader: BagReader, options: PlayOptions) -> tuple[int, int]:
    """(first, last) log time to play, from --start and --duration; ValueError naming the
    option when the window is outside the bag or cannot be looped."""
    options.check()
    span_s = (reader.end_ns - reader.start_ns) / 1e9
    if options.start_s > span_s:
        raise ValueError(f"--start {options.start_s:g} is past the end of {reader.path} "
                         f"(its messages span {span_s:.3f} s)")
    start_ns = reader.start_ns + int(round(options.start_s * 1e9))
    end_ns = reader.end_ns
    if options.duration_s is not None:
        end_ns = min(end_ns, start_ns + int(round(options.duration_s * 1e9)))
    if options.loop and end_ns == start_ns:
        raise ValueError(f"--loop: the selection of {reader.path} spans 0 s of bag time (one instant); "
                         "it would be replayed without end")
    return start_ns, end_ns


class Player:
    """Publishes one bag through `node`. `run(stop)` returns PlayStats."""

    def __init__(self, reader: BagReader, options: PlayOptions, node):
        from atr_ros.bag.qos import offer_for_playback
        self.reader, self.opt, self.node = reader, options, node
        self.start_ns, self.end_ns = play_window(reader, options)
        bag_topics = reader.topics
        if options.topics is not None:
            self.topics = [t for t in dict.fromkeys(options.topics) if t in bag_topics]
            if not self.topics:
                raise BagError(f"{reader.path}: none of the requested topics are in the bag "
                               f"(bag has: {', '.join(sorted(bag_topics)) or 'none'})")
            for t in options.topics:
                if t not in bag_topics:
                    eprint(f"[atr play] warning: {reader.path}: no topic {t} in the bag")
        else:
            self.topics = sorted(bag_topics)
        self.publishers = {}
        self.qos = {}
        for topic in self.topics:
            cls = reader.message_class(topic)          # BagError when the type is not installed
            out_topic = options.remap.get(topic, topic)
            qos = options.qos_overrides.get(topic) or options.qos_overrides.get(out_topic)
            if qos is None:
                qos = offer_for_playback(reader.qos_profiles(topic))
            self.qos[topic] = qos
            self.publishers[topic] = node.create_publisher(cls, out_topic, qos)
        self.clock_pub = None
        if options.clock_hz is not None:
            from rclpy.qos import QoSProfile, ReliabilityPolicy
            from rosgraph_msgs.msg import Clock
            self._Clock = Clock
            # rclcpp::ClockQoS: best effort, keep_last 1 (what rosbag2's player uses).
            self.clock_pub = node.create_publisher(
                Clock, "/clock", QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    def describe(self) -> list[str]:
        from atr_ros.bag.qos import describe
        lines = []
        for topic in self.topics:
            out = self.opt.remap.get(topic, topic)
            arrow = f" -> {out}" if out != topic else ""
            lines.append(f"{topic}{arrow} [{self.reader.topics[topic]}] "
                         f"({describe(self.qos[topic])}, {self.reader.message_count(topic)} msgs)")
        return lines

    def wait_for_subscribers(self, stop) -> list[str]:
        """Wait up to the option's seconds for every publisher to match a subscriber; the
        topics still without one."""
        deadline = time.monotonic() + self.opt.wait_for_subscribers_s
        while True:
            lonely = [t for t, p in self.publishers.items() if p.get_subscription_count() == 0]
            if not lonely or time.monotonic() >= deadline or stop.is_set():
                return lonely
            stop.wait(0.02)

    def _bag_time_at(self, t0_ns: int, now_ns: int) -> int:
        return self.start_ns + int((now_ns - t0_ns) * self.opt.rate)

    def _publish_clock(self, t0_ns: int, now_ns: int, stats: PlayStats):
        ns = min(max(self._bag_time_at(t0_ns, now_ns), self.start_ns), self.end_ns)
        msg = self._Clock()
        msg.clock.sec, msg.clock.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
        self.clock_pub.publish(msg)
        stats.clock_published += 1

    def _wait(self, due_ns: int, t0_ns: int, stop, stats: PlayStats, clock_state: list) -> bool:
        """Wait for a message deadline, publishing /clock ticks that fall before it."""
        if self.clock_pub is not None:
            period_ns = int(1e9 / self.opt.clock_hz)
            while clock_state[0] <= due_ns:
                if not _sleep_until(clock_state[0], stop):
                    return False
                self._publish_clock(t0_ns, clock_state[0], stats)
                clock_state[0] += period_ns
        return _sleep_until(due_ns, stop)

    def run(self, stop) -> PlayStats:
        stats = PlayStats(per_topic={t: 0 for t in self.topics})
        stats.span_s = max(0, self.end_ns - self.start_ns) / 1e9
        total = sum(self.reader.message_count(t) for t in self.topics)
        rate = self.opt.rate
        late_sum = 0.0
        t0 = None
        next_progress = 0.0
        while True:
            # Fetch (decompress) the first message before the clock starts, so it is not late.
            it = prefetched(self.reader.messages(self.topics, self.start_ns, self.end_ns))
            first = next(it, None)
            if t0 is None:
                t0 = time.monotonic_ns()
            clock_state = [t0]
            last_due = t0
            count_this_loop = 0
            for m in itertools.chain([first] if first is not None else [], it):
                due = t0 + int((m.log_time_ns - self.start_ns) / rate)
                if not self._wait(due, t0, stop, stats, clock_state):
                    stats.interrupted = True
                    break
                self.publishers[m.topic].publish(m.data)
                late = (time.monotonic_ns() - due) / 1e6
                stats.published += 1
                stats.per_topic[m.topic] += 1
                stats.max_late_ms = max(stats.max_late_ms, late)
                stats.last_late_ms = late
                late_sum += late
                last_due = due
                count_this_loop += 1
                now = time.monotonic()
                if self.opt.progress and now >= next_progress:
                    next_progress = now + PROGRESS_PERIOD_S
                    bag_s = (m.log_time_ns - self.start_ns) / 1e9
                    eprint(f"[atr play] {bag_s:7.2f} / {stats.span_s:.2f} s  "
                           f"{stats.published} / {total} msgs  rate x{rate:g}"
                           + (f"  loop {stats.loops + 1}" if self.opt.loop else ""))
            stats.wall_s = (last_due - t0) / 1e9
            stats.loops += 1
            if stats.interrupted or stop.is_set() or not self.opt.loop or count_this_loop == 0:
                break
            # Next loop starts one mean message interval after the last message, and never
            # before the selected window has passed (messages bunched at one instant).
            gap = (stats.span_s / max(1, count_this_loop - 1)) if count_this_loop > 1 else 0.1
            t0 = max(last_due, t0 + int((self.end_ns - self.start_ns) / rate)) + int(gap * 1e9 / rate)
        stats.mean_late_ms = late_sum / stats.published if stats.published else 0.0
        stats.warnings = list(self.reader.warnings)
        return stats

    def wait_for_acks(self) -> list[str]:
        """Give reliable subscribers time to acknowledge everything; topics that did not."""
        from rclpy.duration import Duration
        pending = []
        for topic, pub in self.publishers.items():
            if not pub.wait_for_all_acked(Duration(seconds=self.opt.ack_timeout_s)):
                pending.append(topic)
        return pending


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="atr play", description="Publish a rosbag2 MCAP bag over DDS "
                                "with its timing (raw CDR, QoS from the bag).")
    p.add_argument("bag", help="the .mcap file")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1)")
    p.add_argument("--loop", action="store_true", help="play again and again until stopped")
    p.add_argument("--start", type=float, default=0.0, metavar="SEC",
                   help="start SEC seconds after the bag's first message")
    p.add_argument("--duration", type=float, default=None, metavar="SEC",
                   help="play only SEC seconds of bag time")
    p.add_argument("--topics", nargs="+", metavar="T", help="play only these topics")
    p.add_argument("--remap", nargs="+", metavar="FROM:=TO", default=[], help="rename topics")
    p.add_argument("--clock", nargs="?", type=float, const=40.0, default=None, metavar="HZ",
                   help="publish rosgraph_msgs/Clock on /clock at HZ (default 40) with the bag's time")
    p.add_argument("--qos-overrides", metavar="FILE",
                   help="rosbag2 QoS override YAML: topic -> profile")
    p.add_argument("--wait-for-subscribers", type=float, default=WAIT_FOR_SUBSCRIBERS_S, metavar="SEC",
                   help="before the first message, wait up to SEC s for every topic to have a "
                        f"subscriber, so no message is lost to discovery (default {WAIT_FOR_SUBSCRIBERS_S:g}; 0: "
                        "do not wait)")
    p.add_argument("--ack-timeout", type=float, default=5.0, metavar="SEC",
                   help="at the end, wait up to SEC s for reliable subscribers to acknowledge")
    p.add_argument("--linger", type=float, default=0.5, metavar="SEC",
                   help="then stay up SEC s more so queued best-effort messages go out (default 0.5)")
    p.add_argument("--no-progress", action="store_true", help="no progress lines on stderr")
    p.add_argument("--stats", metavar="FILE", help="write the pacing figures as JSON to FILE")
    return p


def main(argv: list[str] | None = None) -> int:
    own, ros_args = split_ros_args(list(sys.argv[1:] if argv is None else argv))
    args = build_parser().parse_args(own)
    from atr_ros.bag.qos import load_qos_overrides
    from atr_ros.bag.reader import BagReader
    try:
        opts = PlayOptions(rate=args.rate, loop=args.loop, start_s=args.start,
                           duration_s=args.duration, topics=args.topics,
                           remap=parse_remaps(args.remap), clock_hz=args.clock,
                           wait_for_subscribers_s=args.wait_for_subscribers,
                           ack_timeout_s=args.ack_timeout, linger_s=args.linger,
                           progress=not args.no_progress)
        opts.check()
        if args.stats:
            output_file(args.stats, [args.bag])      # refused before playing, not after the whole bag
        if args.qos_overrides:
            opts.qos_overrides = load_qos_overrides(args.qos_overrides)
        reader = BagReader(args.bag, allow_truncated=True)
        try:
            play_window(reader, opts)
        except ValueError:
            reader.close()
            raise
    except (BagError, ValueError) as e:
        eprint(f"atr play: {e}")
        return 2
    with reader, stop_on_signals() as stop:
        for w in reader.warnings:
            eprint(f"[atr play] warning: {w}")
        n_warned = len(reader.warnings)
        try:
            with ros_node("atr_play", ros_args) as (node, _):
                player = Player(reader, opts, node)
                for line in player.describe():
                    eprint(f"[atr play] {line}")
                if opts.wait_for_subscribers_s > 0:
                    lonely = player.wait_for_subscribers(stop)
                    if lonely:
                        eprint(f"[atr play] no subscriber yet on: {', '.join(lonely)}")
                stats = player.run(stop)
                pending = player.wait_for_acks() if not stop.is_set() else []
                if pending:
                    eprint(f"[atr play] warning: not acknowledged within {opts.ack_timeout_s:g} s: "
                           f"{', '.join(pending)}")
                if not stop.is_set():
                    stop.wait(opts.linger_s)
        except (BagError, ValueError) as e:
            eprint(f"atr play: {e}")
            return 1
        for w in reader.warnings[n_warned:]:   # damage found while playing
            eprint(f"[atr play] warning: {w}")
        eprint(f"[atr play] published {stats.published} messages on {len(player.topics)} topics"
               f" in {stats.wall_s:.2f} s (bag {stats.span_s:.2f} s, x{opts.rate:g}); pacing: last "
               f"message {stats.last_late_ms:+.2f} ms from its due time, worst {stats.max_late_ms:+.2f} ms"
               + ("; interrupted" if stats.interrupted else ""))
        if args.stats:
            try:
                with atomic_file(args.stats, inputs=[args.bag]) as f:
                    f.write(json.dumps(stats.as_dict(), indent=1))
            except ValueError as e:
                eprint(f"atr play: {e}")
                return 1
            except OSError as e:
                eprint(f"atr play: {args.stats}: cannot write stats: {e.strerror or e}")
                return 1
    corrupt = reader.damaged and not reader.truncated
    if corrupt:
        eprint(f"atr play: {reader.path}: played up to the damage; the bag is corrupt")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
