"""What `atr play` and `atr record` share: a private rclpy context and node, and a clean stop
on Ctrl-C, SIGTERM and every other catchable signal that would end the process (our own
handlers, so the tools can finish their files before exiting)."""
from __future__ import annotations

import signal
import sys
import threading
from contextlib import contextmanager
from typing import Iterator

from atr_ros.outputs import STOP_SIGNALS, StopFlag


def split_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """(our arguments, ['--ros-args', ...]) split at the first --ros-args."""
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        return argv[:i], argv[i:]
    return list(argv), []


@contextmanager
def stop_on_signals() -> Iterator[StopFlag]:
    """A StopFlag set by SIGINT, SIGTERM or any other catchable signal that would end the process
    (`atr_ros.outputs.STOP_SIGNALS`: SIGHUP when the terminal closes, SIGQUIT, ...) while the
    block runs; the previous handlers come back afterwards. Only the main thread can install
    handlers; elsewhere the flag is just returned."""
    stop = StopFlag()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    old = {}

    def handler(signum, frame):
        stop.set()

    for sig in STOP_SIGNALS:
        old[sig] = signal.signal(sig, handler)
    try:
        yield stop
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


@contextmanager
def ros_node(name: str, ros_args: list[str] | None = None, parameter_overrides=None):
    """An rclpy node in its own context (no rclpy signal handlers); shut down on exit."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    context = rclpy.Context()
    args = [sys.argv[0] if sys.argv else name] + list(ros_args or [])
    rclpy.init(args=args, context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        node = rclpy.create_node(name, context=context, parameter_overrides=parameter_overrides or [])
        yield node, context
    finally:
        if node is not None:
            node.destroy_node()
        if context.ok():
            context.shutdown()


def eprint(*parts, end: str = "\n") -> None:
    print(*parts, file=sys.stderr, end=end, flush=True)
