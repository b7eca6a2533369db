"""`atr demo`: the main job, end to end over DDS, with a report.

    atr demo [-o DIR] [--scenario FILE] [--seed N] [--rate R] [--keep-bags]

1. `atr simulate` renders the scenario (default: the three-UAV swarm, config/scenarios/swarm3.yaml)
   into a bag.
2. `atr launch swarm.launch.xml` (the file `ros2 launch atr_ros swarm.launch.xml` runs in a
   workspace) starts one `detector` per UAV namespace of the bag (/uav1 .. /uavN, with
   config/detector.yaml), the `fusion` (config/fusion.yaml and this run's reorder window and
   staleness) and `atr record` of every `NS/atr/detections`, `/atr/fused` and `/diagnostics`, as
   separate processes with the shipped Fast DDS profile. The demo's own node waits until the
   graph shows every input subscribed (each detector on its camera and pose, the fusion on every
   UAV's detections, pose and camera_info, the recorder on every output), sends each UAV's
   first camera_info and pose, as a UAV's camera and autopilot report them before a survey, and
   waits until every detector has prepared that view (its templates rendered while no image
   comes); then `atr play` publishes the bag's camera, camera_info and pose topics at `--rate`,
   with the same profile.
3. The detectors keep only the newest image (they drop the rest under overload and count it in
   /diagnostics); when playback ends the demo waits until every detector has handled every image
   it received and the fusion has published its final map, then stops `atr launch` (SIGINT:
   every node and the recorder stop, the recorder closing its bag).
4. `atr evaluate` scores the recording against the bag's ground truth, on the frames the
   detectors processed, and the fused maps (see "What is scored" in docs/demo.md).
5. The report folder gets: the evaluation (ROC curves, tables, its own summary), annotated frames
   from each UAV (drawn from the recorded detections with the detector's own drawing code), the
   fused map over the ground truth (`atr_ros.tools.fused_map`), the process logs and a one-page
   summary (summary.md and summary.html, figures inline), and its path is printed last.

Progress goes to stdout as step lines with the elapsed time. A failing step stops the demo with
a one-line reason and the tail of the failing process' log (exit 1); Ctrl-C or SIGTERM stops
every process it started (exit 130). The report folder appears only when the whole run succeeds.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import re
import shutil
import signal
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field

from atr_ros.paths import config_path
from atr_ros.tools.procs import ProcessGroup, venv_bin

DEFAULT_SCENARIO = ("scenarios", "swarm3.yaml")
#: playback speed: three detectors sharing 2 cores drop the frames that arrive while they are
#: busy. With each UAV's first view prepared before the play (`Demo.prime`) they keep up with
#: swarm3's 3 Hz frames at x1 but for a few: 87, 85, 89, 88 and 86 of 90 processed in five runs
#: here (53 and 68 of 90 without the priming, the first frames rendering their templates)
DEFAULT_RATE = 1.0
#: the detectors' parameters the demo sets over config/detector.yaml: three detectors on one
#: 2-core machine gain nothing from searching a frame's classes side by side (85-86 of 90
#: frames processed with threads 0 in two runs, 85-89 with 1 in five)
DETECTOR_OVERRIDES = {"threads": 1}
#: comparison run by `atr evaluate` on the same frames unless --compare says otherwise: the
#: thesis' single statistic (about 10 s per 640x480 frame here), and only up to this many frames
DEFAULT_COMPARE = ("single",)
COMPARE_MAX_FRAMES = 20
#: annotated frames drawn per UAV
ANNOTATED_PER_UAV = 2
#: the input topics `atr play` publishes per UAV namespace (the ground truth stays in the bag)
INPUT_SUFFIXES = ("/camera/image_raw", "/camera/camera_info", "/pose")
START_TIMEOUT_S = 90.0
#: the launch file that starts the swarm, and the most UAVs it starts
SWARM_LAUNCH = "swarm.launch.xml"
SWARM_MAX_UAVS = 6
#: what the recorder leaves out (a regex for `atr record --exclude`): everything but the
#: detections, the fused targets and /diagnostics
RECORD_EXCLUDE = "/camera/|/pose$|/annotated$|/atr/classes$|markers$|/rosout$|/parameter_events$"
GRAPH_TIMEOUT_S = 60.0
#: how long the detectors may take to prepare their first views before the play starts anyway
PRIME_TIMEOUT_S = 60.0
#: ... the first camera_info and poses sent again this often meanwhile (best-effort subscribers)
PRIME_RESEND_S = 2.0
#: after playback, how long the detectors may take to finish the frames they hold
DRAIN_TIMEOUT_S = 180.0
PROGRESS_PERIOD_S = 10.0
#: wall-clock seconds a detection may lag another UAV's and still be fused in stamp order (the
#: fusion's reorder window is this times the rate, in bag time; later frames are fused out of order)
FUSION_LAG_S = 20.0
#: `atr play`'s progress line: "[atr play]    3.20 / 9.89 s ..."
PLAY_PROGRESS = re.compile(r"\[atr play\]\s+([0-9.]+) / [0-9.]+ s")
#: `atr launch`'s line when one of its processes ends by itself
LAUNCH_EXITED = re.compile(r"\[atr launch\] (\S+) exited with status (-?\d+)")


class DemoError(Exception):
    """A step failed; the message says which and why (with a log tail when a process failed)."""


class Interrupted(Exception):
    """Ctrl-C or SIGTERM."""


# --- progress ------------------------------------------------------------------------------------

class Steps:
    """Step lines on stdout, `[  12.3 s] text`, and each step's duration for the report."""

    def __init__(self, stream=None):
        self.stream = stream if stream is not None else sys.stdout
        self.t0 = time.monotonic()
        self.durations: list[tuple[str, float]] = []

    def elapsed(self) -> float:
        return time.monotonic() - self.t0

    def say(self, text: str) -> None:
        print(f"[{self.elapsed():7.1f} s] {text}", file=self.stream, flush=True)

    @contextlib.contextmanager
    def step(self, name: str, text: str):
        """Announce a step; on success record its duration and print the `done` line."""
        self.say(text)
        t = time.monotonic()
        result: dict = {}
        yield result
        dt = time.monotonic() - t
        self.durations.append((name, dt))
        self.say(f"  {name} done in {dt:.1f} s" + (f": {result['done']}" if result.get("done") else ""))


