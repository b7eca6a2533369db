"""Node parameters from the core's tables (`atr_ros.core.params.ParamSpec`): declared on a node
with ParameterDescriptors (so `ros2 param describe` shows them), bad run-time values refused in a
set-parameters callback (with the spec's reason), and ROS params files read offline
(`load_params_file`), so a value the node would refuse is refused offline with the same words.
"""
from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import ParameterUninitializedException
from rclpy.parameter import Parameter

from atr_ros.core.params import ParamSpec, python_value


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


def declare(node, specs: Iterable[ParamSpec]) -> dict[str, Any]:
    """Declare every spec on `node` (params-file and -p overrides apply) and return the values."""
    specs = list(specs)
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
        node.add_on_set_parameters_callback(self._validate)
        node.add_post_set_parameters_callback(self._apply)

    def add(self, specs: Iterable[ParamSpec]) -> None:
        for s in specs:
            self.specs[s.name] = s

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
