"""The one way our executables start and stop a node (`detector`, `fusion`).

Start-up: `--help` prints the usage and the node's parameters without starting ROS. What the
node is given is checked before it runs, and a wrong configuration exits with status 2 and one
line naming the file or option and the problem, never a traceback: a params file that is
missing, a directory, not YAML, empty, or that rcl cannot parse; a name the node never declares
(a misspelt key); a value out of range or of the wrong type; rcl refusing to start (e.g.
ROS_SECURITY_ENABLE without a usable keystore).

Shutdown: SIGINT and SIGTERM are ours (rclpy installs no handler), so the node is stopped in
order: spinning ends, the node's `stop()` lets a frame in progress finish for a moment or
abandons it (its results are never published), the node is destroyed, the context shut down,
and the process exits 0 with nothing on stderr.
"""
from __future__ import annotations

import os
import signal
import sys
import threading
from dataclasses import dataclass, field
from typing import Callable

#: start-up errors that mean "the configuration is wrong" (exit 2), not a bug
CONFIG_EXIT = 2


@dataclass
class RosArgs:
    """What the command line gives a node: params files and `-p` names, in order, and the
    arguments before `--ros-args` (ours)."""

    own: list[str] = field(default_factory=list)
    params_files: list[str] = field(default_factory=list)
    params: list[str] = field(default_factory=list)


def parse_ros_args(argv: list[str]) -> RosArgs:
    """Split argv (without the program name) into our own arguments and the ROS arguments that
    name parameters (`--params-file F`, `-p`/`--param NAME:=VALUE`); rcl reads the rest."""
    out = RosArgs()
    in_ros = False
    it = iter(argv)
    for tok in it:
        if tok == "--ros-args":
            in_ros = True
        elif tok == "--" and in_ros:
            in_ros = False
        elif not in_ros:
            out.own.append(tok)
        elif tok == "--params-file":
            out.params_files.append(next(it, ""))
        elif tok in ("-p", "--param"):
            value = next(it, "")
            out.params.append(value.split(":=", 1)[0].split(":")[-1])
    return out


def _first_line(e: BaseException) -> str:
    text = " ".join(str(e).split(", at /")[0].split()) or type(e).__name__
    return text


def run_node(name: str, make_node: Callable[[], object], argv: list[str] | None = None,
             help_text: Callable[[], str] | None = None) -> int:
    """Start `make_node()` with argv (default sys.argv; argv[0] is the program), spin it until
    SIGINT/SIGTERM or an external shutdown, and stop it cleanly. Returns the exit status."""
    argv = list(sys.argv if argv is None else argv)
    args = parse_ros_args(argv[1:])
    if any(a in ("-h", "--help") for a in args.own):
        print(f"usage: {name} [--ros-args [-r __ns:=/uav1] [--params-file FILE] [-p NAME:=VALUE] ...]\n")
        if help_text is not None:
            print(help_text())
        return 0
    if args.own:
        print(f"{name}: unexpected argument '{args.own[0]}' (node options go after --ros-args; "
              f"see {name} --help)", file=sys.stderr)
        return CONFIG_EXIT
    from atr_ros.nodes.params import check_params_file
    for path in args.params_files:
        reason = check_params_file(path) if path else "--params-file needs a file name"
        if reason:
            print(f"{name}: {reason}", file=sys.stderr)
            return CONFIG_EXIT
    if os.environ.get("ROS_SECURITY_ENABLE", "").lower() == "true" and not os.environ.get("ROS_SECURITY_KEYSTORE") \
            and os.environ.get("ROS_SECURITY_STRATEGY", "Permissive") != "Enforce":
        print(f"{name}: warning: ROS_SECURITY_ENABLE is true but ROS_SECURITY_KEYSTORE is not set: "
              "running without security (ROS_SECURITY_STRATEGY=Permissive)", file=sys.stderr)

    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from rclpy.impl.implementation_singleton import rclpy_implementation

    config_errors = (ValueError, rclpy.exceptions.InvalidParameterValueException,
                     rclpy.exceptions.InvalidParameterTypeException)
    rcl_error = rclpy_implementation.RCLError
    try:
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    except rcl_error as e:
        print(f"{name}: cannot start ROS: {_first_line(e)}", file=sys.stderr)
        return CONFIG_EXIT
    stop = threading.Event()       # only set by the handlers and read with is_set(): never waited on
    old_handlers = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    node = None
    abandoned = False
    try:
        try:
            node = make_node()
            problem = startup_problem(node, args)
        except config_errors as e:
            problem = _first_line(e)
        except rcl_error as e:
            problem = f"cannot start ROS: {_first_line(e)}"
        if problem:
            print(f"{name}: {problem}", file=sys.stderr)
            return CONFIG_EXIT
        started = getattr(node, "started", None)
        if callable(started):
            started()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        try:
            while not stop.is_set() and rclpy.ok():
                executor.spin_once(timeout_sec=0.1)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        finally:
            executor.remove_node(node)
            executor.shutdown(timeout_sec=0.0)
    finally:
        if node is not None:
            node_stop = getattr(node, "stop", None)
            if callable(node_stop):
                abandoned = node_stop() is False
            node.destroy_node()
        rclpy.try_shutdown()
        for s, h in old_handlers.items():
            signal.signal(s, h)
    if abandoned:
        # a worker thread still inside a frame (numpy, scipy's C++ FFT) would be torn down by the
        # interpreter's shutdown, which aborts the process ("exception not rethrown"): the frame
        # is abandoned anyway, so leave now with the status a clean stop has
        print(f"{name}: stopped during a frame, which is abandoned", file=sys.stderr)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)
    return 0


def startup_problem(node, args: RosArgs) -> str | None:
    """The one-line reason a constructed node must not run, or None: a name the node was given
    but never declared (its `ignored_parameter(name)` may excuse some, e.g. thresholds of a
    class the targets file does not have, which it warns about). A params file with no section
    for this node gets a warning."""
    from atr_ros.core.params import load_params_file, no_section_applies
    from atr_ros.nodes.params import override_source, undeclared_overrides
    ignored = getattr(node, "ignored_parameter", None) or (lambda n: False)
    unknown = undeclared_overrides(node, ignored)
    if unknown:
        src = override_source(unknown[0], args.params_files, node.get_name(), node.get_namespace())
        more = f" (and {', '.join(unknown[1:])})" if len(unknown) > 1 else ""
        return f"{src}: unknown parameter {unknown[0]}{more} of {node.get_fully_qualified_name()}"
    for path in args.params_files:
        if not load_params_file(path, node.get_name(), node.get_namespace()):
            node.get_logger().warning(no_section_applies(path, node.get_fully_qualified_name()))
    return None