# --- the demo's own ROS node --------------------------------------------------------------------

class GraphWatch:
    """A node in this process (own rclpy context, spun on a thread) that checks the graph, keeps
    the latest /diagnostics status of every node, and notes when /atr/fused messages arrive."""

    def __init__(self):
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import PointCloud2

        from atr_ros.bag.session import ros_node
        from atr_ros.interfaces.qos import reliable_qos

        self._stack = contextlib.ExitStack()
        self.node, context = self._stack.enter_context(ros_node("atr_demo"))
        self._lock = threading.Lock()
        self.statuses: dict[str, tuple[float, dict]] = {}      # status name -> (monotonic, values)
        self.fused_times: list[float] = []
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, reliable_qos(50))
        self.node.create_subscription(PointCloud2, "/atr/fused", self._on_fused, reliable_qos(10), raw=True)
        self._executor = SingleThreadedExecutor(context=context)
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, name="atr-demo-watch", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            self._executor.spin()
        except Exception:   # the context was shut down under it
            pass

    def _on_diagnostics(self, msg) -> None:
        now = time.monotonic()
        with self._lock:
            for st in msg.status:
                values = {kv.key: kv.value for kv in st.values}
                values["level"] = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
                values["message"], values["hardware_id"] = st.message, st.hardware_id
                self.statuses[st.name] = (now, values)

    def _on_fused(self, data, *info) -> None:
        with self._lock:
            self.fused_times.append(time.monotonic())

    def detector(self, ns: str, newer_than: float = -math.inf) -> dict | None:
        """The latest status of the detector in `ns` received after `newer_than` (monotonic)."""
        with self._lock:
            got = self.statuses.get(f"atr_ros detector: {ns}/detector")
        return got[1] if got is not None and got[0] > newer_than else None

    def fusion_uav(self, ns: str) -> dict | None:
        with self._lock:
            got = self.statuses.get(f"atr_ros fusion: {ns or '/'}")
        return got[1] if got is not None else None

    def fusion_node(self) -> dict | None:
        got = self.fusion_status()
        return got[1] if got is not None else None

    def fusion_status(self, newer_than: float = -math.inf) -> tuple[float, dict] | None:
        """(receipt time, values) of the fusion node's own latest status after `newer_than`."""
        with self._lock:
            got = self.statuses.get("atr_ros fusion: /fusion")
        return got if got is not None and got[0] > newer_than else None

    def latest_statuses(self) -> dict[str, dict]:
        """Status name -> the latest values of every status received."""
        with self._lock:
            return {k: dict(v) for k, (_, v) in self.statuses.items()}

    def fused_since(self, t: float) -> int:
        with self._lock:
            return sum(1 for x in self.fused_times if x > t)

    def publisher(self, msg_type, topic: str):
        """A reliable publisher of this node (it reaches best-effort subscribers too)."""
        from atr_ros.interfaces.qos import reliable_qos
        return self.node.create_publisher(msg_type, topic, reliable_qos(10))

    def missing(self, needs: dict[str, int]) -> list[str]:
        """The topics of `needs` (topic -> subscribers wanted) that have fewer subscribers."""
        return [f"{t} ({self.node.count_subscribers(t)} of {n} subscribers)" for t, n in needs.items()
                if self.node.count_subscribers(t) < n]

    def close(self) -> None:
        self._executor.shutdown(timeout_sec=1.0)
        self._stack.close()
        self._thread.join(timeout=2.0)


# --- the run -----------------------------------------------------------------------------------

