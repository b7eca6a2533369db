"""Node parameters: one table of specs gives every parameter its type, default, description and
range; the same specs declare the parameters on a node (with ParameterDescriptors, so `ros2 param
describe` shows them), refuse bad run-time values in a set-parameters callback (with the reason),
and validate a params file read offline (`atr detect --params FILE`), so a value the node would
refuse is refused offline with the same words.
"""
from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from fnmatch import fnmatchcase
from typing import Any

import yaml
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.parameter import Parameter

_TYPE_NAMES = {bool: "bool", int: "integer", float: "double", str: "string", list: "array"}


@dataclass(frozen=True)
class ParamSpec:
    """One parameter. `default` fixes the type (a float default makes a double parameter);
    `range` is inclusive (lo, hi); `choices` lists the allowed strings; `length` the allowed
    array length(s); `check` adds a rule of its own (returns the reason a value is bad, or None).
    `read_only` parameters are set once, at start."""

    name: str
    default: Any
    description: str
    range: tuple[float, float] | None = None
    choices: tuple[str, ...] | None = None
    length: tuple[int, ...] | None = None
    read_only: bool = False
    check: Callable[[Any], str | None] | None = None

    @property
    def kind(self) -> type:
        return list if isinstance(self.default, (list, tuple)) else type(self.default)

    def describe(self) -> str:
        text = self.description
        if self.choices:
            text += f" (one of: {', '.join(self.choices)})"
        return text

    def descriptor(self) -> ParameterDescriptor:
        d = ParameterDescriptor(description=self.describe(), read_only=self.read_only)
        if self.range is not None:
            lo, hi = self.range
            if self.kind is int:
                d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
            else:
                d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
        if self.choices:
            d.additional_constraints = "one of: " + ", ".join(self.choices)
        elif self.length:
            d.additional_constraints = "array of " + " or ".join(str(n) for n in self.length) + " numbers"
        return d

    def validate(self, value: Any) -> str | None:
        """None when `value` is acceptable, else the reason (naming the parameter)."""
        kind = self.kind
        ok_type = (isinstance(value, bool) if kind is bool else
                   isinstance(value, int) and not isinstance(value, bool) if kind is int else
                   isinstance(value, float) if kind is float else
                   isinstance(value, str) if kind is str else
                   isinstance(value, (list, tuple)))
        if not ok_type:
            return (f"{self.name} expects a {_TYPE_NAMES.get(kind, kind.__name__)}, got "
                    f"{_TYPE_NAMES.get(type(value), type(value).__name__)} {value!r}")
        if kind is float and math.isnan(value):
            return f"{self.name} must be a number, got NaN"
        if self.range is not None and kind in (int, float):
            lo, hi = self.range
            if not lo <= value <= hi:
                return f"{self.name} must be in [{lo:g}, {hi:g}], got {value!r}"
        if self.choices and value not in self.choices:
            return f"{self.name} must be one of {', '.join(self.choices)}, got {value!r}"
        if kind is list:
            if self.length and len(value) not in self.length:
                return f"{self.name} must have {' or '.join(map(str, self.length))} elements, got {len(value)}"
            if not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                       for x in value):
                return f"{self.name} must hold finite numbers, got {list(value)!r}"
        if self.check is not None:
            return self.check(value)
        return None


def declare(node, specs: Iterable[ParamSpec]) -> dict[str, Any]:
    """Declare every spec on `node` (params-file and -p overrides apply) and return the values."""
    specs = list(specs)
    params = node.declare_parameters("", [(s.name, _ros_default(s), s.descriptor()) for s in specs])
    return {s.name: _python_value(p.value) for s, p in zip(specs, params)}


def _ros_default(spec: ParamSpec):
    if spec.kind is list:
        return [float(x) for x in spec.default]
    return spec.default


