"""A throttled progress bar on stderr for long runs.

On a terminal it redraws one line (`\\r`) at most every `interval` seconds; into a log file
(not a TTY) it writes a plain line at most every `log_interval` seconds, so CI logs stay short.
Nothing is printed for runs that finish before the first interval.
"""
from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, total: int, label: str = "", stream=None, interval: float = 0.2,
                 log_interval: float = 5.0, enabled: bool = True, unit: str = "frames"):
        self.total = max(int(total), 0)
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval = interval if self.tty else log_interval
        self.enabled = enabled
        self.unit = unit
        self.start = time.monotonic()
        self.last = self.start
        self.done = 0
        self.drawn = False

    def update(self, n: int = 1) -> None:
        self.done += n
        now = time.monotonic()
        if self.enabled and now - self.last >= self.interval and self.done < self.total:
            self.last = now
            self._draw(now)

    def _draw(self, now: float, final: bool = False) -> None:
        elapsed = now - self.start
        rate = self.done / elapsed if elapsed > 0 else 0.0
        frac = self.done / self.total if self.total else 1.0
        eta = (self.total - self.done) / rate if rate > 0 else 0.0
        bar = "#" * int(round(24 * frac))
        text = (f"{self.label} [{bar:<24}] {self.done}/{self.total} {self.unit} "
                f"{rate:.1f}/s " + (f"{elapsed:.1f} s" if final else f"ETA {eta:.0f} s"))
        if self.tty:
            self.stream.write("\r" + text + ("\n" if final else ""))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()
        self.drawn = True

    def close(self) -> None:
        """Print the final line if anything was printed before."""
        if self.enabled and self.drawn:
            self._draw(time.monotonic(), final=True)
