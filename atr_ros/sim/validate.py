"""Typed access to a parsed YAML document that names the file and key of every problem.

Every scenario error reads ``FILE: key.path problem``, e.g.
``swarm.yaml: uavs[0].camera.hfov_deg must be in (0, 170), got 200``; unknown keys are
refused too, so a misspelt option cannot be silently ignored.
"""
from __future__ import annotations

import math
from typing import Any, Iterator, Sequence

REQUIRED = object()


class ScenarioError(ValueError):
    """A scenario file breaks the schema; the message names the file, the key and the problem."""


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v))


def _interval(lo, hi, lo_open, hi_open) -> str:
    a = "(" if lo_open else "["
    b = ")" if hi_open else "]"
    return f"{a}{'-inf' if lo is None else _fmt(lo)}, {'inf' if hi is None else _fmt(hi)}{b}"


def _fmt(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


class Node:
    """A mapping at `path` inside `source`; getters validate and record which keys were read."""

    def __init__(self, data: Any, path: str, source: str):
        self.source = source
        self.path = path
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise self.error(f"must be a mapping, got {type(data).__name__}", path)
        self.data = data
        self.used: set[str] = set()

    # --- errors -----------------------------------------------------------------------------
    def key_path(self, key: str | None) -> str:
        if key is None:
            return self.path or "document"
        return f"{self.path}.{key}" if self.path else key

    def error(self, problem: str, path: str | None = None) -> ScenarioError:
        where = path if path is not None else self.path
        return ScenarioError(f"{self.source}: {where or 'document'} {problem}")

    def key_error(self, key: str, problem: str) -> ScenarioError:
        return self.error(problem, self.key_path(key))

    # --- presence ------------------------------------------------------------------------------
    def has(self, key: str) -> bool:
        return key in self.data and self.data[key] is not None

    def raw(self, key: str, default=REQUIRED):
        self.used.add(key)
        if not self.has(key):
            if default is REQUIRED:
                raise self.key_error(key, "is required")
            return default
        return self.data[key]

    def absent(self, key: str, default) -> bool:
        """True (after checking `default` may be used) when `key` is missing or null."""
        self.used.add(key)
        if self.has(key):
            return False
        if default is REQUIRED:
            raise self.key_error(key, "is required")
        return True

    def finish(self) -> None:
        """Refuse keys that no getter read (typos, options that do not exist)."""
        unknown = [k for k in self.data if k not in self.used]
        if unknown:
            known = ", ".join(sorted(self.used)) or "none"
            raise self.key_error(str(unknown[0]), f"is not a known key (known here: {known})")

    # --- scalars ---------------------------------------------------------------------------------
    def number(self, key: str, default=REQUIRED, lo=None, hi=None, lo_open=False, hi_open=False,
               integer: bool = False):
        if self.absent(key, default):
            return default
        v = self.data[key]
        return check_number(v, self.key_path(key), self.source, lo, hi, lo_open, hi_open, integer)

    def boolean(self, key: str, default=REQUIRED) -> bool:
        if self.absent(key, default):
            return default
        v = self.data[key]
        if not isinstance(v, bool):
            raise self.key_error(key, f"must be true or false, got {v!r}")
        return v

    def string(self, key: str, default=REQUIRED, choices: Sequence[str] | None = None) -> str:
        if self.absent(key, default):
            return default
        v = self.data[key]
        if not isinstance(v, str) or not v:
            raise self.key_error(key, f"must be a non-empty string, got {v!r}")
        if choices is not None and v not in choices:
            raise self.key_error(key, f"must be one of {', '.join(choices)}, got {v!r}")
        return v

    def vector(self, key: str, n: int, default=REQUIRED, lo=None, hi=None, lo_open=False,
               hi_open=False) -> tuple[float, ...]:
        if self.absent(key, default):
            return default
        v = self.data[key]
        p = self.key_path(key)
        if not isinstance(v, (list, tuple)) or len(v) != n:
            raise self.error(f"must be a list of {n} numbers, got {v!r}", p)
        return tuple(check_number(x, f"{p}[{i}]", self.source, lo, hi, lo_open, hi_open)
                     for i, x in enumerate(v))

    def span(self, key: str, default=REQUIRED, lo=None, hi=None, lo_open=False, hi_open=False,
             integer: bool = False) -> tuple[float, float]:
        """A number or a [min, max] range (random draws pick uniformly inside it)."""
        if self.absent(key, default):
            return default if isinstance(default, tuple) else (default, default)
        v = self.data[key]
        p = self.key_path(key)
        if isinstance(v, (list, tuple)):
            if len(v) != 2:
                raise self.error(f"must be a number or a [min, max] pair, got {v!r}", p)
            a = check_number(v[0], f"{p}[0]", self.source, lo, hi, lo_open, hi_open, integer)
            b = check_number(v[1], f"{p}[1]", self.source, lo, hi, lo_open, hi_open, integer)
            if b < a:
                raise self.error(f"must have min <= max, got {v!r}", p)
            return (a, b)
        x = check_number(v, p, self.source, lo, hi, lo_open, hi_open, integer)
        return (x, x)

    # --- nesting ---------------------------------------------------------------------------------
    def child(self, key: str, required: bool = False) -> "Node":
        v = self.raw(key, REQUIRED if required else None)
        return Node(v, self.key_path(key), self.source)

    def items(self, key: str, required: bool = False, min_len: int = 0) -> Iterator["Node"]:
        v = self.raw(key, REQUIRED if required else None)
        if v is None:
            v = []
        p = self.key_path(key)
        if not isinstance(v, list):
            raise self.error(f"must be a list, got {type(v).__name__}", p)
        if len(v) < min_len:
            raise self.error(f"must have at least {min_len} entr{'y' if min_len == 1 else 'ies'}", p)
        for i, item in enumerate(v):
            yield Node(item, f"{p}[{i}]", self.source)


def check_number(v, path: str, source: str, lo=None, hi=None, lo_open=False, hi_open=False,
                 integer: bool = False):
    kind = "an integer" if integer else "a number"
    if not _is_number(v) or (integer and float(v) != int(v)):
        raise ScenarioError(f"{source}: {path} must be {kind}, got {v!r}")
    x = int(v) if integer else float(v)
    bad = (lo is not None and (x < lo or (lo_open and x == lo))) or \
          (hi is not None and (x > hi or (hi_open and x == hi)))
    if bad:
        raise ScenarioError(f"{source}: {path} must be in {_interval(lo, hi, lo_open, hi_open)}, got {_fmt(x)}")
    return x
