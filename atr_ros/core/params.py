"""Parameter tables: each node's parameters declared once, with no ROS import.

A `ParamSpec` gives a parameter its name, type (from the default), default, range or choices,
description and whether it may change at run time. One table per node (the detector's in
`atr_ros.core.detector_params`, the fusion's in `atr_ros.core.fusion.params`) serves every
entry point: the node declares it with ParameterDescriptors (`atr_ros.nodes.params`), the offline
tools read the same ROS params file against it, and the core's config objects (`params_class`)
take their defaults and limits from it, so a value one entry point refuses, every other refuses
with the same words.

Dots group names (``evidence.p_detect``; a nested mapping in a params file); the Python
attribute replaces the dot with an underscore (``params.evidence_p_detect``).
"""
from __future__ import annotations

import math
import os
from fnmatch import fnmatchcase
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, make_dataclass, replace
from typing import Any

import yaml

#: parameters every rclpy node has (or takes from a params file) that are not the node's own
STANDARD_PARAMETERS = frozenset({"use_sim_time", "start_type_description_service"})

_TYPE_NAMES = {bool: "bool", int: "integer", float: "double", str: "string", list: "array"}


@dataclass(frozen=True)
class ParamSpec:
    """One parameter. The default fixes the type: a float default makes a double parameter (an
    integer value is taken as that float, as `ros2 param set ... a 1` users expect), a list of
    floats a double array (`length` gives the allowed lengths), a list of strings (or an empty
    list) a string array. `range` is inclusive (lo, hi); `choices` lists the allowed strings;
    `check` adds a rule of its own (returns the reason a value is bad, or None). `read_only`
    parameters are set once, at start; `node_only` ones mean nothing offline (subscriptions,
    DDS QoS, staleness)."""

    name: str
    default: Any
    description: str
    range: tuple[float, float] | None = None
    choices: tuple[str, ...] | None = None
    length: tuple[int, ...] | None = None
    read_only: bool = False
    node_only: bool = False
    check: Callable[[Any], str | None] | None = field(default=None, compare=False)

    @property
    def kind(self) -> type:
        return list if isinstance(self.default, (list, tuple)) else type(self.default)

    @property
    def numeric_array(self) -> bool:
        """A list parameter of numbers (else of strings)."""
        d = self.default
        return self.kind is list and bool(d) and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in d)

    @property
    def attr(self) -> str:
        return self.name.replace(".", "_")

    def describe(self) -> str:
        text = self.description
        if self.choices:
            text += f" (one of: {', '.join(self.choices)})"
        return text

    def coerce(self, value: Any) -> Any:
        """The value as this parameter's type (int -> float for doubles, tuple -> list);
        ValueError with the reason, naming the parameter, when it is not acceptable."""
        kind = self.kind
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if isinstance(value, tuple):
            value = list(value)
        ok_type = (isinstance(value, bool) if kind is bool else
                   isinstance(value, int) and not isinstance(value, bool) if kind is int else
                   isinstance(value, float) if kind is float else
                   isinstance(value, str) if kind is str else
                   isinstance(value, list))
        if not ok_type:
            raise ValueError(f"{self.name} expects a {_TYPE_NAMES.get(kind, kind.__name__)}, got "
                             f"{_TYPE_NAMES.get(type(value), type(value).__name__)} {value!r}")
        if kind is float and math.isnan(value):
            raise ValueError(f"{self.name} must be a number, got NaN")
        if kind is float and not math.isfinite(value):
            raise ValueError(f"{self.name} must be a finite number, got {value!r}")
        if self.range is not None and kind in (int, float):
            lo, hi = self.range
            if not lo <= value <= hi:
                raise ValueError(f"{self.name} must be in [{lo:g}, {hi:g}], got {value!r}")
        if self.choices and value not in self.choices:
            raise ValueError(f"{self.name} must be one of {', '.join(self.choices)}, got {value!r}")
        if kind is list:
            if self.length and len(value) not in self.length:
                raise ValueError(f"{self.name} must have {' or '.join(map(str, self.length))} elements, "
                                 f"got {len(value)}")
            if self.numeric_array:
                if not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                           for x in value):
                    raise ValueError(f"{self.name} must hold finite numbers, got {list(value)!r}")
                value = [float(x) for x in value]
            elif not all(isinstance(x, str) for x in value):
                raise ValueError(f"{self.name} must be a list of strings, got {list(value)!r}")
        if self.check is not None:
            reason = self.check(value)
            if reason:
                raise ValueError(reason)
        return value

    def validate(self, value: Any) -> str | None:
        """None when `value` is acceptable, else the reason (naming the parameter)."""
        try:
            self.coerce(value)
        except ValueError as e:
            return str(e)
        return None


def markdown_table(specs: Iterable[ParamSpec]) -> str:
    """A parameter table as markdown (name, default, range or choices, run time, description):
    the docs print the node's own table, never a copy (test/test_docs_tables.py)."""
    rows = ["| parameter | default | range | run time | meaning |", "|---|---|---|---|---|"]
    for s in specs:
        d = s.default
        default = "`\"\"`" if d == "" else ("[" + ", ".join(f"{v:g}" for v in d) + "]" if s.numeric_array else
                                           ("[]" if isinstance(d, (list, tuple)) else
                                            str(d).lower() if isinstance(d, bool) else f"{d:g}" if isinstance(d, float)
                                            else str(d)))
        rng = (f"[{s.range[0]:g}, {s.range[1]:g}]" if s.range else ", ".join(s.choices) if s.choices else
               f"{' or '.join(map(str, s.length))} numbers" if s.length else type(d).__name__ if not
               isinstance(d, (list, tuple)) else "list")
        rows.append(f"| `{s.name}` | {default} | {rng} | {'no' if s.read_only else 'yes'} | {s.description} |")
    return "\n".join(rows)


