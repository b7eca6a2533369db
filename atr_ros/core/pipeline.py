"""DetectorPipeline: one grayscale frame and its view in, geo-registered detections out.

The thesis' detector (chapter 3) assumes one known elevation angle and range per image. The
pipeline makes that true piecewise: it splits the image into range bands (rows whose templates
agree in scale) and those into search tiles (whose rays agree in direction, so the templates'
perspective fits: `atr_ros.core.bands`), gets each tile's templates T(Omega) from the
TemplateBank at the tile's representative ground point (cached by quantised view geometry, so
rebuilt only when the view changes enough), runs the dual-metric detector
(`atr_ros.core.detect.detect`, eqs. 3.2-3.3 per class, section 3.2) on the tile plus an overlap
of a template half-size, removes the duplicates of a target seen by two overlapping tiles (and
lets classes compete across tiles as the detector lets them inside one), and geo-registers every
candidate: the ray through its footprint-centre pixel meets the ground plane z = ground_height.

Templates get a surround (`template_margin`, the detector's DetectorConfig.margin): a ring of
background around the silhouette in the second metric's window, so Z(X-bar, T') sees whether the
bright region continues beyond the target (a runway stripe, a building larger than the target),
which is how the thesis' second threshold removes such false alarms (section 3.1.2).

Pure: numpy and the core only; the detector node and `atr detect` both call `process`.
"""
from __future__ import annotations

import math
import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from collections import OrderedDict
from dataclasses import dataclass, field, replace

import numpy as np

from atr_ros.core.bands import SearchTile, search_tiles, tiles_at
from atr_ros.core.camera import CameraPose, PinholeCamera, ground_points
from atr_ros.core import contrast_search as cs
from atr_ros.core import search
from atr_ros.core import outline
from atr_ros.core.detect import (add_outline_candidates, cluster_s1, contrast_pad, detect, outline_candidates,
                                 settle_classes, settled, shaded_fits)
from atr_ros.core.detector_params import BANK_FIELDS, SPECS, DetectorParams, class_thresholds
from atr_ros.core.models import TargetModel
from atr_ros.core.records import DETECTION_DTYPE, empty
from atr_ros.core.templates import TemplateBank, ViewGeometry, view_geometries, wrap_azimuth, wrap_azimuths
from atr_ros.core.types import CANDIDATE_DTYPE, ClassTemplates, Template

@dataclass
class FrameReport:
    """What the last `process` call did (for diagnostics and tests)."""

    tiles: list[SearchTile]
    bands: int                 # range bands the tiles came from
    searched_pixels: int       # pixels of all tile crops (overlaps counted twice)
    candidates: int            # before the cross-tile dedupe
    duplicates: int            # removed by the dedupe
    stage_s: dict = field(default_factory=dict)   # wall seconds per stage (STAGES), this frame


#: The stages `process` times (FrameReport.stage_s): the tiling of the view, the templates of
#: every tile (bank, held views, preparation), the padded frame, the first stage (the frame's
#: integral images and spectra, made on first use; screen, exact z1, S1 and its clustering; the
#: thesis statistic's whole tile search), the second metric at the kept centres and the records,
#: the outline search (the frame's orientation field, every tile's outline maps, their
#: candidates' records), the class competition, the geo-registration.
STAGES = ("planning", "templates", "image", "first_stage", "second_metric", "outline", "competition",
          "registration")


class _StageClock:
    """Wall seconds per stage: `lap(name)` adds the time since the last lap to `name`."""

    def __init__(self):
        self.seconds = dict.fromkeys(STAGES, 0.0)
        self._last = time.perf_counter()

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.seconds[name] += now - self._last
        self._last = now

    def lap_shared(self, work: dict[str, float]) -> None:
        """The time since the last lap, spent by worker threads side by side: shared among the
        stages in proportion to the seconds the workers spent in each (`work`)."""
        now = time.perf_counter()
        total = sum(work.values())
        for name, seconds in work.items():
            self.seconds[name] += (now - self._last) * (seconds / total if total > 0 else 1.0 / len(work))
        self._last = now


