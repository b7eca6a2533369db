"""Health counters of a processing node and their DiagnosticStatus (published on /diagnostics).

`PipelineHealth` keeps what an operator needs to know about a frame pipeline and grades it the
way diagnostic_updater's FrequencyStatus does: over a window of the last five updates (5
diagnostics periods) it measures the input rate against an expected rate (a parameter, or, with
none given, the rate of a reference stream: a camera driver publishes one camera_info per image,
so camera_info arriving without images means the images are lost on the way), with a tolerance
of 10 % and one event of slack for the window's quantisation. Against a reference stream it also
compares the counts in the window directly (inputs against reference messages, one of slack), so
a loss shows before a whole window has passed since the first input, and at rates too low for
the rate's own slack to see it. It also counts frames dropped
(superseded by a newer one before they were processed), frames skipped and messages rejected,
each by reason, the frame time and latency (receive -> publish) of recent frames, and the frame
in progress. Levels (the worst condition wins; the message names it):

- STALE: no input (nor reference) in the window;
- ERROR: the reference arrives but no input; input below half the expected rate (or half the
  reference's count in the window); input arrives
  but every frame of the window was skipped, or none was processed and none is in progress;
- WARN: input below (1 - tolerance) or above (1 + tolerance) times the expected rate, or more
  than one (and than the tolerance) fewer inputs than reference messages in the window; one frame
  in progress for longer than the window; frames dropped or skipped, messages rejected;
- OK: "processing at N Hz", "starting" (less than one window since the first input), "paused".

Thread-safe: callbacks and a worker thread update it while a timer reports it. Used by the
detector and the fusion node.
"""
from __future__ import annotations

import math
import threading
import time
from collections import deque

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from std_msgs.msg import Header

#: diagnostic_updater's FrequencyStatus defaults: tolerance 10 %, a window of 5 updates
RATE_TOLERANCE = 0.1
WINDOW_UPDATES = 5
#: below this fraction of the expected rate the input is an ERROR, not a WARN
ERROR_RATE_FRACTION = 0.5