@dataclass
class UavCounts:
    """One UAV's frames through the live pipeline."""

    ns: str
    played: int = 0                 # images `atr play` published
    received: int = 0               # images the detector got (best effort: some may be lost)
    processed: int = 0
    dropped: int = 0                # replaced by a newer image before the detector was free
    skipped: dict = field(default_factory=dict)
    frame_time_ms: float = float("nan")
    latency_ms: float = float("nan")
    recorded: int = 0               # detection messages in the recording
    candidates: int = 0
    declared: int = 0
    fused_frames: int = 0           # frames the fusion fused (from its /diagnostics) ...
    fused_late: int = 0             # ... of them past its reorder window, fused out of stamp order
    dropped_late: int = 0           # frames it dropped: older than one of the same UAV already fused


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="atr demo", description="Simulate a UAV swarm, run a detector per UAV "
                                "and the fusion on it over DDS, record and evaluate their output, and write "
                                "a report folder (its path is the last line printed).")
    p.add_argument("-o", "--output", metavar="DIR", help="report folder (default report/demo-<timestamp>)")
    p.add_argument("--scenario", metavar="FILE", help="scenario YAML (default config/scenarios/swarm3.yaml)")
    p.add_argument("--seed", type=int, help="simulation seed (default: the scenario's)")
    p.add_argument("--rate", type=float, default=DEFAULT_RATE,
                   help=f"playback speed factor (default {DEFAULT_RATE}); a detector drops the frames it cannot "
                        "keep up with, and the report counts them")
    p.add_argument("--keep-bags", action="store_true",
                   help="keep the simulated and the recorded bag in DIR/bags (and the work folder of a failed run)")
    p.add_argument("--compare", nargs="*", metavar="METHOD",
                   help="atr evaluate's comparisons on the same frames: single, matchtemplate (no METHOD: "
                        f"none; default: {' '.join(DEFAULT_COMPARE)} when at most {COMPARE_MAX_FRAMES} "
                        "frames were processed)")
    args = p.parse_args(argv)
    if not (args.rate > 0 and math.isfinite(args.rate)):
        p.error(f"--rate must be a positive number, got {args.rate}")
    if args.seed is not None and args.seed < 0:
        p.error(f"--seed must be >= 0, got {args.seed}")
    if args.output is None:
        args.output = os.path.join("report", time.strftime("demo-%Y%m%d-%H%M%S"))
    if args.scenario is None:
        args.scenario = config_path(*DEFAULT_SCENARIO)
    return args


