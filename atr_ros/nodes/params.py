"""Node parameters from the core's tables (`atr_ros.core.params.ParamSpec`): declared on a node
with ParameterDescriptors (so `ros2 param describe` shows them), bad run-time values refused in a
set-parameters callback (with the spec's reason), and ROS params files read offline
(`load_params_file`), so a value the node would refuse is refused offline with the same words.

An integer given for a double parameter (`-p a:=1`, a params file's `a: 1`, `ros2 param set ...
a 1`) is taken as that double, as the core's `ParamSpec.coerce` does offline. A name given to
the node that it never declared (a misspelt key in a params file) is refused at start
(`undeclared_overrides`), as `atr detect` refuses it offline.
"""
from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import ParameterUninitializedException
from rclpy.parameter import Parameter

from atr_ros.core.params import ParamSpec, load_params_file, python_value


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """The ParameterDescriptor of a spec: description, read-only, range, constraints."""
    d = ParameterDescriptor(description=spec.describe(), read_only=spec.read_only)
    if spec.range is not None:
        lo, hi = spec.range
        if spec.kind is int:
            d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
        else:
            d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
    if spec.choices:
        d.additional_constraints = "one of: " + ", ".join(spec.choices)
    elif spec.length:
        d.additional_constraints = "array of " + " or ".join(str(n) for n in spec.length) + " numbers"
    return d


def as_declared_type(spec: ParamSpec, param: Parameter) -> Parameter:
    """`param` with an integer (or integer array) value turned into the double (array) that a
    double (array) spec declares; any other parameter unchanged."""
    if spec.kind is float and param.type_ == Parameter.Type.INTEGER:
        return Parameter(param.name, Parameter.Type.DOUBLE, float(param.value))
    if spec.numeric_array and param.type_ == Parameter.Type.INTEGER_ARRAY:
        return Parameter(param.name, Parameter.Type.DOUBLE_ARRAY, [float(x) for x in param.value])
    return param


def declare(node, specs: Iterable[ParamSpec]) -> dict[str, Any]:
    """Declare every spec on `node` (params-file and -p overrides apply, integers for doubles
    taken as doubles) and return the values."""
    specs = list(specs)
    overrides = getattr(node, "_parameter_overrides", None)     # rclpy keeps no public list of them
    if isinstance(overrides, dict):
        for s in specs:
            if s.name in overrides:
                overrides[s.name] = as_declared_type(s, overrides[s.name])
    params = node.declare_parameters("", [(s.name, _ros_default(s), descriptor(s)) for s in specs])
    return {s.name: python_value(s.default if p.value is None else p.value) for s, p in zip(specs, params)}


def _ros_default(spec: ParamSpec):
    if spec.numeric_array:
        return [float(x) for x in spec.default]
    if spec.kind is list and not spec.default:
        return Parameter.Type.STRING_ARRAY      # an empty list says nothing of its type to rclpy
    return python_value(spec.default)


class ParameterGuard:
    """Validates every parameter change against its spec before rclpy applies it (a bad value
    is refused with the reason, nothing of the request is applied), then hands the accepted
    changes to `on_change(dict)`. `cross_check(dict of all values after the change)` may refuse
    combinations (returns the reason or None). Register it before declaring, so the params
    file's values are validated too."""

    def __init__(self, node, specs: Iterable[ParamSpec],
                 on_change: Callable[[dict[str, Any]], None] | None = None,
                 cross_check: Callable[[dict[str, Any]], str | None] | None = None):
        self.node = node
        self.specs = {s.name: s for s in specs}
        self.on_change = on_change
        self.cross_check = cross_check
        self.active = False            # on_change only after the node finished declaring
        node.add_pre_set_parameters_callback(self._as_declared_types)
        node.add_on_set_parameters_callback(self._validate)
        node.add_post_set_parameters_callback(self._apply)

    def add(self, specs: Iterable[ParamSpec]) -> None:
        for s in specs:
            self.specs[s.name] = s

    def _as_declared_types(self, params: list[Parameter]) -> list[Parameter]:
        """Run-time requests (`ros2 param set ... a 1`): integers for doubles become doubles."""
        return [as_declared_type(self.specs[p.name], p) if p.name in self.specs else p for p in params]

    def _validate(self, params: list[Parameter]) -> SetParametersResult:
        changes = {}
        for p in params:
            spec = self.specs.get(p.name)
            if spec is None:
                continue
            value = python_value(spec.default if p.value is None else p.value)   # None: a typed parameter not set
            reason = spec.validate(value)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
            changes[p.name] = value
        if self.cross_check is not None and changes and self.active:
            current = {n: self._current(n) for n in self.specs if self.node.has_parameter(n)}
            reason = self.cross_check({**current, **changes})
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _current(self, name: str):
        """A declared parameter's value; a typed parameter never set has its spec's default."""
        try:
            return python_value(self.node.get_parameter(name).value)
        except ParameterUninitializedException:
            return python_value(self.specs[name].default)

    def _apply(self, params: list[Parameter]) -> None:
        if not self.active or self.on_change is None:
            return
        changes = {p.name: python_value(p.value) for p in params if p.name in self.specs}
        if changes:
            self.on_change(changes)


# --- start-up checks of what the node was given ---------------------------------------------

def parameters_help(specs: Iterable[ParamSpec], extra: Iterable[tuple[str, str]] = ()) -> str:
    """One line per parameter (name, type, default, range or choices, run time or not) and the
    `extra` (name, text) pairs: the parameter part of a node's --help."""
    lines = []
    for s in specs:
        kind = {bool: "bool", int: "int", float: "double", str: "string"}.get(s.kind, "array")
        limits = f" in [{s.range[0]:g}, {s.range[1]:g}]" if s.range else ""
        limits += f" one of {', '.join(s.choices)}" if s.choices else ""
        when = "fixed at start" if s.read_only else "run time"
        lines.append(f"  {s.name} ({kind}, default {s.default!r}{limits}; {when})\n      {s.description}")
    lines += [f"  {name}\n      {text}" for name, text in extra]
    return "\n".join(lines)


def undeclared_overrides(node, ignored: Callable[[str], bool] = lambda name: False) -> list[str]:
    """Names the node was given (params files, -p) but never declared, minus `ignored` ones: a
    misspelt key that rclpy would drop silently."""
    overrides = getattr(node, "_parameter_overrides", {})       # rclpy keeps no public list of them
    return sorted(n for n in overrides if not node.has_parameter(n) and not ignored(n))


def override_source(name: str, params_files: Iterable[str], node_name: str, namespace: str) -> str:
    """Where a parameter override came from: the first params file whose sections for the node
    set it, else the command line (-p)."""
    for path in params_files:
        try:
            if name in load_params_file(path, node_name, namespace):
                return path
        except ValueError:
            continue
    return f"-p {name}:=..."


def check_params_file(path: str) -> str | None:
    """None when `path` is a readable, non-empty ROS params file, else the reason (naming it)."""
    import yaml
    try:
        load_params_file(path, "node")      # missing, a directory, not YAML, not a params file
    except ValueError as e:
        return str(e)
    with open(path) as f:
        if yaml.safe_load(f) is None:
            return f"{path}: the params file is empty (a params file maps node names to 'ros__parameters')"
    return None