class RateMeter:
    """Events over the last `window_s` seconds (monotonic clock)."""

    def __init__(self, window_s: float = 5.0):
        self.window_s = float(window_s)
        self._times: deque[float] = deque()
        self._start = time.monotonic()
        self.first: float | None = None
        self.last: float | None = None
        self.total = 0

    def tick(self, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        self._times.append(now)
        self.first = now if self.first is None else self.first
        self.last = now
        self.total += 1

    def count(self, now: float | None = None) -> int:
        """Events in the window ending at `now`."""
        now = time.monotonic() if now is None else now
        while self._times and self._times[0] < now - self.window_s:
            self._times.popleft()
        return len(self._times)

    def rate(self, now: float | None = None) -> float:
        now = time.monotonic() if now is None else now
        n = self.count(now)
        # during the first window, divide by the time since the meter started, not the window
        return n / max(min(self.window_s, now - self._start), 1e-3)


class DurationStats:
    """Last, mean and max of the most recent `n` durations (seconds)."""

    def __init__(self, n: int = 50):
        self._values: deque[float] = deque(maxlen=int(n))

    def add(self, seconds: float) -> None:
        self._values.append(float(seconds))

    @property
    def last(self) -> float:
        return self._values[-1] if self._values else float("nan")

    @property
    def mean(self) -> float:
        return sum(self._values) / len(self._values) if self._values else float("nan")

    @property
    def max(self) -> float:
        return max(self._values) if self._values else float("nan")


class PipelineHealth:
    """Counters of one frame pipeline; `status()` grades them (see the module docstring).
    `reference_name` names the stream whose rate is the expected input rate when no
    `expected_rate_hz` is set (the detector: camera_info)."""

    def __init__(self, name: str, hardware_id: str = "", window_s: float = 5.0,
                 input_name: str = "input", reference_name: str = ""):
        self.name = name
        self.hardware_id = hardware_id
        self.window_s = float(window_s)
        self.input_name = input_name
        self.reference_name = reference_name
        self.expected_rate_hz = 0.0
        self.tolerance = RATE_TOLERANCE
        self._lock = threading.Lock()
        self.received = RateMeter(window_s)
        self.processed = RateMeter(window_s)
        self.reference = RateMeter(window_s)
        self._dropped = RateMeter(window_s)
        self._skipped: dict[str, RateMeter] = {}
        self._rejected: dict[str, RateMeter] = {}
        self.frame_time = DurationStats()
        self.latency = DurationStats()
        self.extra: dict[str, str] = {}
        self.paused = False
        self._busy_since: float | None = None

    @classmethod
    def for_period(cls, name: str, period_s: float, **kw) -> "PipelineHealth":
        """Health graded over WINDOW_UPDATES diagnostics periods, as diagnostic_updater does."""
        return cls(name, window_s=WINDOW_UPDATES * float(period_s), **kw)

    # --- events -------------------------------------------------------------------------------

    @property
    def dropped(self) -> int:
        return self._dropped.total

    @property
    def skipped(self) -> dict[str, int]:
        with self._lock:
            return {k: m.total for k, m in self._skipped.items()}

    @property
    def rejected(self) -> dict[str, int]:
        with self._lock:
            return {k: m.total for k, m in self._rejected.items()}

    def note_received(self, now: float | None = None) -> None:
        with self._lock:
            self.received.tick(now)

    def note_reference(self, now: float | None = None) -> None:
        """One message of the reference stream (a camera_info)."""
        with self._lock:
            self.reference.tick(now)

    def note_dropped(self, n: int = 1, now: float | None = None) -> None:
        with self._lock:
            for _ in range(int(n)):
                self._dropped.tick(now)

    def note_skipped(self, reason: str, now: float | None = None) -> None:
        with self._lock:
            self._skipped.setdefault(reason, RateMeter(self.window_s)).tick(now)
            self._busy_since = None

    def note_rejected(self, what: str, now: float | None = None) -> None:
        with self._lock:
            self._rejected.setdefault(what, RateMeter(self.window_s)).tick(now)

    def begin_frame(self, now: float | None = None) -> None:
        """A frame is taken for processing (until note_processed, note_skipped or end_frame)."""
        with self._lock:
            self._busy_since = time.monotonic() if now is None else now

    def end_frame(self) -> None:
        with self._lock:
            self._busy_since = None

    def note_processed(self, frame_time_s: float, latency_s: float, now: float | None = None) -> None:
        with self._lock:
            self.processed.tick(now)
            self.frame_time.add(frame_time_s)
            self.latency.add(latency_s)
            self._busy_since = None

    def set_paused(self, paused: bool) -> None:
        with self._lock:
            self.paused = bool(paused)

    def set_value(self, key: str, value) -> None:
        """An extra key shown in the status (e.g. the number of range bands)."""
        with self._lock:
            self.extra[key] = str(value)

    # --- report -------------------------------------------------------------------------------

    def _expected(self, now: float) -> tuple[float, str]:
        """(expected input rate in Hz or 0, where it comes from)."""
        if self.expected_rate_hz > 0:
            return self.expected_rate_hz, "parameter"
        ref = self.reference
        if self.reference_name and ref.first is not None and now - ref.first >= self.window_s:
            return ref.count(now) / self.window_s, self.reference_name
        return 0.0, "none"

    def snapshot(self, now: float | None = None) -> dict[str, float | int | str]:
        """The counters as plain values (for logs and tests)."""
        with self._lock:
            return self._snapshot(time.monotonic() if now is None else now)

    def _snapshot(self, now: float) -> dict:
        expected, source = self._expected(now)
        lo = max(0.0, (1.0 - self.tolerance) * expected - 1.0 / self.window_s) if expected else float("nan")
        hi = (1.0 + self.tolerance) * expected + 1.0 / self.window_s if expected else float("nan")
        out: dict = {
            "frames_received": self.received.total, "frames_processed": self.processed.total,
            "frames_dropped": self._dropped.total,
            "input_rate_hz": self.received.rate(now), "processed_rate_hz": self.processed.rate(now),
            "expected_rate_hz": expected if expected else float("nan"), "expected_rate_source": source,
            "min_acceptable_rate_hz": lo, "max_acceptable_rate_hz": hi, "window_s": self.window_s,
            "received_in_window": self.received.count(now), "processed_in_window": self.processed.count(now),
            "dropped_in_window": self._dropped.count(now),
            "skipped_in_window": sum(m.count(now) for m in self._skipped.values()),
            "rejected_in_window": sum(m.count(now) for m in self._rejected.values()),
            "busy_s": 0.0 if self._busy_since is None else now - self._busy_since,
            "paused": str(self.paused).lower(),
            "frame_time_ms_mean": self.frame_time.mean * 1e3, "frame_time_ms_max": self.frame_time.max * 1e3,
            "latency_ms_mean": self.latency.mean * 1e3, "latency_ms_max": self.latency.max * 1e3,
        }
        if self.reference_name:
            out[f"{self.reference_name}_in_window"] = self.reference.count(now)
        out.update({f"skipped.{k}": m.total for k, m in sorted(self._skipped.items())})
        out.update({f"rejected.{k}": m.total for k, m in sorted(self._rejected.items())})
        return out

    def grade(self, now: float | None = None) -> tuple[int, str, dict]:
        """(level, message, snapshot) by the rules of the module docstring."""
        with self._lock:
            now = time.monotonic() if now is None else now
            snap = self._snapshot(now)
            skipped_now = {k: m.count(now) for k, m in sorted(self._skipped.items()) if m.count(now)}
            first_input, last_input = self.received.first, self.received.last
        w = self.window_s
        if self.paused:
            return DiagnosticStatus.OK, "paused (enabled is false): subscribed to nothing", snap
        found: list[tuple[int, str]] = []
        rate_low = False
        received, processed = snap["received_in_window"], snap["processed_in_window"]
        ref_count = snap.get(f"{self.reference_name}_in_window", 0) if self.reference_name else 0
        expected = 0.0 if math.isnan(snap["expected_rate_hz"]) else snap["expected_rate_hz"]
        if received == 0:
            if ref_count:
                found.append((DiagnosticStatus.ERROR,
                              f"no {self.input_name} in the last {w:g} s while {self.reference_name} arrives "
                              f"({ref_count} in the window): the {self.input_name}s are lost on the way"))
            elif last_input is None:
                found.append((DiagnosticStatus.STALE, f"no {self.input_name} received yet"))
            else:
                found.append((DiagnosticStatus.STALE, f"no {self.input_name} for {now - last_input:.1f} s"))
        elif expected > 0 and first_input is not None and now - first_input >= w:
            rate = received / w
            if rate < snap["min_acceptable_rate_hz"]:
                rate_low = True
                level = DiagnosticStatus.ERROR if rate < ERROR_RATE_FRACTION * expected else DiagnosticStatus.WARN
                found.append((level, f"{self.input_name} rate {rate:.2f} Hz is below the expected "
                                     f"{expected:.2f} Hz ({snap['expected_rate_source']}): about "
                                     f"{100.0 * (1.0 - rate / expected):.0f} % do not arrive"))
            elif rate > snap["max_acceptable_rate_hz"]:
                found.append((DiagnosticStatus.WARN, f"{self.input_name} rate {rate:.2f} Hz is above the "
                                                     f"expected {expected:.2f} Hz ({snap['expected_rate_source']})"))
        if received and ref_count and not self.expected_rate_hz > 0 and not rate_low:
            missing = ref_count - received
            if missing > max(1.0, self.tolerance * ref_count):
                level = DiagnosticStatus.ERROR if received < ERROR_RATE_FRACTION * ref_count else DiagnosticStatus.WARN
                found.append((level, f"only {received} of {ref_count} {self.input_name}s arrived in the last "
                                     f"{w:g} s (one per {self.reference_name}): below the expected, about "
                                     f"{100.0 * missing / ref_count:.0f} % do not arrive"))
        busy = snap["busy_s"]
        if busy > w:
            found.append((DiagnosticStatus.WARN, f"one frame in progress for {busy:.1f} s"))
        if received and not processed and busy == 0.0:
            if skipped_now:
                found.append((DiagnosticStatus.ERROR, f"every frame of the last {w:g} s was skipped ("
                              + ", ".join(f"{k} {v}" for k, v in skipped_now.items()) + ")"))
            else:
                found.append((DiagnosticStatus.ERROR, f"{self.input_name} arrives but no frame was processed "
                                                      f"in the last {w:g} s"))
        problems = []
        if snap["dropped_in_window"]:
            problems.append(f"{snap['dropped_in_window']} dropped (superseded while busy)")
        if skipped_now:
            problems.append("skipped: " + ", ".join(f"{k} {v}" for k, v in skipped_now.items()))
        if snap["rejected_in_window"]:
            problems.append(f"{snap['rejected_in_window']} messages rejected")
        if problems:
            found.append((DiagnosticStatus.WARN, f"in the last {w:g} s: " + "; ".join(problems)))
        if not found:
            if processed:
                found.append((DiagnosticStatus.OK, f"processing at {processed / w:.2f} Hz"))
            else:
                found.append((DiagnosticStatus.OK, "starting"))
        found.sort(key=lambda lm: -_severity(lm[0]))
        level = found[0][0]
        return level, "; ".join(m for _, m in found), snap

    def status(self, now: float | None = None) -> DiagnosticStatus:
        level, message, snap = self.grade(now)
        with self._lock:
            extra = dict(self.extra)
        values = [KeyValue(key=k, value=_fmt(v)) for k, v in snap.items()]
        values += [KeyValue(key=k, value=v) for k, v in sorted(extra.items())]
        return DiagnosticStatus(level=level, name=self.name, message=message,
                                hardware_id=self.hardware_id, values=values)

    def array(self, header: Header) -> DiagnosticArray:
        return DiagnosticArray(header=header, status=[self.status()])


def _severity(level) -> int:
    """STALE (3) ranks above ERROR (2): nothing arrives at all."""
    return int(level[0] if isinstance(level, (bytes, bytearray)) else level)


def _fmt(v) -> str:
    if isinstance(v, float):
        return "nan" if v != v else f"{v:.3f}"
    return str(v)


def status_values(status: DiagnosticStatus) -> dict[str, str]:
    """A DiagnosticStatus' key/values as a dict (for subscribers and tests)."""
    return {kv.key: kv.value for kv in status.values}