def worker_count(threads: int) -> int:
    """Worker threads for the `threads` parameter: itself, or with 0 the CPUs this process may use."""
    if threads > 0:
        return int(threads)
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


class DetectorPipeline:
    """Range bands, template bank, detect, geo-registration (see the module docstring)."""

    def __init__(self, models: list[TargetModel], params: DetectorParams | None = None):
        if not models:
            raise ValueError("DetectorPipeline needs at least one target model")
        self.models = list(models)
        self.class_names = [m.name for m in self.models]
        params = params or DetectorParams()
        unknown = set(params.thresholds) - set(self.class_names)
        if unknown:
            raise ValueError(f"thresholds given for unknown classes {sorted(unknown)} "
                             f"(classes: {', '.join(self.class_names)})")
        self._params = params.with_thresholds(
            class_thresholds(self.models, params.default_t1, params.default_t2, params.thresholds))
        self._lock = threading.Lock()
        self.bank = TemplateBank(self.models, azimuth_step_deg=params.azimuth_step_deg,
                                 cache_size=params.view_cache_size)
        self.last_report: FrameReport | None = None
        self._tile_views: OrderedDict[tuple, _HeldView] = OrderedDict()
        self._layout = None        # (camera, params, up, height, tiles) of the last tiling
        self.held_views = 0        # tile lookups served by a held view (see _held_view)
        self.workers, self._pool = 1, None
        self.set_workers(params.threads)

    def set_workers(self, threads: int) -> None:
        """Search with `threads` worker threads from the next frame on (`worker_count`: 0 is one
        per CPU); the `threads` parameter's value at construction, or a benchmark's choice."""
        self.close()
        self.workers = worker_count(threads)
        self._pool = ThreadPoolExecutor(self.workers, thread_name_prefix="atr-search") if self.workers > 1 else None

    def close(self) -> None:
        """Stop the worker threads (a pipeline that is closed searches on the calling thread)."""
        pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=True)

    # --- parameters (thread-safe: a frame in progress keeps the params it started with) -------

    @property
    def params(self) -> DetectorParams:
        return self._params

    def update(self, **changes) -> DetectorParams:
        """New params with `changes` (validated; a bad value raises ValueError and changes
        nothing). Read-only parameters of the table and the template bank's settings are fixed
        at construction."""
        fixed = {k for k in changes if k in BANK_FIELDS or (k in SPECS and SPECS[k].read_only)}
        if fixed:
            raise ValueError(f"{', '.join(sorted(fixed))} cannot change after start (read-only)")
        if "thresholds" in changes:
            unknown = set(changes["thresholds"]) - set(self.class_names)
            if unknown:
                raise ValueError(f"thresholds given for unknown classes {sorted(unknown)}")
            changes["thresholds"] = {**self._params.thresholds, **changes["thresholds"]}
        with self._lock:
            self._params = replace(self._params, **changes)
            return self._params

    def class_thresholds(self, params: DetectorParams | None = None) -> list[tuple[float, float]]:
        """(t1, t2) per class_id, as resolved into the params (`detector_params.class_thresholds`)."""
        p = params or self._params
        return [p.thresholds[m.name] for m in self.models]

    # --- one frame ---------------------------------------------------------------------------

    def process(self, gray: np.ndarray, camera: PinholeCamera, pose: CameraPose | None) -> np.ndarray:
        """Detections (DETECTION_DTYPE) in one frame, best score first.

        `gray`: float32 H x W in [0, 1] (the thesis' X), H x W = the camera's image size.
        With `pose` None (no pose known) the frame is searched as seen from nadir at
        params.nominal_altitude and the detections carry no world position (x, y, z NaN; u, v
        the template window centre); with nominal_altitude 0 that is refused (ValueError).
        Raises NoGroundInView (a ValueError) when no row of the image can be searched.
        """
        params = self._params
        self._check_image(gray, camera)
        clock = _StageClock()
        geo = pose is not None
        pose = _pose_or_nominal(pose, params)
        tiles = self._tiles(camera, pose, params)
        config = params.detector_config()
        thresholds = self.class_thresholds(params)
        clock.lap("planning")
        if config.statistic == "contrast":
            prepared = [self._tile_prepared(camera, pose, tile, sight, params, config.margin)
                        for tile, sight in zip(tiles, _tile_sights(camera, pose, tiles))]
            cands, gate, shaded, outlined = self._contrast_frame(gray, tiles, prepared, thresholds, config, clock)
            kept, keep = settled(cands, gate, config, shaded)
            if outlined is not None:
                recs, o_gates, o_shaded = outlined
                kept = add_outline_candidates(kept, gate[keep], recs, o_gates, config, o_shaded)
            clock.lap("competition")
            out = self.register(kept, camera, pose if geo else None, params.ground_height)
            clock.lap("registration")
            self.last_report = FrameReport(tiles=tiles, bands=len({t.band for t in tiles}), searched_pixels=gray.size,
                                           candidates=len(cands), duplicates=0, stage_s=clock.seconds)
            return out
        frame_pixels = gray.size
        sights = {_tile_key(t): s for t, s in zip(tiles, _tile_sights(camera, pose, tiles))}

        def classes_of(tile):
            classes = self._tile_classes(camera, pose, tile, sights[_tile_key(tile)], thresholds, params)
            clock.lap("templates")
            return classes

        def score(crop, classes):
            # the thesis statistic searches tile by tile: its first and second metrics are one step
            found = detect(crop, classes, config, frame_pixels=frame_pixels)
            clock.lap("first_stage")
            return found

        cands, gate, searched, duplicates = search_by_tiles(gray, tiles, classes_of, score, config.margin,
                                                            config.cluster_factor)
        # classes compete across tile boundaries as they do inside a tile (detect's own rule)
        kept = settle_classes(cands, gate, config)
        clock.lap("competition")
        out = self.register(kept, camera, pose if geo else None, params.ground_height)
        clock.lap("registration")
        self.last_report = FrameReport(tiles=tiles, bands=len({t.band for t in tiles}), searched_pixels=searched,
                                       candidates=len(cands) + duplicates, duplicates=duplicates,
                                       stage_s=clock.seconds)
        return out

    def _contrast_frame(self, gray, tiles, prepared, thresholds, config, clock: _StageClock):
        """Candidates of the contrast statistic over the frame (`atr_ros.core.contrast_search`):
        per class, each range band's tiles searched together (one background, one screen), the
        window centres clustered frame-wide, z2 at the kept ones, then (config.rival_fits) each
        class's fits at the other classes' declared places (`contrast_search.rival_records`);
        with their J + K gates, the shaded fits, and (with config.outline_search; else None) the
        outline candidates, their gates and shaded fits (`contrast_search.outline_found`, one
        orientation field of the frame for every class).
        `prepared`: per tile, its classes (`_tile_prepared`); `thresholds`: (t1, t2) per class."""
        pol = config.polarity_codes
        n_classes = len(self.models)
        share = config.false_alarm_budget / (n_classes * len(pol))
        preps = [p for row in prepared for p in row if p is not None]
        clock.lap("templates")
        if not preps:
            return np.zeros(0, CANDIDATE_DTYPE), np.zeros(0), None, None
        img = cs.FrameImage(gray, contrast_pad(preps))
        img.padded_integrals()          # the frame's window sums, shared by every class (and worker)
        clock.lap("image")
        edges = outline.OutlineField(gray, cs.outline_reach(preps)) if config.outline_search else None
        clock.lap("outline")
        bands: dict[int, list[int]] = {}
        for i, t in enumerate(tiles):
            bands.setdefault(t.band, []).append(i)

        def search_one_class(cid: int):
            """One class over every band: its records and gates per polarity, its outline
            candidates' (None without the outline search), the seconds spent in the first
            stage, the second metric and the outline search, and its search as
            `contrast_search.rival_records` reads it."""
            t_first = t_second = 0.0
            t0 = time.perf_counter()
            t1, t2 = thresholds[cid]
            members: list[cs.TileClass] = []
            member_bg: list = []
            parts: dict[int, list] = {p: [] for p in pol}
            expected: dict[int, list] = {p: [] for p in pol}
            for band_tiles in bands.values():
                own = [i for i in band_tiles if prepared[i][cid] is not None]
                if not own:
                    continue
                tcs = [cs.TileClass((tiles[i].row0, tiles[i].row1, tiles[i].col0, tiles[i].col1), prepared[i][cid])
                       for i in own]
                central = int(np.argmin([abs((t.rect[0] + t.rect[1]) / 2 - gray.shape[0] / 2) +
                                         abs((t.rect[2] + t.rect[3]) / 2 - gray.shape[1] / 2) for t in tcs]))
                prep0 = tcs[central].prep
                trials = len(prep0.layout.group_indices) * gray.size / float(prep0.shapes[0].prod())
                found_band, background = cs.search_class(img, tcs, central, t1, pol, config.mode, trials,
                                                         self.models[cid].symmetry, self.bank.azimuth_step)
                for p, s1 in found_band.items():
                    exp = background.expected_false_alarms(s1.rows, s1.cols, s1.delta, p)
                    s1.tile = s1.tile + len(members)
                    parts[p].append(s1)
                    expected[p].append(exp)
                members.extend(tcs)
                member_bg.extend([background] * len(tcs))
            out_found, out_gates, out_preps = [], [], []
            for p in pol:
                s1 = cs.S1.concat(parts[p])
                exp = np.concatenate(expected[p]) if expected[p] else np.zeros(0)
                keep = cluster_s1(s1, members, config.cluster_factor)
                t_mid = time.perf_counter()
                t_first += t_mid - t0
                recs, gate = cs.records(img, members, s1, keep, cid, t2, p, config, exp[keep] if len(exp) else exp,
                                        share)
                t0 = time.perf_counter()
                t_second += t0 - t_mid
                out_found.append(recs)
                out_gates.append(gate)
                out_preps.extend(cs.record_preps(members, s1, keep))
            outlined, t_outline = None, 0.0
            if edges is not None:
                outlined = outline_candidates(edges, img, members, cid, t1, config)
                t_outline = time.perf_counter() - t0
            searched = cs.ClassFound(cid, t2, members, member_bg, dict(zip(pol, out_found)), dict(zip(pol, out_gates)))
            return out_found, out_gates, out_preps, t_first, t_second, outlined, t_outline, searched

        run = map
        if self._pool is not None and n_classes > 1:
            run = self._pool.map
        results = list(run(search_one_class, range(n_classes)))
        clock.lap_shared({"first_stage": sum(r[3] for r in results),
                          "second_metric": sum(r[4] for r in results),
                          "outline": sum(r[6] for r in results)})
        found = [recs for r in results for recs in r[0]]
        gates = [gate for r in results for gate in r[1]]
        preps = [prep for r in results for prep in r[2]]
        if config.rival_fits and n_classes > 1:
            searched = [r[7] for r in results]
            for recs, gate, own in run(lambda cid: cs.rival_records(img, searched, cid, config, share),
                                       range(n_classes)):
                found.append(recs)
                gates.append(gate)
                preps.extend(own)
        cands = np.concatenate(found)
        outlined = None
        if edges is not None:
            recs = np.concatenate([r[5][0] for r in results])
            outlined = (recs, np.concatenate([r[5][1] for r in results]),
                        shaded_fits(img.X, recs, [p for r in results for p in r[5][2]]))
        return cands, np.concatenate(gates), shaded_fits(img.X, cands, preps), outlined

    def prepare_view(self, camera: PinholeCamera, pose: CameraPose | None) -> bool:
        """Make ready what a frame seen from `pose` will need, before its image comes: the
        tiling, every tile's templates (rendered, prepared for the search) and what the search
        derives from them on first use (proxies, their spectra at the bands' sizes, the compiled
        code's first call), by searching a frame of sensor-like noise from that view; nothing
        is kept of the noise frame's candidates, and `last_report` stays the last real frame's.
        False (nothing done) when every tile already holds a view close to this one (`_close`),
        so a stream of poses costs a lookup each. With `pose` None: the nadir view of
        params.nominal_altitude (refused as in `process` when that is 0).
        Raises NoGroundInView when no row of the image can be searched."""
        params = self._params
        pose = _pose_or_nominal(pose, params)
        if self._view_held(camera, pose, params):
            return False
        noise = np.random.default_rng(0).normal(0.5, 0.02, (camera.height, camera.width)).astype(np.float32)
        report = self.last_report
        try:
            self.process(np.clip(noise, 0.0, 1.0), camera, pose)
        finally:
            self.last_report = report
        return True

    def _view_held(self, camera, pose, params) -> bool:
        """Whether the last tiling serves this view and each of its tiles holds templates of a
        view close to this one (what `_held_view` would keep)."""
        held_layout = self._layout
        tiles = self._tiles(camera, pose, params)
        if held_layout is None or self._layout is not held_layout:
            return False
        return all(self._kept_view(camera, tile, sight, params)[1] is not None
                   for tile, sight in zip(tiles, _tile_sights(camera, pose, tiles)))

    @staticmethod
    def _check_image(gray: np.ndarray, camera: PinholeCamera) -> None:
        if not isinstance(gray, np.ndarray) or gray.dtype != np.float32 or gray.ndim != 2:
            raise ValueError(f"image must be a 2-D float32 array, got "
                             f"{getattr(gray, 'dtype', type(gray))} {getattr(gray, 'shape', '')}")
        if gray.size == 0:
            raise ValueError("image is empty")
        if gray.shape != (camera.height, camera.width):
            raise ValueError(f"image is {gray.shape[1]}x{gray.shape[0]} but the camera_info says "
                             f"{camera.width}x{camera.height}")
        if not np.all(np.isfinite(gray)):
            raise ValueError("image contains NaN or inf")

    def _tiles(self, camera, pose, params) -> list[SearchTile]:
        """The search tiles of this view. The tiling depends only on the camera's tilt and roll
        (the world's up direction in the camera frame), its height and the params; noisy poses
        would move the cuts by a few rows every frame (and with them every tile's templates), so
        the last tiling is kept while up turned less than a quarter of the view tolerance and
        the height changed less than half the band tolerance since it was made; only the
        tiles' ground points follow the pose."""
        up = pose.R.T @ np.array([0.0, 0.0, 1.0])
        height = pose.t[2] - params.ground_height
        held = self._layout
        if (held is not None and held[0] == camera and held[1] == params and height > 0 and
                math.acos(min(1.0, float(up @ held[2]))) <= math.radians(params.view_tolerance_deg) / 4 and
                abs(math.log(height / held[3])) <= math.log1p(params.band_tolerance / 2)):
            return tiles_at(camera, pose, held[4], params.ground_height, params.max_range)
        tiles = search_tiles(camera, pose, params.ground_height, params.max_range, params.band_tolerance,
                             params.view_tolerance_deg, params.min_band_rows, params.min_tile_px)
        self._layout = (camera, params, up, height, tiles)
        return tiles

    def _held_view(self, camera, pose, tile: SearchTile, sight: ViewGeometry, params) -> tuple["_HeldView", float]:
        """The tile's templates and how far (radians) the image's "up" direction turned since
        they were made (`sight`: the tile's view geometry from `pose`, `_tile_sights`).

        The bank caches templates by quantised view geometry (1 degree, 2 % bins); noisy poses
        flip views across bin edges and would re-render every tile frame after frame. So each
        tile holds the view it last got templates for and keeps them while the view stays close
        (`_close`: well inside the spread a tile's templates already cover); only the azimuth
        labels follow the turn (exact, as the bank does). The bank's objects are shared: copied,
        never edited.
        """
        key, held = self._kept_view(camera, tile, sight, params)
        if held is not None:
            self._tile_views.move_to_end(key)
            self.held_views += 1
            return held, sight.beta - held.geo.beta
        held = self._tile_views[key] = _HeldView(camera, sight, self.bank.for_view(camera, pose, tile.ground_point))
        self._tile_views.move_to_end(key)
        while len(self._tile_views) > self._params.view_cache_size:
            self._tile_views.popitem(last=False)
        return held, 0.0

    def _kept_view(self, camera, tile: SearchTile, sight: ViewGeometry, params) -> tuple[tuple, "_HeldView | None"]:
        """The tile's key and the view it holds when that is close enough to its view geometry
        `sight` to keep (`_close`; else None)."""
        key = _tile_key(tile)
        held = self._tile_views.get(key)
        if held is not None and held.camera == camera and _close(held.geo, sight, params):
            return key, held
        return key, None

    def _tile_classes(self, camera, pose, tile: SearchTile, sight: ViewGeometry, thresholds, params
                      ) -> list[ClassTemplates]:
        """The templates for the tile's ground point (`_held_view`), labelled with this view's
        azimuths, with the current thresholds."""
        held, turn = self._held_view(camera, pose, tile, sight, params)
        classes = held.classes
        if turn:
            classes = [replace(c, templates=[t.with_azimuth(wrap_azimuth(t.azimuth + turn,
                                                                         self.models[c.class_id].symmetry))
                                             for t in c.templates]) for c in classes]
        return [replace(c, t1=thresholds[c.class_id][0], t2=thresholds[c.class_id][1]) for c in classes]

    def _tile_prepared(self, camera, pose, tile: SearchTile, sight: ViewGeometry, params, margin: float) -> list:
        """`search.prepare` of the tile's classes (`_tile_classes` without the thresholds; None
        for a class without templates here): prepared once per held view, only the azimuth
        labels turned each frame."""
        held, turn = self._held_view(camera, pose, tile, sight, params)
        base = held.prepared.get(margin)
        if base is None:
            base = held.prepared[margin] = [search.prepare(c, margin) if c.templates else None for c in held.classes]
        if not turn:
            return base
        return [None if p is None else
                replace(p, azimuths=wrap_azimuths(p.azimuths + turn, self.models[c.class_id].symmetry))
                for c, p in zip(held.classes, base)]

    @staticmethod
    def register(cands: np.ndarray, camera, pose, ground_height) -> np.ndarray:
        """Detection records: world footprint centre on the ground, best score first."""
        order = np.lexsort((cands["col"], cands["row"], cands["class_id"], -cands["score"]))
        cands = cands[order]
        out = empty(DETECTION_DTYPE, len(cands))
        for name in ("score", "z1", "z2", "azimuth", "class_id", "declared"):
            out[name] = cands[name]
        if len(cands) == 0:
            return out
        if pose is None:
            out["u"], out["v"] = cands["wcol"], cands["wrow"]
            return out
        uv = np.stack([cands["col"], cands["row"]], axis=1).astype(float)
        pts, ok = ground_points(camera, pose, uv, ground_height)
        out["u"], out["v"] = uv[:, 0], uv[:, 1]
        out["x"], out["y"], out["z"] = pts[:, 0], pts[:, 1], pts[:, 2]   # NaN where no ground
        return out


