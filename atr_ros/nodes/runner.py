"""The one way our executables start and stop a node (`detector`, `fusion`).

A node whose parameters are refused at start-up (a bad params file, a value out of range) exits
with status 2 and the reason on one line, not a traceback; Ctrl-C and an external shutdown end
it cleanly with status 0; the node's own `stop()` (a worker thread, if any) runs before it is
destroyed, so no thread outlives the context.
"""
from __future__ import annotations

import sys
from typing import Callable

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

#: start-up errors that mean "the configuration is wrong" (exit 2), not a bug
CONFIG_ERRORS = (ValueError, rclpy.exceptions.InvalidParameterValueException,
                 rclpy.exceptions.InvalidParameterTypeException)


def run_node(name: str, make_node: Callable[[], Node], argv: list[str] | None = None) -> int:
    """Init rclpy with argv (default sys.argv), build the node, spin it until shutdown."""
    rclpy.init(args=sys.argv if argv is None else argv)
    node = None
    try:
        try:
            node = make_node()
        except CONFIG_ERRORS as e:
            print(f"{name}: {e}".splitlines()[0], file=sys.stderr)
            return 2
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            stop = getattr(node, "stop", None)
            if callable(stop):
                stop()
            node.destroy_node()
        if rclpy.ok():
            rclpy.try_shutdown()
    return 0