class Demo:
    """One run: a work folder beside the output (bags, the report being built), the processes,
    the step lines. `run()` returns the report folder."""

    def __init__(self, args: argparse.Namespace, steps: Steps):
        self.args, self.steps = args, steps
        self.scenario = None            # the loaded scenario, once run() has read it
        self.output = os.path.abspath(args.output)
        if os.path.exists(self.output) and not os.path.isdir(self.output):
            raise ValueError(f"{args.output}: exists and is not a folder")
        parent = os.path.dirname(self.output)
        os.makedirs(parent, exist_ok=True)
        self.work = tempfile.mkdtemp(prefix=".demo-", dir=parent)
        self.report = os.path.join(self.work, "report")
        os.makedirs(self.report)
        self.sim_bag = os.path.join(self.work, "sim.mcap")
        self.rec_bag = os.path.join(self.work, "recorded.mcap")
        self.env = dict(os.environ)
        self.env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        self.env["ROS_LOG_DIR"] = os.path.join(self.work, "ros_logs")
        self.env["PYTHONUNBUFFERED"] = "1"
        # `atr play` is the camera here: its images go through shared memory sized for them
        self.env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", config_path("fastdds.xml"))
        self.info: dict = {"scenario": os.path.abspath(args.scenario), "seed": args.seed, "rate": args.rate,
                           "ros_domain_id": self.env.get("ROS_DOMAIN_ID", "0 (unset)")}
        self.uavs: dict[str, UavCounts] = {}
        self.procs: ProcessGroup | None = None
        self.notes: list[str] = []          # for the summary's Notes

    # -- helpers ------------------------------------------------------------------------------

    def _log_of(self, name: str):
        """The log of a process the demo started, or of one `atr launch` started for it."""
        from atr_ros.tools.procs import Proc
        proc = self.procs.procs.get(name) if self.procs else None
        if proc is None and self.procs is not None and (self.procs.log_dir / f"{name}.log").exists():
            proc = Proc(name, None, self.procs.log_dir / f"{name}.log")
        return proc

    def _failed(self, name: str, what: str) -> DemoError:
        proc = self._log_of(name)
        tail = proc.tail(25) if proc is not None else ""
        # the log survives the run only in a kept work folder (--keep-bags)
        log = f" ({proc.log})" if proc is not None and self.args.keep_bags else ""
        return DemoError(f"{what}" + (f"\n--- last lines of {name}'s log{log} ---\n{tail}" if tail else ""))

    def _start(self, name: str, argv: list[str]):
        """Start a process with Ctrl-C / SIGTERM deferred until the group knows it, so an
        interrupt can never leave a process behind that nobody stops. (Blocking the signals
        instead would hand the blocked mask on to the child.)"""
        with INTERRUPTS.deferred():
            return self.procs.start(name, argv)

    def _run_tool(self, name: str, argv: list[str], timeout: float, label: str) -> None:
        """Run one command to completion as a named process; DemoError unless it exits 0."""
        proc = self._start(name, argv)
        notes = _Every(PROGRESS_PERIOD_S * 3, lambda now, left: self.steps.say(f"  {label} ..."))
        if self._wait_until_none(lambda: [name] if proc.alive() else [], timeout, notes, alive=()):
            self.procs.stop(name)
            raise self._failed(name, f"{name} did not finish within {timeout:.0f} s")
        rc = proc.popen.returncode
        if rc != 0:
            raise self._failed(name, f"{name} failed (exit {rc})")

    def _check_alive(self, names) -> None:
        """Every named process still runs; `atr launch` says when one of its processes ended."""
        for n in names:
            if n in self.procs.procs and not self.procs.procs[n].alive():
                raise self._failed(n, f"{n} exited unexpectedly (exit {self.procs.procs[n].popen.returncode})")
        ended = LAUNCH_EXITED.findall(self.procs.procs["launch"].tail(400)) if "launch" in self.procs.procs else []
        for n, code in ended:
            raise self._failed(n, f"{n} exited unexpectedly (exit {code})")

    def _wait_for_log(self, name: str, text: str, timeout: float) -> bool:
        """True once `text` is in the log of `name` (a process `atr launch` started)."""
        def pending():
            proc = self._log_of(name)
            return [] if proc is not None and text in proc.tail(200) else [name]
        return not self._wait_until_none(pending, timeout, period=0.1, alive=["launch"])

    def _wait_until_none(self, pending, timeout: float, every=None, period: float = 0.2, alive=None) -> list:
        """Poll `pending()` (what is still awaited, a list) every `period` s, the processes named
        `alive` (default: the nodes; none checked when empty) checked alive each time, until it is
        empty or `timeout` s have passed; `every(now, pending)` runs on each round that goes on
        waiting. Returns what is still pending (empty: done)."""
        end = time.monotonic() + timeout
        alive = self.node_names if alive is None else alive
        while True:
            if alive:
                self._check_alive(alive)
            left = pending()
            now = time.monotonic()
            if not left or now > end:
                return left
            if every is not None:
                every(now, left)
            time.sleep(period)

    # -- steps --------------------------------------------------------------------------------

    def simulate(self) -> None:
        from atr_ros.bag.reader import BagReader
        cmd = [venv_bin("atr"), "simulate", self.args.scenario, "-o", self.sim_bag]
        if self.args.seed is not None:
            cmd += ["--seed", str(self.args.seed)]
        with self.steps.step("simulate", f"simulating {os.path.relpath(self.args.scenario)}"
                             + (f" (seed {self.args.seed})" if self.args.seed is not None else "")) as r:
            self._run_tool("simulate", cmd, 1800, "simulating")
            with BagReader(self.sim_bag) as bag:
                topics = bag.topics
                self.bag_start_ns, self.bag_end_ns = bag.start_ns, bag.end_ns
                for t in sorted(topics):
                    if t.endswith(INPUT_SUFFIXES[0]) and len(t) > len(INPUT_SUFFIXES[0]):
                        ns = t[: -len(INPUT_SUFFIXES[0])]
                        self.uavs[ns] = UavCounts(ns)
                images = {ns: bag.message_count(ns + INPUT_SUFFIXES[0]) for ns in self.uavs}
                span = (bag.end_ns - bag.start_ns) / 1e9
                self.frame_interval_s = max((span / max(n - 1, 1) for n in images.values()), default=0.0)
                frames = sum(images.values())
            if not self.uavs:
                raise DemoError(f"{self.sim_bag}: the simulated bag has no NS/camera/image_raw topic")
            self.span_s = (self.bag_end_ns - self.bag_start_ns) / 1e9
            self.info.update(frames=frames, bag_span_s=self.span_s, uavs=list(self.uavs))
            r["done"] = (f"{frames} frames from {len(self.uavs)} UAVs ({', '.join(self.uavs)}), "
                         f"{self.span_s:.1f} s of bag time")

    def _params_file(self, path: str, overrides: dict) -> str:
        """A copy of the params file `path` in the work folder (same name) with `overrides` set for
        every node (`/**`)."""
        import yaml
        with open(path) as f:
            values = yaml.safe_load(f)
        values["/**"]["ros__parameters"].update(overrides)
        out = os.path.join(self.work, os.path.basename(path))
        with open(out, "w") as f:
            yaml.safe_dump(values, f, sort_keys=False)
        return out

    def start_nodes(self, watch: GraphWatch) -> None:
        """The recorder, the detectors and the fusion (atr launch swarm.launch.xml); returns once
        the graph is wired."""
        det_params, fus_params = config_path("detector.yaml"), config_path("fusion.yaml")
        want = [f"/uav{k}" for k in range(1, len(self.uavs) + 1)]
        if sorted(self.uavs) != sorted(want) or len(want) > SWARM_MAX_UAVS:
            raise DemoError(f"{SWARM_LAUNCH} starts detectors in /uav1 .. /uav{SWARM_MAX_UAVS}; the bag's UAVs "
                            f"are {', '.join(self.uavs)}")
        # frames wait this long (bag time) in the fusion to be fused in stamp order; more than the
        # bag's span is never needed (and the node flushes after as many seconds of quiet input)
        reorder = max(0.3, min(FUSION_LAG_S * self.args.rate, self.span_s + 1.0))
        stale = max(2.0, 3.0 * self.frame_interval_s / self.args.rate + 10.0)
        self.info["fusion_overrides"] = {"reorder_window": reorder, "stale_timeout": stale}
        run_fusion_params = self._params_file(fus_params, {"reorder_window": float(reorder),
                                                           "stale_timeout": float(stale)})
        # the detectors of every UAV share this machine's cores (in flight each has its own): one
        # search thread each, where the shipped default takes every core
        self.info["detector_overrides"] = dict(DETECTOR_OVERRIDES)
        det_params = self._params_file(det_params, DETECTOR_OVERRIDES)
        with self.steps.step("start", f"starting {len(self.uavs)} detectors, the fusion and the recorder "
                             f"(atr launch {SWARM_LAUNCH})") as r:
            self._start("launch", [venv_bin("atr"), "launch", SWARM_LAUNCH, f"uavs:={len(self.uavs)}",
                                   f"detector_params:={det_params}", f"fusion_params:={run_fusion_params}",
                                   "record:=true", f"bag:={self.rec_bag}", f"record_exclude:={RECORD_EXCLUDE}",
                                   "--log-dir", str(self.procs.log_dir)])
            self.detector_names = [f"{ns.strip('/')}_detector" for ns in self.uavs]
            self.node_names = ["launch"]
            for name, text in [("recorder", "[atr record] recording to"), ("fusion", "fusion ready")] + \
                    [(n, "detector ready") for n in self.detector_names]:
                if not self._wait_for_log(name, text, START_TIMEOUT_S):
                    raise self._failed(name, f"{name} was not ready within {START_TIMEOUT_S:.0f} s")
            needs = {"/atr/fused": 2}              # the recorder and this demo
            for ns in self.uavs:
                needs.update({f"{ns}/camera/image_raw": 1, f"{ns}/camera/camera_info": 2, f"{ns}/pose": 2,
                              f"{ns}/atr/detections": 2})   # detector (+ fusion); fusion and recorder
            missing = self._wait_until_none(lambda: watch.missing(needs), GRAPH_TIMEOUT_S)
            if missing:
                raise DemoError(f"the nodes did not connect within {GRAPH_TIMEOUT_S:.0f} s; still waiting for: "
                                + ", ".join(missing))
            r["done"] = "every node is up and every input subscribed"

    def prime(self, watch: GraphWatch) -> None:
        """Each UAV's first camera_info and pose, published before the play as a UAV's camera and
        autopilot report them before a survey: each detector prepares that view while no image
        comes (its `prepare_idle`), so the first image does not wait for its templates. Waits
        until every detector reports a prepared view (its /diagnostics `views_prepared`), the
        messages sent again every PRIME_RESEND_S (best-effort subscribers may miss one)."""
        from atr_ros.bag.reader import BagReader
        topics = [ns + s for ns in self.uavs for s in INPUT_SUFFIXES[1:]]
        first: dict[str, object] = {}
        with BagReader(self.sim_bag) as bag:
            for topic, msg, _ in bag.decoded(topics):
                first.setdefault(topic, msg)
                if len(first) == len(topics):
                    break
        with self.steps.step("prime", "publishing each UAV's first camera_info and pose; the detectors "
                             "prepare those views") as r:
            pubs = {t: watch.publisher(type(m), t) for t, m in first.items()}
            t0 = time.monotonic()

            def send(now: float, waiting: list[str]) -> None:
                for t, m in first.items():
                    if pubs[t].get_subscription_count():
                        pubs[t].publish(m)

            waiting = self._wait_until_none(
                lambda: [ns for ns in self.uavs
                         if int((watch.detector(ns, newer_than=t0) or {}).get("views_prepared", 0)) < 1],
                PRIME_TIMEOUT_S, _Every(PRIME_RESEND_S, send, now_first=True), period=0.1)
            if waiting:
                self.steps.say(f"  warning: {', '.join(waiting)} prepared no view within {PRIME_TIMEOUT_S:.0f} s; "
                               "its first frame renders its templates")
            for pub in pubs.values():
                watch.node.destroy_publisher(pub)
            times = [(watch.detector(ns) or {}).get("prepare_ms") for ns in self.uavs]
            self.info["prime"] = {ns: _float(t) for ns, t in zip(self.uavs, times)}
            r["done"] = ", ".join(f"{ns.lstrip('/')} {t or '-'} ms" for ns, t in zip(self.uavs, times))

    def _processed_line(self, watch: GraphWatch) -> str:
        parts = []
        for ns in self.uavs:
            st = watch.detector(ns) or {}
            parts.append(f"{ns.lstrip('/')} {st.get('frames_processed', 0)} processed/"
                         f"{st.get('frames_dropped', 0)} dropped")
        return ", ".join(parts)

    def play(self, watch: GraphWatch) -> None:
        topics = [ns + s for ns in self.uavs for s in INPUT_SUFFIXES]
        stats_file = os.path.join(self.work, "play.json")
        wall = self.span_s / self.args.rate
        with self.steps.step("play", f"playing the bag at x{self.args.rate:g} "
                             f"({self.span_s:.1f} s of bag time, about {wall:.0f} s)") as r:
            proc = self._start("play", [venv_bin("atr"), "play", self.sim_bag, "--rate", f"{self.args.rate:g}",
                                             "--topics", *topics, "--wait-for-subscribers", "10",
                                             "--stats", stats_file])

            def note(now, left):
                played = PLAY_PROGRESS.findall(proc.tail(5))
                self.steps.say(f"  bag {float(played[-1]) if played else 0.0:5.1f} / {self.span_s:.1f} s; "
                               f"{self._processed_line(watch)}")
            if self._wait_until_none(lambda: ["play"] if proc.alive() else [], wall + 60.0,
                                     _Every(PROGRESS_PERIOD_S, note)):
                self.procs.stop("play")
                raise self._failed("play", f"atr play did not finish within {wall + 60:.0f} s")
            if proc.popen.returncode != 0:
                raise self._failed("play", f"atr play failed (exit {proc.popen.returncode})")
            if "no subscriber yet" in proc.tail(200):
                raise self._failed("play", "atr play found topics without a subscriber")
            with open(stats_file) as f:
                stats = json.load(f)
            for ns, u in self.uavs.items():
                u.played = int(stats["per_topic"].get(ns + INPUT_SUFFIXES[0], 0))
            self.info["play"] = {k: stats[k] for k in ("published", "wall_s", "span_s", "last_late_ms", "max_late_ms")}
            r["done"] = (f"{stats['published']} messages in {stats['wall_s']:.1f} s, last one "
                         f"{stats['last_late_ms']:+.1f} ms from its due time")

    def drain(self, watch: GraphWatch) -> None:
        """Wait until every detector has handled every image it received, then for the fusion's
        final map."""
        with self.steps.step("drain", "waiting for the detectors to finish their last frames") as r:
            t_end_play = time.monotonic()

            def busy() -> list[str]:
                out = []
                for ns in self.uavs:
                    st = watch.detector(ns, newer_than=t_end_play + 0.5)
                    if st is None or _handled(st) < int(st.get("frames_received", 0)):
                        out.append(ns)
                return out

            def note(now: float, still: list[str]) -> None:
                self.steps.say(f"  busy: {', '.join(still)}; {self._processed_line(watch)}")

            still = self._wait_until_none(busy, DRAIN_TIMEOUT_S, _Every(PROGRESS_PERIOD_S, note))
            if still:
                self.steps.say(f"  warning: {', '.join(still)} still busy after {DRAIN_TIMEOUT_S:.0f} s; "
                               "its last frames are not in the report")
            t_idle = time.monotonic()
            processed = sum(int((watch.detector(ns) or {}).get("frames_processed", 0)) for ns in self.uavs)
            self._wait_fused(watch, t_idle, processed)
            for ns, u in self.uavs.items():
                st = watch.detector(ns) or {}
                u.received = int(st.get("frames_received", 0))
                u.processed = int(st.get("frames_processed", 0))
                u.dropped = int(st.get("frames_dropped", 0))
                u.skipped = {k.split(".", 1)[1]: int(v) for k, v in st.items() if k.startswith("skipped.")}
                u.frame_time_ms = _float(st.get("frame_time_ms_mean"))
                u.latency_ms = _float(st.get("latency_ms_mean"))
                fu = watch.fusion_uav(ns) or {}
                u.fused_frames, u.fused_late = int(fu.get("frames_fused", 0)), int(fu.get("late", 0))
                u.dropped_late = int(fu.get("dropped_late", 0))
            self.info["fusion"] = watch.fusion_node()
            r["done"] = "; ".join(f"{u.ns.lstrip('/')}: {u.processed} of {u.played} frames processed"
                                  for u in self.uavs.values())

    def _wait_fused(self, watch: GraphWatch, t_idle: float, processed: int) -> None:
        """Wait until the fusion has taken every detection message (none pending in its reorder
        window, which it flushes once its input is quiet) and has published a map after that."""
        # the node flushes its reorder window once no frame came for `reorder_window` seconds
        limit = self.info["fusion_overrides"]["reorder_window"] + 30.0
        state = {"flushed": False, "taken": 0}

        def pending():
            got = watch.fusion_status(newer_than=t_idle)
            state["flushed"] = got is not None and got[1].get("pending") == "0" and watch.fused_since(got[0]) >= 1
            state["taken"] = sum(int((watch.fusion_uav(ns) or {}).get(k, 0)) for ns in self.uavs
                                 for k in ("frames_fused", "dropped_late", "duplicates"))
            return [] if state["flushed"] and state["taken"] >= processed else ["fusion"]
        if not self._wait_until_none(pending, t_idle + limit - time.monotonic(), period=0.1, alive=["launch"]):
            return
        if state["flushed"]:      # best-effort input: a detection message may be lost on the way
            self.steps.say(f"  warning: the fusion received {state['taken']} of {processed} detection messages")
            return
        raise self._failed("fusion", f"the fusion did not publish its final map within "
                                     f"{limit:.0f} s of the last detection")

    def stop_nodes(self) -> None:
        with self.steps.step("stop", "stopping the nodes and the recorder (SIGINT to atr launch)") as r:
            self.procs.kill("launch", signal.SIGINT)      # every node and the recorder at once
            code = self.procs.stop("launch", timeout=30.0)
            log = self.procs.procs["launch"].tail(400)
            codes = {n: int(c) for n, c in re.findall(r"\[atr launch\] (\S+) stopped \(status (-?\d+)\)", log)}
            if codes.get("recorder") != 0 or not os.path.exists(self.rec_bag):
                raise self._failed("recorder", f"atr record did not close its bag cleanly (exit {codes.get('recorder')})")
            bad = {n: c for n, c in codes.items() if c != 0}
            if bad or code != 0:
                self.steps.say("  warning: " + ", ".join(f"{n} exited with {c}" for n, c in bad.items())
                               + ("" if bad else f"atr launch exited with {code}"))
            from atr_ros.bag.reader import BagReader
            with BagReader(self.rec_bag) as bag:
                counts = {t: bag.message_count(t) for t in bag.topics}
            self.info["recorded"] = counts
            r["done"] = f"recorded {sum(counts.values())} messages"

    def score(self) -> None:
        """`atr evaluate` on the frames the detectors processed (see `scoring_bags`)."""
        from atr_ros.tools import demo_report
        from atr_ros.baselines.frames import read_detections
        with self.steps.step("evaluate", "scoring the recording against the ground truth (atr evaluate)") as r:
            try:
                dets = read_detections(self.rec_bag)
            except ValueError as e:
                raise DemoError(f"the recording holds no detections: {e}") from None
            self.detections = dets
            for (ns, _), recs in dets.items():
                if ns in self.uavs:
                    u = self.uavs[ns]
                    u.recorded += 1
                    u.candidates += len(recs)
                    u.declared += int(recs["declared"].sum())
            truth_bag = os.path.join(self.work, "truth_scored.mcap")
            fused_bag = os.path.join(self.work, "recorded_scored.mcap")
            kept = demo_report.scoring_bags(self.sim_bag, self.rec_bag, truth_bag, fused_bag, set(dets),
                                self.bag_start_ns, self.bag_end_ns)
            self.info["scoring"] = kept
            cmd = [venv_bin("atr"), "evaluate", "--truth", truth_bag, "--detections", fused_bag,
                   "-o", os.path.join(self.report, "evaluation")]
            if kept["fused_maps"]:
                cmd += ["--fused", fused_bag]
            compare = self.args.compare
            if compare is None:
                compare = list(DEFAULT_COMPARE) if len(dets) <= COMPARE_MAX_FRAMES else []
                if not compare:
                    self.notes.append(
                        f"The comparison with the single statistic was skipped: {len(dets)} frames were "
                        f"processed (more than {COMPARE_MAX_FRAMES}, about 10 s each); `atr demo --compare single "
                        "matchtemplate` runs it, or `atr evaluate` on the bags that `--keep-bags` keeps.")
                    self.steps.say(f"  {len(dets)} frames: skipping the comparisons (--compare runs them)")
            cmd += ["--compare", *compare]
            self._run_tool("evaluate", cmd, 3600, "evaluating")
            with open(os.path.join(self.report, "evaluation", "summary.json")) as f:
                self.evaluation = json.load(f)
            self.fused_bag = fused_bag if kept["fused_maps"] else None
            dual = self.evaluation["methods"]["dual"]["operating"]
            r["done"] = (f"{self.evaluation['frames']} frames, {self.evaluation['present']} targets present; "
                         f"single frame Pd {dual['pd']:.2f} at {dual['fa_per_frame']:.2f} false alarms/frame")

    def figures(self) -> None:
        from atr_ros.tools import demo_report
        from atr_ros.baselines.frames import TruthBag, read_fused
        from atr_ros.core.models import load_targets
        from atr_ros.core.params import load_params_file
        from atr_ros.tools.fused_map import draw_fused_map, map_data

        with self.steps.step("figures", "drawing annotated frames and the fused map") as r:
            models = load_targets(config_path("targets.yaml"))
            det_params = load_params_file(config_path("detector.yaml"), "detector")
            truth = TruthBag(self.sim_bag)
            self.annotated = demo_report.draw_annotated(truth, self.detections, models,
                                                        os.path.join(self.report, "annotated"), ANNOTATED_PER_UAV)
            self.map_counts = None
            if self.fused_bag is not None:
                data = map_data(truth, read_fused(self.fused_bag), models, set(self.detections),
                                float(det_params.get("ground_height", 0.0)), float(det_params.get("max_range", 500.0)))
                self.map_counts = draw_fused_map(os.path.join(self.report, "fused_map.png"), data,
                                                 f"atr demo: {self.scenario_name()}")
            r["done"] = f"{len(self.annotated)} annotated frames" + (", fused map" if self.map_counts else "")

    def scenario_name(self) -> str:
        return self.scenario.name if self.scenario is not None else \
            os.path.splitext(os.path.basename(self.args.scenario))[0]

    def write_summary(self) -> None:
        from atr_ros.tools import demo_report
        from atr_ros.tools import report
        self.info["steps"] = dict(self.steps.durations)
        self.info["uav_counts"] = {ns: u.__dict__ for ns, u in self.uavs.items()}
        self.info["fused_map"] = self.map_counts.__dict__ if self.map_counts else None
        self.info["total_s"] = self.steps.elapsed()
        with open(os.path.join(self.report, "run.json"), "w") as f:
            json.dump(self.info, f, indent=1, default=str)
        report.write_summary(self.report, demo_report.summary_blocks(self), f"atr demo: {self.scenario_name()}")

    def run(self) -> str:
        from atr_ros.sim.scenario import load_scenario
        try:
            self.scenario = load_scenario(self.args.scenario)
        except ValueError as e:
            raise DemoError(f"{' '.join(str(e).split())}") from None
        self.steps.say(f"atr demo: scenario {self.scenario.name}, ROS_DOMAIN_ID {self.info['ros_domain_id']}, "
                       f"playback x{self.args.rate:g}; work folder {self.work}")
        with ProcessGroup(os.path.join(self.report, "logs"), env=self.env) as procs:
            self.procs = procs
            self.simulate()
            # this process' node must see the same DDS graph as the children
            for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOG_DIR"):
                os.environ.setdefault(k, self.env[k])
            try:
                watch = GraphWatch()
            except Exception as e:   # rclpy refuses e.g. an out-of-range ROS_DOMAIN_ID
                raise DemoError(f"cannot start the demo's own ROS node: {type(e).__name__}: "
                                f"{str(e).splitlines()[0] if str(e) else ''}") from None
            try:
                self.start_nodes(watch)
                self.prime(watch)
                self.play(watch)
                self.drain(watch)
                self.stop_nodes()
            finally:
                watch.close()
            self.score()
        self.figures()
        self.write_summary()
        return self.report

    def finish(self, ok: bool) -> str | None:
        """Success: move the report (and with --keep-bags the bags) into place; always remove the
        work folder, except a failed run's with --keep-bags. Returns the report folder."""
        from atr_ros.outputs import publish_dir
        try:
            if ok:
                if self.args.keep_bags:
                    os.makedirs(os.path.join(self.report, "bags"))
                    for b in (self.sim_bag, self.rec_bag):
                        shutil.move(b, os.path.join(self.report, "bags", os.path.basename(b)))
                publish_dir(self.report, self.output)
                return self.output
            if self.args.keep_bags:
                print(f"atr demo: the failed run's work folder is kept: {self.work}", file=sys.stderr)
                return None
        finally:
            if ok or not self.args.keep_bags:
                shutil.rmtree(self.work, ignore_errors=True)
        return None