@dataclass
class _HeldView:
    """The view a tile last got templates for (see DetectorPipeline._held_view), and its classes
    prepared for the search by template margin (`_tile_prepared`)."""

    camera: PinholeCamera
    geo: ViewGeometry
    classes: list[ClassTemplates]
    prepared: dict = field(default_factory=dict)


def _pose_or_nominal(pose: CameraPose | None, params: DetectorParams) -> CameraPose:
    """The frame's pose, or without one the nadir view from params.nominal_altitude (a
    ValueError when that is 0)."""
    if pose is not None:
        return pose
    if params.nominal_altitude <= 0:
        raise ValueError("no camera pose for this frame (and nominal_altitude is 0)")
    return CameraPose.looking_down([0.0, 0.0, params.ground_height + params.nominal_altitude], 90.0)


def _tile_key(tile: SearchTile) -> tuple[int, int, int, int]:
    """The image rectangle a tile holds its view by."""
    return tile.row0, tile.row1, tile.col0, tile.col1


def _tile_sights(camera, pose, tiles: list[SearchTile]) -> list[ViewGeometry]:
    """Each tile's view geometry from `pose` (of its ground point), all in one pass."""
    return view_geometries(camera, pose, np.array([t.ground_point for t in tiles], float).reshape(-1, 3))


