"""atr_ros.outputs.StopFlag: the stop request that signal handlers set and the tools' main
loops wait on (`atr launch`, `atr play`, `atr record`, the nodes' runner)."""
from __future__ import annotations

import subprocess
import sys
import threading
import time

from atr_ros.outputs import StopFlag

# A signal every millisecond while the main thread waits in short steps: with threading.Event in
# place of StopFlag this hangs within a second (the handler's set() waits for the lock that its own
# thread holds inside wait()), which is how `atr launch` once ignored a Ctrl-C for good.
STORM = """
import signal, sys, time
from atr_ros.outputs import StopFlag
stop = StopFlag()
count = [0]
def handler(*_):
    count[0] += 1
    stop.set()
signal.signal(signal.SIGALRM, handler)
signal.setitimer(signal.ITIMER_REAL, 0.001, 0.001)
end = time.monotonic() + 1.5
while time.monotonic() < end:
    stop.wait(0.0005)
signal.setitimer(signal.ITIMER_REAL, 0)
print("handled", count[0])
"""


def test_a_signal_storm_during_waits_never_hangs_the_waiting_thread():
    res = subprocess.run([sys.executable, "-c", STORM], capture_output=True, text=True, timeout=30)
    assert res.returncode == 0, res.stderr
    assert int(res.stdout.split()[-1]) > 500


def test_wait_returns_at_its_timeout_or_as_soon_as_the_flag_is_set():
    stop = StopFlag()
    t0 = time.monotonic()
    assert stop.wait(0.05) is False and 0.05 <= time.monotonic() - t0 < 0.5
    threading.Timer(0.05, stop.set).start()
    t0 = time.monotonic()
    assert stop.wait(5.0) is True and time.monotonic() - t0 < 1.0
    assert stop.is_set() and stop.wait(0) is True
