"""Deterministic CDR bytes from rclpy's serializer.

`rclpy.serialization.serialize_message` (Fast CDR) leaves the alignment gaps between fields
uninitialised, so the same message serializes to different bytes from run to run (and leaks
stray heap bytes into bags). `zero_padding` walks the XCDR1 layout of a message class (plain
CDR as ROS 2 Jazzy sends it: alignment to the primitive's size, at most 8, counted from the end
of the 4-byte encapsulation header) and zeroes exactly those gaps. If the walk does not end
where the data ends (a layout it does not know), the bytes are returned unchanged.

`pad_to_4` adds the trailing zero padding DDS puts on the wire (Fast DDS sends the serialized
payload 4-byte aligned, so that is what a subscriber, and rosbag2 record, receives).
"""
from __future__ import annotations

import functools
import struct

_SIZES = {"boolean": 1, "octet": 1, "char": 1, "int8": 1, "uint8": 1, "int16": 2, "uint16": 2,
          "int32": 4, "uint32": 4, "float": 4, "int64": 8, "uint64": 8, "double": 8}
_HEADER = 4
_U32 = struct.Struct("<I")


class _Unsupported(Exception):
    pass


def pad_to_4(data: bytes) -> bytes:
    """`data` with zero bytes appended up to a multiple of 4."""
    return data + b"\0" * (-len(data) % 4)


@functools.lru_cache(maxsize=None)
def _plan(cls) -> tuple:
    """A message class's layout as a tuple of ops (see _walk)."""
    from rosidl_parser import definition as d

    ops = []
    for slot in cls.SLOT_TYPES:
        ops.append(_op(slot, d))
    return tuple(ops)


def _element(slot, d):
    """('prim', size) | ('str',) | ('msg', plan) for a non-container type."""
    if isinstance(slot, d.BasicType):
        if slot.typename not in _SIZES:
            raise _Unsupported(slot.typename)
        return ("prim", _SIZES[slot.typename])
    if isinstance(slot, d.AbstractString):     # string, bounded string (not wstring)
        return ("str",)
    if isinstance(slot, d.NamespacedType):
        import importlib
        module = importlib.import_module(".".join(slot.namespaces))
        return ("msg", _plan(getattr(module, slot.name)))
    raise _Unsupported(type(slot).__name__)


def _op(slot, d):
    if isinstance(slot, d.Array):
        return ("array", _element(slot.value_type, d), int(slot.size))
    if isinstance(slot, d.AbstractSequence):
        return ("seq", _element(slot.value_type, d))
    return ("one", _element(slot, d))


def _walk(buf: bytearray, plan: tuple, pos: int, max_align: int) -> int:
    n = len(buf)

    def align(pos: int, a: int) -> int:
        a = min(a, max_align)
        new = _HEADER + -(-(pos - _HEADER) // a) * a
        if new > pos:
            buf[pos:new] = bytes(new - pos)
        return new

    def u32(pos: int) -> int:
        if pos + 4 > n:
            raise _Unsupported("short data")
        return _U32.unpack_from(buf, pos)[0]

    def element(el, pos: int, count: int) -> int:
        kind = el[0]
        if kind == "prim":
            if count == 0:
                return pos
            pos = align(pos, el[1]) + el[1] * count
        elif kind == "str":
            for _ in range(count):
                pos = align(pos, 4)
                pos += 4 + u32(pos)
        else:
            for _ in range(count):
                pos = _walk(buf, el[1], pos, max_align)
        if pos > n:
            raise _Unsupported("ran past the data")
        return pos

    for op in plan:
        if op[0] == "one":
            pos = element(op[1], pos, 1)
        elif op[0] == "array":
            pos = element(op[1], pos, op[2])
        else:
            pos = align(pos, 4)
            count = u32(pos)
            pos = element(op[1], pos + 4, count)
    return pos


def zero_padding(data: bytes, cls) -> bytes:
    """`data` (CDR of an instance of `cls`) with its alignment gaps set to zero."""
    if len(data) < _HEADER or data[0] != 0 or data[1] not in (0, 1):
        return data   # only plain CDR (XCDR1, big or little endian flag 0/1) is walked
    if data[1] == 0:
        return data   # big-endian: lengths would need another struct; rclpy writes LE
    buf = bytearray(data)
    try:
        end = _walk(buf, _plan(cls), _HEADER, 8)
    except (_Unsupported, ImportError, AttributeError, struct.error):
        return data
    if end != len(buf):
        return data
    return bytes(buf)
