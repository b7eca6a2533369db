"""What every fusion method shares: the frame queue (reorder window, duplicates, late frames),
input validation, counters, pruning and the fused output.

A *frame* is one detection message of one source (UAV): its stamp, its candidates
(DETECTION_DTYPE) and, when the fusion knows the camera and pose of that stamp, its FrameView.
Frames are held for `reorder_window` seconds of stamp time and handed to the method in stamp
order, so messages that cross on a radio link are fused as if they had arrived in order. A frame
that comes later than that (a slow detector, a radio retry) is still fused, at once and out of
order, and counted as `late`; only a frame older than one its own UAV already had fused is
dropped (`dropped_late`): each UAV's own frames are always fused in stamp order. Before all
that a frame passes the admission checks (`admission`: rate, size, class ids, stamps); a
refused one raises `Refused` and changes nothing but the counters.
"""
from __future__ import annotations

import heapq
import math
from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from atr_ros.core.footprint import FrameView
from atr_ros.core.records import DETECTION_DTYPE, FUSED_DTYPE

from .admission import Refused, TokenBucket, check_frame
from .params import FusionParams

#: How many processed stamps per source are remembered to recognise re-sent frames.
_RECENT_STAMPS = 256
#: Frames held at most; beyond it the oldest are fused at once (bounded memory under a flood).
_MAX_PENDING = 4096


@dataclass(frozen=True)
class ClassInfo:
    """What the fusion needs of a target class: its name, its size and its yaw symmetry."""

    name: str
    size: float = 2.0          # longer side of the footprint, metres
    symmetry: float = 0.0      # yaw period in radians (0: any yaw), as TargetModel.symmetry

    @classmethod
    def from_model(cls, model) -> "ClassInfo":
        """From an `atr_ros.core.models.TargetModel`."""
        return cls(model.name, float(model.longer_side), float(model.symmetry))


def class_infos(models) -> list[ClassInfo]:
    return [ClassInfo.from_model(m) for m in models]


@dataclass
class Frame:
    source: str
    stamp_ns: int
    detections: np.ndarray           # DETECTION_DTYPE, finite scores
    view: FrameView | None
    seq: int                         # arrival order, breaks ties between equal stamps


@dataclass
class SourceStats:
    """Per-source counters (what the node reports per UAV in /diagnostics)."""

    frames: int = 0                  # frames fused
    detections: int = 0              # candidates fused
    no_view: int = 0                 # frames without a field of view (no negative evidence)
    no_world: int = 0                # candidates without world x, y
    invalid: int = 0                 # candidates with NaN/inf scores, dropped
    late: int = 0                    # frames past the reorder window, fused out of order
    dropped_late: int = 0            # frames older than one of the same source already fused
    duplicates: int = 0              # frames with a stamp already seen from this source, ignored
    refused: dict = field(default_factory=dict)    # reason -> frames refused by the admission checks
    last_stamp_ns: int | None = None
    newest: tuple | None = None      # (stamp, clock at arrival) of the newest accepted frame
    recent: deque = field(default_factory=lambda: deque(maxlen=_RECENT_STAMPS), repr=False)
    bucket: TokenBucket = field(default_factory=TokenBucket, repr=False)


def as_detections(detections) -> np.ndarray:
    """`detections` as a DETECTION_DTYPE array (fields matched by name); ValueError otherwise."""
    a = np.asarray(detections)
    if a.dtype == DETECTION_DTYPE:
        return a.reshape(-1)
    if a.dtype.names is None:
        raise ValueError(f"detections must be a structured array with DETECTION_DTYPE fields, got {a.dtype}")
    missing = [n for n in DETECTION_DTYPE.names if n not in a.dtype.names]
    if missing:
        raise ValueError(f"detections lack field(s) {', '.join(missing)}")
    out = np.zeros(a.size, DETECTION_DTYPE)
    for n in DETECTION_DTYPE.names:
        out[n] = a[n].reshape(-1)
    return out


def circular_mean(sum_cos: float, sum_sin: float, period: float) -> float:
    """Mean yaw (radians) from accumulated cos/sin of yaw * 2 pi / period (period 0: any yaw -> 0)."""
    if period <= 0 or (sum_cos == 0 and sum_sin == 0):
        return 0.0
    return math.atan2(sum_sin, sum_cos) * period / (2 * math.pi)


def yaw_phase(azimuth: float, period: float) -> tuple[float, float]:
    if period <= 0 or not math.isfinite(azimuth):
        return 0.0, 0.0
    ph = azimuth * 2 * math.pi / period
    return math.cos(ph), math.sin(ph)