class _Every:
    """A round action for `Demo._wait_until_none` that runs `action(now, pending)` at most once
    every `period` s: the first time at once with `now_first`, else a period from its making."""

    def __init__(self, period: float, action, now_first: bool = False):
        self.period, self.action = period, action
        self.next = 0.0 if now_first else time.monotonic() + period

    def __call__(self, now: float, pending: list) -> None:
        if now >= self.next:
            self.next = now + self.period
            self.action(now, pending)


def _handled(status: dict) -> int:
    """Images a detector is done with: processed, dropped or skipped."""
    return (int(status.get("frames_processed", 0)) + int(status.get("frames_dropped", 0))
            + sum(int(v) for k, v in status.items() if k.startswith("skipped.")))


def _float(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


class InterruptGuard:
    """Ctrl-C and SIGTERM raise Interrupted once (later ones are ignored while the processes are
    being stopped); inside `deferred()` the first one waits until the block has finished."""

    def __init__(self):
        self.fired = False
        self._depth = 0
        self._pending = False
        self._old: dict = {}

    def _handler(self, signum, frame):
        if self.fired:
            return
        if self._depth:
            self._pending = True
            return
        self.fired = True
        raise Interrupted()

    @contextlib.contextmanager
    def deferred(self):
        self._depth += 1
        try:
            yield
        finally:
            self._depth -= 1
            if not self._depth and self._pending and not self.fired:
                self._pending, self.fired = False, True
                raise Interrupted()

    def install(self) -> None:
        self.fired = self._pending = False
        if threading.current_thread() is threading.main_thread():
            self._old = {s: signal.signal(s, self._handler) for s in (signal.SIGINT, signal.SIGTERM)}

    def restore(self) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old = {}


INTERRUPTS = InterruptGuard()


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    steps = Steps()
    INTERRUPTS.install()
    demo, path = None, None
    try:
        demo = Demo(args, steps)
        try:
            demo.run()
            ok = True
        except BaseException:
            ok = False
            raise
        finally:
            path = demo.finish(ok)
    except (Interrupted, KeyboardInterrupt):
        print("atr demo: interrupted; every process it started was stopped", file=sys.stderr)
        return 130
    except DemoError as e:
        print(f"atr demo: {e}", file=sys.stderr)
        return 1
    except (ValueError, OSError) as e:
        print(f"atr demo: {e}", file=sys.stderr)
        return 1
    finally:
        INTERRUPTS.restore()
    steps.say(f"report: {os.path.join(path, 'summary.html')}")
    print(path, flush=True)
    return 0