def _close(a: ViewGeometry, b: ViewGeometry, params: DetectorParams) -> bool:
    """Whether view b is near enough to view a to keep a's templates: elevation and line of
    sight within a quarter of the tile's view tolerance, range within half its band tolerance,
    the same pixel within 8 px (a tile's own views already spread twice as far)."""
    step = math.radians(params.view_tolerance_deg) / 4
    bearing = math.remainder(a.bearing - b.bearing, 2 * math.pi) * math.cos(min(a.phi, b.phi))
    return (abs(a.phi - b.phi) <= step and abs(bearing) <= step
            and abs(math.log(a.r / b.r)) <= math.log1p(params.band_tolerance / 2)
            and abs(a.u - b.u) <= 8.0 and abs(a.v - b.v) <= 8.0)


def _slack(side):
    """How far (pixels) beyond its edges a tile keeps candidates: a quarter of the template side."""
    return np.ceil(np.asarray(side) / 4.0).astype(int) if np.ndim(side) else int(math.ceil(side / 4.0))


def surround_px(shape: tuple[int, int], margin: float) -> int:
    """Width in pixels of the second metric's ring of background around a J x K silhouette box
    for `template_margin` = margin (DetectorConfig.margin's rule: ceil(margin * (J + K) / 2))."""
    return int(math.ceil(margin * (shape[0] + shape[1]) / 2.0 - 1e-9)) if margin > 0 else 0


