"""Message classes and full message definitions, as rosbag2 (Jazzy) stores them in MCAP schemas.

rosbag2's `LocalMessageDefinitionSource` builds a schema's text (encoding ``ros2msg``) from the
installed ``share/<pkg>/msg/<Type>.msg`` files: the root definition, then, for every dependency
not yet written (depth first, each type's dependencies in sorted order), a newline, a line of
80 '=' characters, ``MSG: pkg/Type`` and that type's text. Dependency names are the field types
as written in the .msg text, relative names qualified with the package (``Pose`` inside
geometry_msgs becomes ``geometry_msgs/Pose``).

We do the same with the installed .msg files, so our schemas match rosbag2's byte for byte.
Where a package ships no .msg file (some wheels do not), the type's text is generated from its
rclpy class (`SLOT_TYPES`, `get_fields_and_field_types()`, the metaclass constants) instead.
"""
from __future__ import annotations

import functools
import importlib
import json
import os
import re
import sys
from pathlib import Path

DELIMITER = "=" * 80

# .msg primitive type names (rosbag2's PRIMITIVE_TYPES).
MSG_PRIMITIVES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring",
})

# rosbag2's MSG_FIELD_TYPE_REGEX: the type token at the start of a non-comment line.
_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_ROS_NAME = r"[a-zA-Z][a-zA-Z0-9_]*"
_TYPE_NAME = re.compile(rf"^({_ROS_NAME})/(?:({_ROS_NAME})/)?({_ROS_NAME})$")

# IDL basic type -> .msg type (rosidl maps msg byte->octet, float32->float, ...).
_IDL_TO_MSG = {
    "boolean": "bool", "octet": "byte", "char": "char", "float": "float32", "double": "float64",
    "int8": "int8", "uint8": "uint8", "int16": "int16", "uint16": "uint16", "int32": "int32",
    "uint32": "uint32", "int64": "int64", "uint64": "uint64",
}


def split_type_name(type_name: str) -> tuple[str, str, str]:
    """('pkg', 'msg', 'Type') from 'pkg/msg/Type' or 'pkg/Type'; ValueError otherwise."""
    m = _TYPE_NAME.match(type_name or "")
    if not m:
        raise ValueError(f"'{type_name}' is not a ROS type name like 'sensor_msgs/msg/Image'")
    return m.group(1), m.group(2) or "msg", m.group(3)


def normalize_type_name(type_name: str) -> str:
    """The full 'pkg/msg/Type' form of a type name."""
    return "/".join(split_type_name(type_name))


def type_name_of(msg_or_class) -> str:
    """'pkg/msg/Type' of an rclpy message instance or class."""
    cls = msg_or_class if isinstance(msg_or_class, type) else type(msg_or_class)
    parts = cls.__module__.split(".")
    if len(parts) < 2 or not hasattr(cls, "get_fields_and_field_types"):
        raise ValueError(f"{cls!r} is not a generated ROS message class")
    return f"{parts[0]}/{parts[1]}/{cls.__name__}"


@functools.lru_cache(maxsize=None)
def message_class(type_name: str) -> type:
    """The rclpy message class for a type name; LookupError when it cannot be imported."""
    pkg, ns, name = split_type_name(type_name)
    try:
        module = importlib.import_module(f"{pkg}.{ns}")
        cls = getattr(module, name)
    except (ImportError, AttributeError):
        raise LookupError(f"message type '{type_name}' is not installed "
                          f"(no Python class {pkg}.{ns}.{name})") from None
    if not hasattr(cls, "get_fields_and_field_types"):
        raise LookupError(f"{pkg}.{ns}.{name} is not a ROS message class")
    return cls