def _python_value(v):
    if hasattr(v, "tolist"):
        return v.tolist()
    if isinstance(v, tuple):
        return list(v)
    return v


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
            value = _python_value(p.value)
            reason = spec.validate(value)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
            changes[p.name] = value
        if self.cross_check is not None and changes and self.active:
            current = {n: _python_value(self.node.get_parameter(n).value)
                       for n in self.specs if self.node.has_parameter(n)}
            reason = self.cross_check({**current, **changes})
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _apply(self, params: list[Parameter]) -> None:
        if not self.active or self.on_change is None:
            return
        changes = {p.name: _python_value(p.value) for p in params if p.name in self.specs}
        if changes:
            self.on_change(changes)


# --- params files read offline ---------------------------------------------------------------

def _flatten(d: dict, prefix: str = "") -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, name + "."))
        else:
            out[name] = v
    return out


def _node_key_matches(pattern: list[str], name: list[str]) -> bool:
    """rcl's node-key wildcards: '**' matches any number of name tokens, '*' exactly one (and
    fnmatch-style patterns inside a token)."""
    if not pattern:
        return not name
    head, rest = pattern[0], pattern[1:]
    if head == "**":
        return any(_node_key_matches(rest, name[i:]) for i in range(len(name) + 1))
    return bool(name) and fnmatchcase(name[0], head) and _node_key_matches(rest, name[1:])


def load_params_file(path: str, node_name: str, namespace: str = "/") -> dict[str, Any]:
    """The parameters a node `namespace/node_name` gets from a ROS 2 params file
    (``/**: ros__parameters: ...`` or ``node_name:`` / ``/ns/node_name:`` sections; nested
    mappings flatten with dots, as rcl does). Later matching sections override earlier ones.
    Raises ValueError naming the file and the problem."""
    try:
        with open(path) as f:
            doc = yaml.safe_load(f)
    except FileNotFoundError:
        raise ValueError(f"{path}: params file not found") from None
    except IsADirectoryError:
        raise ValueError(f"{path}: is a directory, not a params file") from None
    except yaml.YAMLError as e:
        raise ValueError(f"{path}: not valid YAML: {e}".replace("\n", " ")) from None
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: cannot read params file: {e}") from None
    if doc is None:
        return {}
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: a params file is a mapping of node names to 'ros__parameters'")
    full = [t for t in namespace.split("/") if t] + [node_name]
    values: dict[str, Any] = {}
    for key, section in doc.items():
        if not isinstance(key, str):
            raise ValueError(f"{path}: node key {key!r} is not a string")
        if not _node_key_matches([t for t in key.split("/") if t], full):
            continue
        if not isinstance(section, dict) or not isinstance(section.get("ros__parameters"), dict):
            raise ValueError(f"{path}: section '{key}' must hold a 'ros__parameters' mapping")
        values.update(_flatten(section["ros__parameters"]))
    return values


#: parameters every rclpy node has (or takes from a params file) that are not the node's own
STANDARD_PARAMETERS = frozenset({"use_sim_time", "start_type_description_service"})


def resolve_values(specs: Iterable[ParamSpec], given: dict[str, Any], where: str) -> dict[str, Any]:
    """Defaults overridden by `given`, each validated by its spec; ValueError('<where>: reason').
    Names without a spec are refused too (a typo must not pass silently)."""
    specs = {s.name: s for s in specs}
    given = {k: v for k, v in given.items() if k not in STANDARD_PARAMETERS and not k.startswith("qos_overrides.")}
    unknown = sorted(set(given) - set(specs))
    if unknown:
        raise ValueError(f"{where}: unknown parameter(s) {', '.join(unknown)}")
    values = {n: _python_value(s.default) for n, s in specs.items()}
    for name, value in given.items():
        value = _python_value(value)
        reason = specs[name].validate(value)
        if reason:
            raise ValueError(f"{where}: {reason}")
        values[name] = value
    return values


def existing_file(value: str) -> str | None:
    """A `check` for file parameters: '' (use the default) or a readable file."""
    if value and not os.path.isfile(value):
        return f"file not found: {value}"
    return None