def with_surround(t: Template, margin: float) -> Template:
    """`t` with the ring of background the pipeline's second metric uses around it (zeros,
    `surround_px` wide), as one plain template: for tools that correlate templates themselves
    (the baselines) and want the windows the detector sees."""
    m = surround_px(t.mask.shape, margin)
    if m == 0:
        return t
    return Template(mask=np.pad(t.mask, m), azimuth=t.azimuth, offset=t.offset)


def search_tile(gray: np.ndarray, tile: SearchTile, classes: list[ClassTemplates], score, margin: float):
    """Candidates whose footprint centre lies in the tile, by `score(crop, classes)` (candidate
    records, CANDIDATE_DTYPE, in the crop's pixels, `template` indexing the classes given).

    The scorer sees the tile widened by a template half-size plus the largest
    window-to-footprint offset and the surround ring (`margin`, `surround_px`), so every window
    whose footprint falls in the tile lies inside the searched crop (or meets the real image
    border). Tiles overlap: each keeps candidates up to a quarter template beyond its edges, so
    a target on a boundary is found by both neighbours and `dedupe_across_tiles` keeps one.
    Returns the candidates in full-image pixels (template indices back to the classes'), each
    one's dedupe gate (J + K of its template, the thesis' cluster distance) and the number of
    pixels searched.
    """
    H, W = gray.shape
    reach_r = reach_c = 0
    for c in classes:
        for t in c.templates:
            J, K = t.mask.shape
            ring = surround_px(t.mask.shape, margin)
            reach_r = max(reach_r, math.ceil(J / 2) + math.ceil(abs(t.offset[0])) + ring + _slack(J))
            reach_c = max(reach_c, math.ceil(K / 2) + math.ceil(abs(t.offset[1])) + ring + _slack(K))
    top, bottom = max(0, tile.row0 - reach_r), min(H, tile.row1 + reach_r)
    left, right = max(0, tile.col0 - reach_c), min(W, tile.col1 + reach_c)
    crop = gray[top:bottom, left:right]
    # templates taller or wider than the crop cannot be searched here (the image is smaller
    # than the target): leave them out rather than fail the frame
    search, originals = [], {}
    for c in classes:
        idx = [i for i, t in enumerate(c.templates)
               if t.mask.shape[0] <= crop.shape[0] and t.mask.shape[1] <= crop.shape[1]]
        if idx:
            search.append(c if len(idx) == len(c.templates) else
                          c.with_templates([c.templates[i] for i in idx]))
            originals[c.class_id] = (c, idx)
    if not search:
        return np.zeros(0, CANDIDATE_DTYPE), np.zeros(0), 0
    cands = np.array(score(np.ascontiguousarray(crop), search), dtype=CANDIDATE_DTYPE, copy=True)
    cands["row"] += top
    cands["wrow"] += top
    cands["col"] += left
    cands["wcol"] += left
    gate = np.zeros(len(cands))
    for k in range(len(cands)):
        c, idx = originals[int(cands["class_id"][k])]
        t = idx[int(cands["template"][k])]       # back to the bank's template index
        cands["template"][k] = t
        gate[k] = sum(c.templates[t].mask.shape)
    # a target on a tile boundary is placed a pixel or two apart by the two tiles' templates:
    # each tile keeps what falls within a quarter template of its edges, the dedupe keeps one
    shapes = np.array([originals[int(c)][0].templates[int(t)].mask.shape
                       for c, t in zip(cands["class_id"], cands["template"])]).reshape(-1, 2)
    sr, sc = _slack(shapes[:, 0]), _slack(shapes[:, 1])
    own = (cands["row"] >= tile.row0 - 0.5 - sr) & (cands["row"] < tile.row1 - 0.5 + sr) & \
          (cands["col"] >= tile.col0 - 0.5 - sc) & (cands["col"] < tile.col1 - 0.5 + sc)
    return cands[own], gate[own], crop.size