def python_value(v):
    """A parameter value as plain Python (arrays and tuples as lists)."""
    if hasattr(v, "tolist"):
        return v.tolist()
    if isinstance(v, tuple):
        return list(v)
    return v


def resolve_values(specs: Iterable[ParamSpec], given: dict[str, Any], where: str) -> dict[str, Any]:
    """Defaults overridden by `given`, each coerced by its spec; ValueError('<where>: reason').
    Names without a spec are refused too (a typo must not pass silently); rclpy's own
    parameters and `qos_overrides.*` are left out."""
    specs = {s.name: s for s in specs}
    given = {k: v for k, v in given.items() if k not in STANDARD_PARAMETERS and not k.startswith("qos_overrides.")}
    unknown = sorted(set(given) - set(specs))
    if unknown:
        raise ValueError(f"{where}: unknown parameter(s) {', '.join(unknown)}")
    values = {n: python_value(s.default) for n, s in specs.items()}
    for name, value in given.items():
        try:
            values[name] = specs[name].coerce(python_value(value))
        except ValueError as e:
            raise ValueError(f"{where}: {e}") from None
    return values


def existing_file(value: str) -> str | None:
    """A `check` for file parameters: '' (use the default) or a readable file."""
    if value and not os.path.isfile(value):
        return f"file not found: {value}"
    return None


class ParamsBase:
    """Methods of the config classes `params_class` makes from a table."""

    SPECS: dict[str, ParamSpec] = {}

    def _validate_table(self) -> None:
        for spec in self.SPECS.values():
            v = spec.coerce(python_value(getattr(self, spec.attr)))
            object.__setattr__(self, spec.attr, tuple(v) if isinstance(v, list) else v)

    @classmethod
    def from_ros(cls, values: dict[str, Any], **extra):
        """From {ROS name: value} (the others keep their defaults); unknown names are refused."""
        unknown = sorted(set(values) - set(cls.SPECS))
        if unknown:
            raise ValueError(f"unknown parameter(s): {', '.join(unknown)}")
        return cls(**{cls.SPECS[k].attr: v for k, v in values.items()}, **extra)

    def to_ros(self) -> dict[str, Any]:
        """{ROS name: value} of every table parameter."""
        return {s.name: python_value(getattr(self, s.attr)) for s in self.SPECS.values()}

    def with_ros(self, values: dict[str, Any]):
        """A copy with some parameters changed (ROS names), validated as a whole."""
        unknown = sorted(set(values) - set(self.SPECS))
        if unknown:
            raise ValueError(f"unknown parameter(s): {', '.join(unknown)}")
        return replace(self, **{self.SPECS[k].attr: v for k, v in values.items()})


def params_class(name: str, specs: Iterable[ParamSpec], doc: str, module: str, extra_fields=(),
                 namespace=None) -> type:
    """A frozen dataclass with one field per spec (attribute = `spec.attr`, default = the spec's,
    lists as tuples), validated against the table on construction; `extra_fields` are more
    (name, type, dataclasses.field) entries; `namespace` adds methods. A `__post_init__` in the
    namespace runs after the table's checks (cross-field invariants)."""
    specs = list(specs)
    table = {s.name: s for s in specs}
    cols = []
    for s in specs:
        d = s.default
        default = field(default=tuple(d)) if isinstance(d, (list, tuple)) else field(default=d)
        cols.append((s.attr, s.kind if s.kind is not list else tuple, default))
    cols.extend(extra_fields)
    ns = dict(namespace or {})
    own_post_init = ns.pop("__post_init__", None)

    def __post_init__(self):
        self._validate_table()
        if own_post_init is not None:
            own_post_init(self)

    ns["__post_init__"] = __post_init__
    ns["SPECS"] = table
    ns["__doc__"] = doc
    return make_dataclass(name, cols, bases=(ParamsBase,), frozen=True, namespace=ns, module=module)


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


def name_matches(pattern: str, name: str) -> bool:
    """Whether a ROS name ('/uav1/detector') matches a pattern with rcl's wildcards ('/**',
    '/uav*/detector': '**' any number of tokens, '*' one token)."""
    return _node_key_matches([t for t in pattern.split("/") if t], [t for t in name.split("/") if t])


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
        if not isinstance(section, dict):
            # parameters written at the top level would apply to no node at all
            raise ValueError(f"{path}: '{key}' is not a node section (a params file is "
                             f"'NODE_NAME:' or '/**:' holding 'ros__parameters:' and the parameters under it)")
        if not _node_key_matches([t for t in key.split("/") if t], full):
            continue
        if not isinstance(section.get("ros__parameters"), dict):
            raise ValueError(f"{path}: section '{key}' must hold a 'ros__parameters' mapping")
        values.update(_flatten(section["ros__parameters"]))
    return values


def no_section_applies(path: str, node: str) -> str:
    """The words for a params file of which no section applies to `node` (load_params_file gave
    nothing): the node and `atr detect` warn with them, `atr suite` refuses a variant."""
    return f"{path}: no section of this params file applies to {node}"
