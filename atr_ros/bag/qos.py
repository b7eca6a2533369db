"""QoS profiles in rosbag2's YAML form, and the QoS choices of play and record.

rosbag2 (Jazzy, metadata version 9) stores each channel's `offered_qos_profiles` as a YAML list
of profiles with policy names as strings (``history: keep_last``, ``reliability: reliable``) and
durations as ``{sec, nsec}``; older bags (version <= 8) use the rmw enum integers, and Foxy-era
bags spell "infinite" in several vendor-specific ways. We write the v9 form and read all of them.
"""
from __future__ import annotations

from pathlib import Path
from typing import Iterable, Sequence

import yaml
from rclpy.duration import Duration
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                       ReliabilityPolicy)

from atr_ros.interfaces.qos import reliable_qos

#: rmw's RMW_DURATION_INFINITE in nanoseconds ({sec: 9223372036, nsec: 854775807}).
INFINITE_NS = 2**63 - 1
# "Infinity" as rmw implementations reported it before RMW_DURATION_INFINITE (Foxy bags):
# cyclonedds (all ns), fastrtps {0x7FFFFFFF, 0xFFFFFFFF}, connext {0x7FFFFFFF, 0x7FFFFFFF}.
_FOXY_INFINITES = {(0x7FFFFFFF, 0xFFFFFFFF), (0x7FFFFFFF, 0x7FFFFFFF)}

_FIELDS = ("history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
           "liveliness_lease_duration", "avoid_ros_namespace_conventions")
_POLICIES = {"history": HistoryPolicy, "reliability": ReliabilityPolicy,
             "durability": DurabilityPolicy, "liveliness": LivelinessPolicy}
_DURATIONS = ("deadline", "lifespan", "liveliness_lease_duration")


def default_qos() -> QoSProfile:
    """What `BagWriter.write` records when no QoS is given: reliable, volatile, keep_last 10."""
    return reliable_qos(10)


# --- dict / YAML form ---------------------------------------------------------------------------