def search_by_tiles(gray: np.ndarray, tiles: list[SearchTile], classes_of, score, margin: float,
                    cluster_factor: float):
    """The tile loop of every search over the frame (the thesis statistic's, the correlation
    baselines'): each tile's classes (`classes_of(tile)`) scored on its crop (`search_tile`),
    then of two same-class candidates from different tiles closer than cluster_factor x the
    smaller J + K only the better one kept (`dedupe_across_tiles`). Returns the candidates,
    their gates (J + K), the pixels searched and the number of duplicates removed."""
    found, gates, tile_of, searched = [], [], [], 0
    for i, tile in enumerate(tiles):
        cands, gate, pixels = search_tile(gray, tile, classes_of(tile), score, margin)
        searched += pixels
        found.append(cands)
        gates.append(gate)
        tile_of.append(np.full(len(cands), i))
    if not found:
        return np.zeros(0, CANDIDATE_DTYPE), np.zeros(0), 0, 0
    cands, gate, tile_of = np.concatenate(found), np.concatenate(gates), np.concatenate(tile_of)
    keep = dedupe_across_tiles(cands, gate * cluster_factor, tile_of)
    return cands[keep], gate[keep], searched, int(len(cands) - keep.sum())


def dedupe_across_tiles(cands: np.ndarray, gate: np.ndarray, tile_of: np.ndarray) -> np.ndarray:
    """Mask of the candidates to keep: of two same-class candidates from different tiles that
    are closer (footprint pixels) than the smaller of their gates, only the better one stays
    (declared before undeclared, then the higher score). Within one tile the detector's own clustering (section 3.1.2) already decided."""
    n = len(cands)
    keep = np.ones(n, bool)
    if n < 2 or len(np.unique(tile_of)) < 2:
        return keep
    # declared first, then by score (the detector's class competition visits them so too)
    order = np.lexsort((-cands["score"].astype(np.float64), -cands["declared"].astype(np.int64)))
    kept: list[int] = []
    for i in order:
        for j in kept:
            if tile_of[j] != tile_of[i] and cands["class_id"][j] == cands["class_id"][i] and \
                    math.hypot(cands["row"][j] - cands["row"][i], cands["col"][j] - cands["col"][i]) \
                    < min(gate[i], gate[j]):
                keep[i] = False
                break
        if keep[i]:
            kept.append(int(i))
    return keep
