"""Health counters of a processing node and their DiagnosticArray (published on /diagnostics).

`PipelineHealth` keeps what an operator needs to know about a frame pipeline: input and
processed rates over a sliding window, frames dropped (superseded by a newer one before they were
processed), frames skipped and messages rejected, each by reason, and the frame time and
latency (receive -> publish) of recent frames. Thread-safe: callbacks and a worker thread
update it while a timer reports it. Used by the detector and the fusion node.
"""
from __future__ import annotations

import threading
import time
from collections import deque

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from std_msgs.msg import Header


class RateMeter:
    """Events per second over the last `window_s` seconds (monotonic clock)."""

    def __init__(self, window_s: float = 5.0):
        self.window_s = float(window_s)
        self._times: deque[float] = deque()
        self._start = time.monotonic()
        self.total = 0

    def tick(self, now: float | None = None) -> None:
        self._times.append(time.monotonic() if now is None else now)
        self.total += 1

    def rate(self, now: float | None = None) -> float:
        now = time.monotonic() if now is None else now
        while self._times and self._times[0] < now - self.window_s:
            self._times.popleft()
        # during the first window, divide by the time since the meter started, not the window
        return len(self._times) / max(min(self.window_s, now - self._start), 1e-3)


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
    """Counters of one frame pipeline; `status()` turns them into a DiagnosticStatus."""

    def __init__(self, name: str, hardware_id: str = "", window_s: float = 5.0):
        self.name = name
        self.hardware_id = hardware_id
        self.window_s = float(window_s)
        self._lock = threading.Lock()
        self.received = RateMeter(window_s)
        self.processed = RateMeter(window_s)
        self.frame_time = DurationStats()
        self.latency = DurationStats()
        self.dropped = 0
        self.skipped: dict[str, int] = {}
        self.rejected: dict[str, int] = {}
        self.extra: dict[str, str] = {}
        self._last_problem = -1e18

    def note_received(self) -> None:
        with self._lock:
            self.received.tick()

    def note_dropped(self, n: int = 1) -> None:
        with self._lock:
            self.dropped += int(n)
            self._last_problem = time.monotonic()

    def note_skipped(self, reason: str) -> None:
        with self._lock:
            self.skipped[reason] = self.skipped.get(reason, 0) + 1
            self._last_problem = time.monotonic()

    def note_rejected(self, what: str) -> None:
        with self._lock:
            self.rejected[what] = self.rejected.get(what, 0) + 1
            self._last_problem = time.monotonic()

    def note_processed(self, frame_time_s: float, latency_s: float) -> None:
        with self._lock:
            self.processed.tick()
            self.frame_time.add(frame_time_s)
            self.latency.add(latency_s)

    def set_value(self, key: str, value) -> None:
        """An extra key shown in the status (e.g. the number of range bands)."""
        with self._lock:
            self.extra[key] = str(value)

    def snapshot(self) -> dict[str, float | int]:
        """The counters as plain numbers (for logs and tests)."""
        with self._lock:
            now = time.monotonic()
            out: dict[str, float | int] = {
                "frames_received": self.received.total, "frames_processed": self.processed.total,
                "frames_dropped": self.dropped,
                "input_rate_hz": self.received.rate(now), "processed_rate_hz": self.processed.rate(now),
                "frame_time_ms_mean": self.frame_time.mean * 1e3, "frame_time_ms_max": self.frame_time.max * 1e3,
                "latency_ms_mean": self.latency.mean * 1e3, "latency_ms_max": self.latency.max * 1e3,
            }
            out.update({f"skipped.{k}": v for k, v in sorted(self.skipped.items())})
            out.update({f"rejected.{k}": v for k, v in sorted(self.rejected.items())})
            return out

    def status(self) -> DiagnosticStatus:
        """OK while frames flow cleanly; WARN when frames were dropped/skipped or messages
        rejected in the last window; ERROR when input arrives but nothing was processed in it."""
        snap = self.snapshot()
        with self._lock:
            recent_problem = time.monotonic() - self._last_problem < self.window_s
            extra = dict(self.extra)
        if snap["input_rate_hz"] > 0 and snap["processed_rate_hz"] == 0:
            level, message = DiagnosticStatus.ERROR, "input arrives but no frame was processed"
        elif recent_problem:
            level, message = DiagnosticStatus.WARN, "frames dropped or skipped recently"
        elif snap["frames_received"] == 0:
            level, message = DiagnosticStatus.OK, "waiting for input"
        else:
            level, message = DiagnosticStatus.OK, "processing"
        values = [KeyValue(key=k, value=_fmt(v)) for k, v in snap.items()]
        values += [KeyValue(key=k, value=v) for k, v in sorted(extra.items())]
        return DiagnosticStatus(level=level, name=self.name, message=message,
                                hardware_id=self.hardware_id, values=values)

    def array(self, header: Header) -> DiagnosticArray:
        return DiagnosticArray(header=header, status=[self.status()])


def _fmt(v) -> str:
    if isinstance(v, float):
        return "nan" if v != v else f"{v:.3f}"
    return str(v)


def status_values(status: DiagnosticStatus) -> dict[str, str]:
    """A DiagnosticStatus' key/values as a dict (for subscribers and tests)."""
    return {kv.key: kv.value for kv in status.values}
