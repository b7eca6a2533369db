"""Which frames the fusion takes: the checks that keep one bad or hostile input from spoiling the
fused map of the others. Pure: the node and `atr fuse` both go through them (`Fuser.add_frame`).

- **Namespaces.** Only UAVs whose namespace matches `uav_namespaces` are fused (rcl's
  wildcards: ``*`` one name token, ``**`` any number), so a detection topic that appears in
  another namespace is never subscribed (`namespace_allowed`).
- **Rate.** Each UAV may send `max_frame_rate` frames per second of the fusion's clock (a token
  bucket holding one second's worth); frames beyond it are refused (`rate_limited`).
- **Size.** A frame with more than `max_points_per_message` candidates is refused
  (`too_many_points`): a flood must not fill the track table in one message.
- **Classes.** A candidate whose class_id is not an index of the targets list refuses its frame
  (`unknown_class`): the detector and the fusion disagree on the classes, or the sender lies.
- **Stamps.** A frame stamped more than `stamp_tolerance` seconds ahead of the fusion's clock
  (`future_stamp`), or ahead of its UAV's newest accepted stamp (its first frame: the swarm's
  newest) by more than `stamp_tolerance` plus the clock time passed since (`stamp_jump`), is
  refused; refused frames never move the fusion's time, so one message from 2038 cannot age
  every track out of the map. Frames far in the past need no check here: they cannot move the
  fusion's time, a UAV's frames older than the ones it already had fused are dropped, and
  targets seen only then are pruned at once by `max_age`.

The fusion's clock is the receiver's clock at arrival (the node's ROS time: the system clock, or
/clock under use_sim_time; offline the log time of the message); without one (None) the rate and
the clock check are skipped and stamps are checked against each other only.

Each refusal raises `Refused` (a ValueError) with a short reason the caller counts; the fuser
counts them as well (`counters['refused.REASON']`, and per UAV).
"""
from __future__ import annotations

from atr_ros.core.params import name_matches


class Refused(ValueError):
    """A frame the fusion does not take; `reason` is a short counter name."""

    def __init__(self, reason: str, text: str):
        super().__init__(text)
        self.reason = reason


def namespace_allowed(namespace: str, patterns) -> bool:
    """Whether a UAV namespace ('/uav1'; '' or '/' is the root) matches one of `patterns` (rcl's
    wildcards: '*' one token, '**' any number; fnmatch patterns inside a token)."""
    ns = namespace or "/"
    return any(name_matches(p, ns) for p in patterns)


class TokenBucket:
    """At most `rate` events per second on average, bursts of up to one second's worth."""

    def __init__(self):
        self.tokens: float | None = None
        self.last_ns: int | None = None

    def take(self, now_ns: int, rate: float) -> bool:
        capacity = max(1.0, rate)
        if self.tokens is None:
            self.tokens = capacity
        elif self.last_ns is not None and now_ns > self.last_ns:
            self.tokens = min(capacity, self.tokens + (now_ns - self.last_ns) * 1e-9 * rate)
        self.last_ns = now_ns if self.last_ns is None else max(self.last_ns, now_ns)
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


def check_frame(params, n_classes: int, source: str, stamp_ns: int, dets, clock_ns: int | None,
                bucket: TokenBucket, own_ref: tuple[int, int | None] | None,
                swarm_ref: tuple[int, int | None] | None) -> None:
    """Raise `Refused` when the frame breaks a rule above. `own_ref` / `swarm_ref`: (stamp,
    clock at arrival) of the UAV's and of the swarm's newest accepted frame (None: none yet)."""
    if clock_ns is not None and not bucket.take(clock_ns, params.max_frame_rate):
        raise Refused("rate_limited", f"{source}: more than {params.max_frame_rate:g} frames per second "
                                      "(max_frame_rate)")
    if len(dets) > params.max_points_per_message:
        raise Refused("too_many_points", f"{source}: {len(dets)} candidates in one frame, more than "
                                         f"max_points_per_message ({params.max_points_per_message})")
    if n_classes and len(dets):
        cls = dets["class_id"].astype(int)
        bad = cls[(cls < 0) | (cls >= n_classes)]
        if len(bad):
            raise Refused("unknown_class", f"{source}: class_id {int(bad[0])} is not in the targets list "
                                           f"({n_classes} classes, ids 0-{n_classes - 1})")
    tol = int(params.stamp_tolerance * 1e9)
    if clock_ns is not None and stamp_ns > clock_ns + tol:
        raise Refused("future_stamp", f"{source}: frame stamped {(stamp_ns - clock_ns) / 1e9:.3f} s ahead of "
                                      f"the fusion's clock (stamp_tolerance {params.stamp_tolerance:g} s)")
    ref, whose = (own_ref, "its UAV's newest frame") if own_ref is not None else (swarm_ref, "the swarm's newest frame")
    if ref is not None:
        ref_stamp, ref_clock = ref
        passed = max(0, clock_ns - ref_clock) if clock_ns is not None and ref_clock is not None else 0
        if stamp_ns > ref_stamp + tol + passed:
            raise Refused("stamp_jump", f"{source}: frame stamped {(stamp_ns - ref_stamp) / 1e9:.3f} s after "
                                        f"{whose}, {passed / 1e9:.3f} s of clock later (stamp_tolerance "
                                        f"{params.stamp_tolerance:g} s)")