def capped(items: list, owner, weakness, max_total: int, max_per_owner: int) -> list[tuple[object, str]]:
    """(item, why) of the items to prune so that no owner keeps more than `max_per_owner` and
    all together at most `max_total`: each owner over its budget loses its weakest
    (`weakness`: a sort key, smallest first; why 'pruned_budget'); then, while over the total,
    the owner holding the most loses its weakest ('pruned_cap'). One source's flood so prunes
    only its own targets."""
    if len(items) <= min(max_total, max_per_owner):
        return []
    by_owner: dict = {}
    for it in items:
        by_owner.setdefault(owner(it), []).append(it)
    out = []
    for own in by_owner.values():
        if len(own) > max_per_owner:
            own.sort(key=weakness)
            n = len(own) - max_per_owner
            out += [(it, "pruned_budget") for it in own[:n]]
            del own[:n]
    excess = sum(len(v) for v in by_owner.values()) - max_total
    if excess > 0:
        for own in by_owner.values():
            own.sort(key=weakness, reverse=True)      # weakest last, so popped first
        while excess > 0:
            out.append((max(by_owner.values(), key=len).pop(), "pruned_cap"))
            excess -= 1
    return out


class Fuser(ABC):
    """The fusion API every method implements (see `make_fuser`).

    add_frame(source, stamp_ns, detections, view) queues one frame; fused(now_ns) fuses every
    queued frame older than the reorder window and returns the targets as FUSED_DTYPE records;
    flush() fuses everything queued (end of a bag, or a quiet input).
    """

    method = "base"

    def __init__(self, params: FusionParams | None = None, classes: list[ClassInfo] | None = None):
        self.params = params if params is not None else FusionParams()
        self.classes = list(classes or [])
        self.sources: dict[str, SourceStats] = {}
        self.counters = {"frames": 0, "late": 0, "dropped_late": 0, "duplicates": 0, "invalid": 0, "no_world": 0,
                         "no_view": 0, "created": 0, "dropped": 0, "merged": 0, "absorbed": 0,
                         "pruned_age": 0, "pruned_cap": 0, "pruned_budget": 0, "refused": 0}
        self._pending: list[tuple[int, int, Frame]] = []
        self._pending_keys: set[tuple[str, int]] = set()
        self._seq = 0
        self._next_id = 1
        self._released_ns: int | None = None   # frames stamped at or before this were fused
        self._newest_ns: int | None = None     # newest stamp queued
        self._time_ns: int | None = None       # the fused state's time (newest fused stamp / now)
        self._swarm_newest: tuple | None = None  # (stamp, clock) of the newest accepted frame of any source

    # -- public API ---------------------------------------------------------------------------

    def set_params(self, params: FusionParams) -> None:
        """New parameter values (the method stays); the next frames use them."""
        if params.method != self.params.method:
            raise ValueError(f"method cannot change at run time ({self.params.method} -> {params.method})")
        self.params = params

    def class_info(self, class_id: int) -> ClassInfo:
        if 0 <= class_id < len(self.classes):
            return self.classes[class_id]
        return ClassInfo(f"class{class_id}")

    @property
    def time_ns(self) -> int | None:
        return self._time_ns

    @property
    def pending(self) -> int:
        return len(self._pending)

    def add_frame(self, source: str, stamp_ns: int, detections, view: FrameView | None = None,
                  clock_ns: int | None = None) -> str:
        """Queue one frame. Returns 'queued'; 'duplicate' (same source and stamp as a frame already
        seen: ignored); 'late' (past the reorder window: fused now, out of stamp order); or
        'dropped' (older than a frame of the same source already fused). `clock_ns` is the
        fusion's clock at the frame's arrival (None: unknown), for the admission checks; a frame
        they refuse raises `Refused` (counted). Candidates with non-finite scores are dropped
        and counted; ValueError for a wrong array layout."""
        if not isinstance(source, str) or not source:
            raise ValueError(f"source must be a non-empty string, got {source!r}")
        stamp_ns = int(stamp_ns)
        dets = as_detections(detections)
        st = self.sources.setdefault(source, SourceStats())
        try:
            check_frame(self.params, len(self.classes), source, stamp_ns, dets, clock_ns, st.bucket,
                        st.newest, self._swarm_newest)
        except Refused as e:
            st.refused[e.reason] = st.refused.get(e.reason, 0) + 1
            self.counters["refused"] += 1
            key = f"refused.{e.reason}"
            self.counters[key] = self.counters.get(key, 0) + 1
            raise
        key = (source, stamp_ns)
        if key in self._pending_keys or stamp_ns in st.recent:
            st.duplicates += 1
            self.counters["duplicates"] += 1
            return "duplicate"
        late = self._released_ns is not None and stamp_ns <= self._released_ns
        if late and st.last_stamp_ns is not None and stamp_ns <= st.last_stamp_ns:
            st.dropped_late += 1
            self.counters["dropped_late"] += 1
            return "dropped"
        if st.newest is None or stamp_ns >= st.newest[0]:
            st.newest = (stamp_ns, clock_ns)
        if self._swarm_newest is None or stamp_ns >= self._swarm_newest[0]:
            self._swarm_newest = (stamp_ns, clock_ns)
        ok = np.isfinite(dets["score"]) & np.isfinite(dets["z1"]) & np.isfinite(dets["z2"])
        if not ok.all():
            bad = int((~ok).sum())
            st.invalid += bad
            self.counters["invalid"] += bad
            dets = dets[ok]
        self._seq += 1
        frame = Frame(source, stamp_ns, dets, view, self._seq)
        if late:
            st.late += 1
            self.counters["late"] += 1
            self._fuse(frame)
            return "late"
        heapq.heappush(self._pending, (stamp_ns, self._seq, frame))
        self._pending_keys.add(key)
        self._newest_ns = stamp_ns if self._newest_ns is None else max(self._newest_ns, stamp_ns)
        self._release(self._newest_ns - self._window_ns())
        while len(self._pending) > _MAX_PENDING:
            self._release(self._pending[0][0])
        return "queued"

    def flush(self) -> None:
        """Fuse every queued frame now."""
        if self._pending:
            self._release(max(f[0] for f in self._pending))

    def fused(self, now_ns: int | None = None) -> np.ndarray:
        """The fused targets at stamp time `now_ns` (default: the newest stamp received): frames
        older than now - reorder_window are fused first, targets older than max_age pruned."""
        if now_ns is None:
            now_ns = self._newest_ns
        if now_ns is not None:
            now_ns = int(now_ns)
            self._release(now_ns - self._window_ns())
            self._time_ns = now_ns if self._time_ns is None else max(self._time_ns, now_ns)
        if self._time_ns is not None:
            self._prune_age(self._time_ns - int(self.params.max_age * 1e9))
        recs = self._records()
        return self._publishable(recs)

    def stats(self) -> dict:
        """Counters plus live track numbers (for diagnostics and reports)."""
        out = dict(self.counters)
        out["pending"] = len(self._pending)
        out.update(self._track_stats())
        return out

    # -- for the methods ----------------------------------------------------------------------

    def _new_id(self) -> int:
        i = self._next_id
        self._next_id = self._next_id + 1 if self._next_id < 2 ** 32 - 1 else 1
        self.counters["created"] += 1
        return i

    def _window_ns(self) -> int:
        return int(self.params.reorder_window * 1e9)

    def _release(self, until_ns: int) -> None:
        while self._pending and self._pending[0][0] <= until_ns:
            _, _, frame = heapq.heappop(self._pending)
            self._pending_keys.discard((frame.source, frame.stamp_ns))
            self._fuse(frame)

    def _fuse(self, frame: Frame) -> None:
        st = self.sources[frame.source]
        st.recent.append(frame.stamp_ns)
        st.frames += 1
        st.detections += len(frame.detections)
        st.last_stamp_ns = frame.stamp_ns if st.last_stamp_ns is None else max(st.last_stamp_ns, frame.stamp_ns)
        if frame.view is None:
            st.no_view += 1
            self.counters["no_view"] += 1
        self.counters["frames"] += 1
        self._released_ns = frame.stamp_ns if self._released_ns is None else max(self._released_ns, frame.stamp_ns)
        self._time_ns = frame.stamp_ns if self._time_ns is None else max(self._time_ns, frame.stamp_ns)
        self._update(frame)
        self._cap()

    def _count_no_world(self, frame: Frame, n: int) -> None:
        if n:
            self.sources[frame.source].no_world += n
            self.counters["no_world"] += n

    def _publishable(self, recs: np.ndarray) -> np.ndarray:
        """Output policy shared by all methods: tentative targets (if not wanted) and the weaker
        of two overlapping targets of different classes are left out; sorted by track_id."""
        if not self.params.publish_tentative:
            recs = recs[recs["declared"] == 1]
        if self.params.suppress_overlaps and len(recs) > 1:
            recs = self._suppress_overlaps(recs)
        return recs[np.argsort(recs["track_id"], kind="stable")]

    def _suppress_overlaps(self, recs: np.ndarray) -> np.ndarray:
        """Greedy, strongest first (declared before tentative, then by score): a target is left out
        when a kept target of another class stands closer than half the larger class size."""
        n = len(recs)
        order = np.lexsort((-recs["score"].astype(float), -recs["declared"].astype(int)))
        size = np.array([self.class_info(int(c)).size for c in recs["class_id"]])
        x, y = recs["x"].astype(float), recs["y"].astype(float)
        with np.errstate(invalid="ignore"):
            dist = np.hypot(x[:, None] - x[None, :], y[:, None] - y[None, :])
            clash = (dist < 0.5 * np.maximum(size[:, None], size[None, :])) \
                & (recs["class_id"][:, None] != recs["class_id"][None, :])
        kept = np.zeros(n, dtype=bool)
        for i in order:
            if not (clash[i] & kept).any():
                kept[i] = True
        return recs[kept]

    @staticmethod
    def _empty_fused(n: int) -> np.ndarray:
        return np.zeros(n, FUSED_DTYPE)

    # -- what each method implements ------------------------------------------------------------

    @abstractmethod
    def _update(self, frame: Frame) -> None:
        """Fuse one frame (frames arrive in stamp order)."""

    @abstractmethod
    def _prune_age(self, oldest_ns: int) -> None:
        """Forget targets last detected before `oldest_ns`."""

    @abstractmethod
    def _cap(self) -> None:
        """Keep at most params.max_tracks targets (prune the weakest)."""

    @abstractmethod
    def _records(self) -> np.ndarray:
        """Every live target as FUSED_DTYPE."""

    @abstractmethod
    def _track_stats(self) -> dict:
        """{'tracks': live targets, 'declared': declared ones}."""