def _duration_to_dict(d: Duration) -> dict:
    ns = int(d.nanoseconds)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def qos_to_dict(profile: QoSProfile) -> dict:
    """One profile as rosbag2's v9 YAML mapping, keys in rosbag2's order."""
    return {
        "history": HistoryPolicy(profile.history).short_key,
        "depth": int(profile.depth),
        "reliability": ReliabilityPolicy(profile.reliability).short_key,
        "durability": DurabilityPolicy(profile.durability).short_key,
        "deadline": _duration_to_dict(profile.deadline),
        "lifespan": _duration_to_dict(profile.lifespan),
        "liveliness": LivelinessPolicy(profile.liveliness).short_key,
        "liveliness_lease_duration": _duration_to_dict(profile.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(profile.avoid_ros_namespace_conventions),
    }


def _policy(kind: str, value, where: str):
    enum = _POLICIES[kind]
    try:
        if isinstance(value, bool):
            raise ValueError
        if isinstance(value, int):
            return enum(value)
        return enum.get_from_short_key(str(value).strip().lower())
    except (ValueError, KeyError):
        keys = ", ".join(enum.short_keys())
        raise ValueError(f"{where}{kind} '{value}' is not one of {keys}") from None


def _duration(value, kind: str, where: str) -> Duration:
    if isinstance(value, dict):
        try:
            sec, nsec = int(value.get("sec", 0)), int(value.get("nsec", 0))
        except (TypeError, ValueError):
            raise ValueError(f"{where}{kind} must be {{sec: int, nsec: int}}, got {value!r}") from None
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        sec, nsec = 0, int(round(float(value) * 1e9))  # seconds, as a convenience
        sec, nsec = divmod(nsec, 1_000_000_000)
    else:
        raise ValueError(f"{where}{kind} must be {{sec: int, nsec: int}}, got {value!r}")
    if sec < 0 or nsec < 0:
        raise ValueError(f"{where}{kind} is negative")
    if (sec, nsec) in _FOXY_INFINITES:
        return Duration(nanoseconds=INFINITE_NS)
    ns = sec * 1_000_000_000 + nsec
    return Duration(nanoseconds=min(ns, INFINITE_NS))


def qos_from_dict(d: dict, where: str = "") -> QoSProfile:
    """A QoSProfile from one rosbag2 profile mapping (v9 strings or v8 integers; missing keys
    take rclpy's defaults). ValueError names the bad key."""
    if not isinstance(d, dict):
        raise ValueError(f"{where}a QoS profile must be a mapping, got {type(d).__name__}")
    unknown = set(d) - set(_FIELDS)
    if unknown:
        raise ValueError(f"{where}unknown QoS key(s): {', '.join(sorted(map(str, unknown)))}")
    kw = {}
    for kind in _POLICIES:
        if kind in d:
            kw[kind] = _policy(kind, d[kind], where)
    kw.setdefault("history", HistoryPolicy.KEEP_LAST)
    if "depth" in d:
        try:
            depth = int(d["depth"])
        except (TypeError, ValueError):
            raise ValueError(f"{where}depth '{d['depth']}' is not an integer") from None
        if depth < 0:
            raise ValueError(f"{where}depth must be >= 0")
        kw["depth"] = depth
    else:
        kw["depth"] = 10
    for kind in _DURATIONS:
        if kind in d:
            kw[kind] = _duration(d[kind], kind, where)
    if "avoid_ros_namespace_conventions" in d:
        kw["avoid_ros_namespace_conventions"] = bool(d["avoid_ros_namespace_conventions"])
    return QoSProfile(**kw)


def dump_qos_profiles(profiles: Iterable[QoSProfile]) -> str:
    """The channel-metadata string: a YAML list of profiles as rosbag2 writes it ('' for none)."""
    items = [qos_to_dict(p) for p in profiles]
    if not items:
        return ""
    return yaml.safe_dump(items, sort_keys=False, default_flow_style=False).rstrip("\n")


def parse_qos_profiles(text: str | list | None, where: str = "") -> list[QoSProfile]:
    """Profiles from a channel's `offered_qos_profiles` (a YAML string or an already-parsed list)."""
    if text is None or (isinstance(text, str) and not text.strip()):
        return []
    if isinstance(text, str):
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as e:
            raise ValueError(f"{where}offered_qos_profiles is not valid YAML: "
                             f"{str(e).splitlines()[0]}") from None
    else:
        data = text
    if data is None:
        return []
    if not isinstance(data, list):
        raise ValueError(f"{where}offered_qos_profiles must be a YAML list of profiles")
    return [qos_from_dict(item, where) for item in data]


def as_qos_profiles(value, where: str = "") -> list[QoSProfile]:
    """Accept None (the default profile), a QoSProfile, a list of them, or a rosbag2 YAML string."""
    if value is None:
        return [default_qos()]
    if isinstance(value, QoSProfile):
        return [value]
    if isinstance(value, str):
        return parse_qos_profiles(value, where)
    if isinstance(value, (list, tuple)):
        return [v if isinstance(v, QoSProfile) else qos_from_dict(v, where) for v in value]
    raise ValueError(f"{where}cannot use {type(value).__name__} as QoS profiles")


def load_qos_overrides(path: str | Path) -> dict[str, QoSProfile]:
    """rosbag2's `--qos-profile-overrides-path` file: a mapping topic -> profile."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise ValueError(f"{p}: cannot read QoS overrides: {e.strerror or e}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ValueError(f"{p}: invalid YAML: {str(e).splitlines()[0]}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ValueError(f"{p}: QoS overrides must be a mapping of topic -> profile")
    out = {}
    for topic, prof in data.items():
        if not isinstance(topic, str) or not topic.startswith("/"):
            raise ValueError(f"{p}: QoS override key {topic!r} is not an absolute topic name")
        out[topic] = qos_from_dict(prof, f"{p}: {topic}: ")
    return out


# --- choosing profiles --------------------------------------------------------------------------

def _compat_key(p: QoSProfile):
    return (int(p.reliability), int(p.durability), int(p.deadline.nanoseconds),
            int(p.liveliness), int(p.liveliness_lease_duration.nanoseconds))


def offer_for_playback(recorded: Sequence[QoSProfile], default_depth: int = 10) -> QoSProfile:
    """The profile `atr play` publishes a topic with, from the profiles its publishers offered
    (rosbag2's adapt_offer_to_recorded_offers): the recorded one when all agree on the policies
    that decide compatibility, else the default. History is not sent over discovery, so a
    recorded 'unknown'/depth-0 history becomes keep_last `default_depth`."""
    if not recorded:
        return default_qos()
    first = recorded[0]
    if any(_compat_key(p) != _compat_key(first) for p in recorded[1:]):
        return default_qos()
    known_history = first.history in (HistoryPolicy.KEEP_ALL,) or \
        (first.history == HistoryPolicy.KEEP_LAST and first.depth > 0)
    return QoSProfile(
        history=first.history if known_history else HistoryPolicy.KEEP_LAST,
        depth=first.depth if known_history else default_depth,
        reliability=_known(first.reliability, ReliabilityPolicy, ReliabilityPolicy.RELIABLE),
        durability=_known(first.durability, DurabilityPolicy, DurabilityPolicy.VOLATILE),
        deadline=first.deadline, lifespan=first.lifespan,
        liveliness=_known(first.liveliness, LivelinessPolicy, LivelinessPolicy.SYSTEM_DEFAULT),
        liveliness_lease_duration=first.liveliness_lease_duration,
        avoid_ros_namespace_conventions=first.avoid_ros_namespace_conventions)


def _known(value, enum, fallback):
    return fallback if value == enum.UNKNOWN else value


def request_for_recording(offered: Sequence[QoSProfile], depth: int = 100) -> QoSProfile:
    """The subscription profile `atr record` uses (rosbag2's adapt_request_to_offers): reliable
    only when every publisher is reliable, transient_local only when every one is; deadline and
    liveliness left unspecified so any publisher matches."""
    n = len(offered)
    reliable = n > 0 and all(p.reliability == ReliabilityPolicy.RELIABLE for p in offered)
    latched = n > 0 and all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable or n == 0 else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def describe(p: QoSProfile) -> str:
    """A short human-readable form: 'reliable, volatile, keep_last 10'."""
    hist = HistoryPolicy(p.history).short_key
    if p.history == HistoryPolicy.KEEP_LAST:
        hist += f" {p.depth}"
    return (f"{ReliabilityPolicy(p.reliability).short_key}, "
            f"{DurabilityPolicy(p.durability).short_key}, {hist}")