def _share_dirs(pkg: str) -> list[Path]:
    """Where a package's share/<pkg> folder may be: the ament prefixes, this interpreter's
    prefix, and the prefix the package's Python module was installed under."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes += [sys.prefix]
    try:
        spec = importlib.util.find_spec(pkg)
    except (ImportError, ValueError):
        spec = None
    if spec is not None and spec.origin:
        # <prefix>/lib/pythonX.Y/site-packages/<pkg>/__init__.py -> <prefix>
        here = Path(spec.origin).resolve().parent
        prefixes += [str(p) for p in list(here.parents)[:5]]
    seen, out = set(), []
    for prefix in prefixes:
        d = Path(prefix) / "share" / pkg
        if d not in seen and d.is_dir():
            seen.add(d)
            out.append(d)
    return out


def _interface_file(type_name: str, suffix: str) -> Path | None:
    pkg, ns, name = split_type_name(type_name)
    for share in _share_dirs(pkg):
        f = share / ns / f"{name}{suffix}"
        if f.is_file():
            return f
    return None


def msg_dependencies(text: str, package: str) -> set[str]:
    """Non-primitive field types of a .msg text, qualified with `package` where relative
    (rosbag2's parse_msg_dependencies)."""
    deps = set()
    for m in _MSG_FIELD_TYPE.finditer(text):
        t = m.group(1)
        if t in MSG_PRIMITIVES:
            continue
        deps.add(t if "/" in t else f"{package}/{t}")
    return deps


# --- generation from the rclpy class ----------------------------------------------------------

def _msg_type_of(slot) -> str:
    """The .msg spelling of one rosidl_parser type (from a class's SLOT_TYPES)."""
    from rosidl_parser import definition as d

    if isinstance(slot, d.Array):
        return f"{_msg_type_of(slot.value_type)}[{slot.size}]"
    if isinstance(slot, d.BoundedSequence):
        return f"{_msg_type_of(slot.value_type)}[<={slot.maximum_size}]"
    if isinstance(slot, d.UnboundedSequence):
        return f"{_msg_type_of(slot.value_type)}[]"
    if isinstance(slot, d.BoundedString):
        return f"string<={slot.maximum_size}"
    if isinstance(slot, d.UnboundedString):
        return "string"
    if isinstance(slot, d.BoundedWString):
        return f"wstring<={slot.maximum_size}"
    if isinstance(slot, d.UnboundedWString):
        return "wstring"
    if isinstance(slot, d.NamespacedType):
        pkg, ns = slot.namespaces[0], slot.namespaces[1] if len(slot.namespaces) > 1 else "msg"
        return f"{pkg}/{slot.name}" if ns == "msg" else f"{pkg}/{ns}/{slot.name}"
    if isinstance(slot, d.BasicType):
        if slot.typename not in _IDL_TO_MSG:
            raise ValueError(f"IDL type '{slot.typename}' has no .msg equivalent")
        return _IDL_TO_MSG[slot.typename]
    raise ValueError(f"unsupported field type {slot!r}")


def _constant_line(name: str, value) -> str:
    # The Python class keeps constant values but not their declared types; infer the narrowest
    # honest .msg type (only used where the package ships no .msg file).
    if isinstance(value, bool):
        return f"bool {name}={'true' if value else 'false'}"
    if isinstance(value, bytes):
        return f"byte {name}={value[0] if value else 0}"
    if isinstance(value, int):
        t = "int32" if -2**31 <= value < 2**31 else ("int64" if value < 0 else "uint64")
        return f"{t} {name}={value}"
    if isinstance(value, float):
        return f"float64 {name}={value!r}"
    if isinstance(value, str):
        return f"string {name}={value}"
    raise ValueError(f"constant {name}={value!r} has no .msg type")


def generated_msg_text(type_name: str) -> str:
    """A .msg text for `type_name` generated from its rclpy class (constants, then fields)."""
    cls = message_class(type_name)
    lines = []
    meta = type(cls)
    constants = getattr(meta, f"_{meta.__name__}__constants", {}) or {}
    for name, value in constants.items():
        lines.append(_constant_line(name, value))
    names = list(cls.get_fields_and_field_types())
    slots = list(getattr(cls, "SLOT_TYPES", ()))
    if len(slots) != len(names):
        raise ValueError(f"{type_name}: SLOT_TYPES and fields disagree")
    # rosidl adds a placeholder field to empty messages; .msg files leave them empty.
    if names == ["structure_needs_at_least_one_member"]:
        names, slots = [], []
    for name, slot in zip(names, slots):
        lines.append(f"{_msg_type_of(slot)} {name}")
    return "\n".join(lines) + "\n"


# --- full definitions -------------------------------------------------------------------------

@functools.lru_cache(maxsize=None)
def msg_text(type_name: str) -> tuple[str, str]:
    """(text, source) of one type's .msg definition: the installed file if there is one, else
    generated from the class. LookupError when neither exists."""
    f = _interface_file(type_name, ".msg")
    if f is not None:
        return f.read_text(encoding="utf-8"), str(f)
    return generated_msg_text(type_name), "generated"


def full_definition(type_name: str) -> str:
    """The ``ros2msg`` schema text of `type_name` with all its dependencies, in rosbag2's layout."""
    root = normalize_type_name(type_name)
    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise ValueError(f"message definition of {root} nests too deeply")
        text, _ = msg_text(name)
        out = text
        for dep in sorted(msg_dependencies(text, split_type_name(name)[0])):
            if dep not in seen:
                seen.add(dep)
                out += "\n" + DELIMITER + "\n" + f"MSG: {dep}\n" + append(dep, depth - 1)
        return out

    return append(root, 50)


@functools.lru_cache(maxsize=None)
def message_definition(type_name: str) -> tuple[str, str]:
    """(schema encoding, schema text) for an MCAP schema of `type_name`: ('ros2msg', text)."""
    return "ros2msg", full_definition(type_name)


@functools.lru_cache(maxsize=None)
def type_hash(type_name: str) -> str:
    """The RIHS01 type hash rosidl generated for `type_name` ('' when it is not installed)."""
    f = _interface_file(type_name, ".json")
    if f is None:
        return ""
    try:
        data = json.loads(f.read_text(encoding="utf-8"))
        want = normalize_type_name(type_name)
        for entry in data.get("type_hashes", []):
            if entry.get("type_name") == want:
                return str(entry.get("hash_string", ""))
    except (OSError, ValueError, AttributeError):
        pass
    return ""
