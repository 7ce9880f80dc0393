"""The onboard runner: a frame set source through perception and the engine into a findings store.

``run_flight`` is what ``clearance onboard run --source FLIGHT`` does (a
recorded flight), ``run_sim`` what ``--source sim`` does (the closed loop);
both go through ``run_source`` (a :class:`FlightRun`: reader, loop,
summary), with the same :class:`RunOptions`:

* **Reader and queue.** A reader thread pulls frame sets from the source
  into a bounded queue (``queue_size``). A perception thread perceives
  frame set N+1 while the main thread judges and commits N (the store and
  the tracker stay on the main thread, in frame order; not in a closed
  loop, whose next frame set waits for this one's command).
  With a paced or live source (``drop_stale``) a full queue drops its
  *oldest* frame set when a new one arrives: the cameras do not wait for a
  slow computer, and what is judged is as fresh as it can be. The drops are
  counted (``RunSummary.dropped``). An unpaced replay blocks the reader
  instead, so every frame set is processed.
* **Per frame set**: perceive, judge, track, commit (one transaction per
  frame set, see clearance_engine.audit.store). A degraded frame set is stored
  with its reason and the run goes on. Stage timings (the published Table 6
  stages) are kept per frame set and summarised (median, 95th percentile).
* **Guidance (closed loop).** With a guidance backend, after each frame set
  it computes the next target from the perceived conductor points (the
  UAV position from the frame set's pose), the flight link gets the command
  and a closed-loop source steps to it. A frame set without lines (or a
  degraded one) is fed to the guidance as "no points", so its envelope
  coasts, then holds position; before any good frame set the UAV holds.
* **Stopping.** SIGINT (Ctrl-C) or SIGTERM sets a stop flag: the frame set in
  progress is finished and committed, the source is closed, the store is
  closed cleanly (WAL checkpointed) and the summary says ``interrupted``.
  A second Ctrl-C aborts at once (the open transaction rolls back).
* **Resume.** A run is keyed by its source (``flight:<path>``,
  ``sim:<scene>...``); restarted on the same store it skips the frame sets
  already committed (by frame_ts), so a crash (even SIGKILL) loses at most
  the frame set in progress and duplicates nothing. Every frame set is
  committed with the judging state after it (tracker, the pipeline's
  conductor fusion, the corridor check; clearance_engine.judging.engine.encode_state),
  and a resume restores the newest one: a resumed run stores what an
  uninterrupted one would, value for value. (A store written before states
  were kept resumes from its tracks alone.)
* **Corridor check.** A frame set whose reconstructed lines all lie more
  than the plausibility gate (PipelineConfig.line_plan_gate_m, 3 m: towers
  fix a conductor's plan position to its wind swing) from every design
  conductor measures nothing; MISMATCH_FRAMES such frame sets in a row
  (frame sets without any line do not break the row, one with a plausible
  line does) mean the corridor is not the one flown: they are all stored
  degraded, reason ``corridor mismatch: ...`` with the distance, and the
  summary warns.
* **Nothing judged.** A run that stored no measurement says so
  (``warning: judged nothing``, ``judged_nothing`` in --json): "nothing
  found" is never "nothing there".
* **Source failures.** A source whose reader raises ends the run: the store
  is closed with ``error: ...`` as its end reason, every frame committed
  before stays.
"""
from __future__ import annotations

import collections
import dataclasses
import functools
import hashlib
import math
import signal
import sys
import tempfile
import threading
import time
from array import array
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from clearance_engine import __version__
from clearance_engine import backends as bk
from clearance_engine.analysis.design import design_model
from clearance_engine.arrays import json_number, json_value
from clearance_engine.audit.store import FindingsStore, RunManifest
from clearance_engine.errors import ClearanceError, RecordingError
from clearance_engine.geo import geometry as geom
from clearance_engine.geo.corridor import load_corridor
from clearance_engine.judging.engine import Engine, decode_state, restore_tracker
from clearance_engine.judging.judge import JudgeParams
from clearance_engine.judging.keepout import DESIGN_ALLOWANCE_M, DesignKeepout
from clearance_engine.judging.plan import MIN_LINE_WIDTH_PX
from clearance_engine.judging.tracker import SpanTracker
from clearance_engine.pluginmanager import build_registry, get_plugin_manager, list_plugins
from clearance_engine.records import STATUSES
from clearance_engine.rules import load_ruleset

from .evidence import EvidenceCamera, EvidenceParams
from .flight import open_flight
from .pipeline import STAGES, Pipeline, PipelineConfig, StereoPairError, library_threads
from .sources import RecordedFlightSource, SimSource

# glibc mallopt parameters (malloc.h) and the values keep_heap_warm sets.
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
HEAP_MMAP_THRESHOLD_B = 64 << 20
HEAP_TRIM_THRESHOLD_B = 256 << 20


def keep_heap_warm() -> bool:
    """Let glibc's heap keep the frame-sized arrays it frees (process-wide).

    Every stage allocates fresh multi-MB arrays per frame set; by default
    glibc maps each from the kernel and hands it back when freed, so the
    next frame set faults in every page again. Served from a heap that is
    not trimmed below 256 MB, they are reused warm. Measured on three survey
    flights, three alternated rounds (benchmarks/eval_flights.py with and
    without --cold-heap): 3-10 % less wall time, peak RSS +60-100 MB
    (docs/results/README.md#memory). Returns False where the C library
    is not glibc (nothing changed)."""
    import ctypes
    import ctypes.util

    name = ctypes.util.find_library("c")
    try:
        mallopt = ctypes.CDLL(name).mallopt if name else None
    except (OSError, AttributeError):           # not glibc
        mallopt = None
    if mallopt is None:
        return False
    # mallopt returns 1 on success; `&`, not `and`: both are set either way
    return (mallopt(_M_MMAP_THRESHOLD, HEAP_MMAP_THRESHOLD_B) == 1) & (
        mallopt(_M_TRIM_THRESHOLD, HEAP_TRIM_THRESHOLD_B) == 1)


# Frame sets waiting between the reader and processing: about a second of
# cameras at 5 Hz; with drop_stale, older ones are dropped first.
DEFAULT_QUEUE_SIZE = 4
SIM_PROFILES = ("survey", "published")


@dataclass
class RunSummary:
    """What a run did. Latencies in seconds: median and 95th percentile.

    frame_sets_read: frame sets the source delivered (this run);
    judged / degraded (by reason) / dropped (stale, never processed) /
    skipped_already_stored (committed by an earlier, interrupted run) /
    unprocessed (still queued when the run was stopped) add up to it.
    stage_latency_s: per perception stage; total_latency_s: processing of a
    frame set (perceive + judge + commit); latency_s: from the source
    delivering the frame set to its commit (queue wait included).
    Guided runs: standoff_m / heading_error_deg statistics over the key
    frames (median, p95 of the absolute heading error, min/max of the
    standoff), their targets, and ``keyframes`` (one dict per key frame);
    true_min_distance_m: the closest the simulated UAV came to any true
    wire (3D); keepout_status: the design keep-out's decisions.
    """

    source: str
    db_path: str
    rules_id: str
    flight: str = ""
    frame_sets_read: int = 0
    judged: int = 0
    degraded: dict[str, int] = field(default_factory=dict)
    dropped: int = 0
    skipped_already_stored: int = 0
    unprocessed: int = 0
    measurements: int = 0
    status_counts: dict[str, int] = field(default_factory=lambda: {s: 0 for s in STATUSES})
    stage_latency_s: dict[str, dict[str, float]] = field(default_factory=dict)
    # backends.STAGE_BUDGETS_S, and per stage the frame sets (this run) over it
    stage_budget_s: dict[str, float] = field(default_factory=dict)
    stage_over_budget: dict[str, int] = field(default_factory=dict)
    total_latency_s: dict[str, float] = field(default_factory=dict)
    latency_s: dict[str, float] = field(default_factory=dict)
    violations_suspected: int = 0
    violations_confirmed: int = 0
    lines_seen_median: float = 0.0
    # frame sets in which a pair's left image showed a line that measured
    # nothing, by reason (records.LINE_NOT_MEASURED_REASONS)
    lines_seen_not_measured: dict[str, int] = field(default_factory=dict)
    wall_s: float = 0.0
    # CPU seconds of the whole process over the same span (all threads): on
    # 2 cores a frame set takes at least cpu_s / 2 / frame sets of wall time
    cpu_s: float = 0.0
    interrupted: bool = False
    stop_reason: str = ""
    guided: bool = False
    guidance: dict = field(default_factory=dict)
    commands_sent: int = 0
    guidance_status: dict[str, int] = field(default_factory=dict)
    keepout_status: dict[str, int] = field(default_factory=dict)
    true_min_distance_m: float = math.nan
    standoff_target_m: float = math.nan
    standoff_m: dict[str, float] = field(default_factory=dict)
    heading_error_deg: dict[str, float] = field(default_factory=dict)
    keyframes: list[dict] = field(default_factory=list)
    resumed_from_state: bool = False
    run_measurements: int = 0
    judged_nothing: bool = False
    corridor_mismatch_frames: int = 0
    warnings: list[str] = field(default_factory=list)
    # the design model (analysis.design.DesignModel.describe): the survey
    # conductor temperature, or why design clearances are null
    design: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return _jsonable(dataclasses.asdict(self))


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else ""


def resolve_rules(corridor, standard=None, voltage_kv=None, rule_profile=None):
    """Standard, profile and voltage: a flag overrides the corridor file
    (the CLI's one precedence rule, cli/options.py), else an error."""
    std = standard or corridor.standard
    volt = voltage_kv or corridor.voltage_kv
    prof = rule_profile if rule_profile is not None else corridor.profile
    if not std or not volt:
        raise ClearanceError("no rule table: the corridor names no standard/voltage; "
                             "give --standard and --voltage")
    return load_ruleset(std, float(volt), prof)


# --------------------------------------------------------------------------
# bounded queue, stop flag
# --------------------------------------------------------------------------

_END = object()


@dataclass
class _Job:
    """A perceived frame set on its way to the judge: the perception's
    result or degraded reason, the corridor check's verdict and the judging
    state as of this frame set."""
    fs: object
    t_read: float
    perceive_s: float
    perceived: object
    reason: str | None
    mismatch: list
    state: dict


@dataclass
class _Failed:
    error: BaseException


class FrameQueue:
    """Bounded FIFO between the reader thread and processing.

    ``put(item)``: with ``drop_oldest`` a full queue drops its oldest item
    (counted in ``dropped``), else it waits for room (or close). ``get``
    returns an item, ``_END`` after ``finish()``, or None on timeout.
    """

    def __init__(self, maxsize: int, drop_oldest: bool):
        if maxsize < 1:
            raise ValueError(f"queue size must be >= 1, got {maxsize}")
        self.maxsize = int(maxsize)
        self.drop_oldest = bool(drop_oldest)
        self.dropped = 0
        self.max_seen = 0
        self._items: collections.deque = collections.deque()
        self._cond = threading.Condition()
        self._closed = self._finished = False

    def put(self, item) -> bool:
        """False when the queue was closed (the reader should stop)."""
        with self._cond:
            while len(self._items) >= self.maxsize and not self._closed:
                if self.drop_oldest:
                    self._items.popleft()
                    self.dropped += 1
                    break
                self._cond.wait(0.1)
            if self._closed:
                return False
            self._items.append(item)
            self.max_seen = max(self.max_seen, len(self._items))
            self._cond.notify_all()
            return True

    def finish(self) -> None:
        """The producer is done: ``get`` returns ``_END`` once the queue is empty."""
        with self._cond:
            self._finished = True
            self._cond.notify_all()

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> int:
        """Stop both sides; returns how many items were still queued."""
        with self._cond:
            self._closed = True
            left = len(self._items)
            self._items.clear()
            self._cond.notify_all()
            return left

    def get(self, timeout: float):
        with self._cond:
            if not self._items and not self._finished:
                self._cond.wait(timeout)
            if self._items:
                item = self._items.popleft()
                self._cond.notify_all()
                return item
            return _END if self._finished else None


@contextmanager
def stop_on_signals(stop: threading.Event, notify=None):
    """SIGINT / SIGTERM set ``stop`` (the current frame set finishes); a second
    SIGINT raises KeyboardInterrupt. Only in the main thread (elsewhere
    signals cannot be handled and nothing is installed)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        if stop.is_set() and signum == signal.SIGINT:
            raise KeyboardInterrupt
        stop.set()
        if notify is not None:
            notify(signal.Signals(signum).name)

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


# --------------------------------------------------------------------------
# live status line
# --------------------------------------------------------------------------

class StatusLine:
    """One status line on ``stream`` (stderr): rewritten in place on a
    terminal, else printed at most every ``interval_s``."""

    def __init__(self, stream=None, interval_s: float = 1.0):
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval_s = 0.0 if self.tty else float(interval_s)
        self._last = -math.inf
        self._times: collections.deque = collections.deque(maxlen=10)
        self._width = 0
        self._shown = None

    def __call__(self, summary: RunSummary, latency_s: float, lines_seen: int, final: bool = False):
        now = time.monotonic()
        if not final:
            self._times.append(now)
        if not final and now - self._last < self.interval_s:
            return
        shown = (summary.frame_sets_read, summary.judged, summary.dropped)
        if final and not self.tty and shown == self._shown:
            return                      # the last line already says it
        self._shown = shown
        self._last = now
        t = self._times
        fps = (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 and t[-1] > t[0] else 0.0
        deg = sum(summary.degraded.values())
        text = (f"frame sets {summary.frame_sets_read} read, {summary.judged} judged, {deg} degraded, "
                f"{summary.dropped} dropped | {fps:.1f} fps | latency {latency_s:.2f} s | "
                f"lines {lines_seen} | violations {summary.violations_suspected} suspected, "
                f"{summary.violations_confirmed} confirmed")
        if self.tty:
            pad = max(0, self._width - len(text))
            self.stream.write("\r" + text + " " * pad + ("\n" if final else ""))
            self._width = len(text)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()


# --------------------------------------------------------------------------
# corridor check
# --------------------------------------------------------------------------

# Frame sets in a row whose lines are all far from the design conductors
# before the corridor counts as not matching (one wrong pairing alone, in a
# frame set that sees no other line, is not a wrong corridor).
MISMATCH_FRAMES = 3
MISMATCH = "corridor mismatch"


class SourceError(RecordingError):
    """The frame source failed while the run read it."""


class CorridorCheck:
    """Counts the frame sets in a row whose reconstructed lines are all far
    (beyond ``gate_m``) from every design conductor (see the module docstring).

    ``observe(ts, perceived)`` -> the frame sets (ts, reason) to store
    degraded now: none until the row reaches ``frames``, then the whole row,
    then each further one."""

    def __init__(self, gate_m: float, frames: int = MISMATCH_FRAMES):
        self.gate_m, self.frames = float(gate_m), int(frames)
        self.row: list[list] = []            # [ts, distance_m] of the current row

    def observe(self, ts: int, perceived) -> list[tuple[int, str]]:
        offset = float(getattr(perceived, "design_offset_m", math.nan))
        if perceived.lines_seen > 0:
            self.row = []                     # a line where the corridor has one
            return []
        if not offset > self.gate_m:          # no line at all (NaN): neither way
            return []
        self.row.append([int(ts), offset])
        if len(self.row) < self.frames:
            return []
        todo = self.row if len(self.row) == self.frames else self.row[-1:]
        return [(t, self.reason(d)) for t, d in todo]

    def reason(self, distance_m: float) -> str:
        return (f"{MISMATCH}: reconstructed conductors {distance_m:.1f} m from the nearest design "
                f"conductor (gate {self.gate_m:g} m, {self.frames} frame sets in a row)")

    def state(self) -> dict:
        return {"row": [[int(t), float(d)] for t, d in self.row]}

    def restore(self, state: dict) -> None:
        self.row = [[int(t), float(d)] for t, d in state["row"]]


# --------------------------------------------------------------------------
# the loop
# --------------------------------------------------------------------------

@dataclass
class Guided:
    """Guidance of a closed-loop run: the backend, the flight link, the way
    along the line (+1: from -> to of the span, -1: back) and the profile's
    standoff target (m), for the summary; keepout: the design conductors'
    keep-out every command is checked against (clearance_engine.judging.keepout),
    None when the corridor has no design conductors."""

    guidance: object
    link: object
    direction: float = 1.0
    standoff_target_m: float = math.nan
    description: dict = field(default_factory=dict)
    keepout: DesignKeepout | None = None


@dataclass(frozen=True)
class RunOptions:
    """How a run perceives, judges and reports, whatever its source
    (run_source, run_flight and run_sim take it whole).

    config: the perception chain's PipelineConfig (the default pipeline is
    built from it; the manifest records it either way). confirm_frames:
    frame sets a violation needs before it is confirmed (SpanTracker).
    judge_params: the judge's JudgeParams (recorded in the manifest).
    status: ``status(summary, latency_s, lines_seen, final=False)`` after
    each frame set (e.g. :class:`StatusLine`). progress: ``progress(ts,
    result, perceived)`` after each judged frame set. stop: an Event that
    stops the run after the current frame set (SIGINT / SIGTERM set it too).
    evidence: the photos kept of each violation track (onboard.evidence;
    None: none).
    """

    config: PipelineConfig = field(default_factory=PipelineConfig)
    confirm_frames: int = 2
    judge_params: JudgeParams = field(default_factory=JudgeParams)
    status: Callable | None = None
    progress: Callable | None = None
    stop: threading.Event | None = None
    evidence: EvidenceParams | None = field(default_factory=EvidenceParams)


@dataclass(frozen=True)
class SourceInfo:
    """What the store records of a run's source, and how it is read.

    run_key: the resume key (``flight:<path>``...; None: a run of its own,
    never resumed). label: the source in the summary and the manifest.
    rig_path: the rig calibration file (path and sha256 in the manifest).
    extra_manifest: more of the manifest's ``extra``. drop_stale: a paced or
    live source: a full queue drops its oldest frame set (else the reader
    waits). queue_size: frame sets waiting between reader and processing.
    """

    run_key: str | None
    label: str = ""
    rig_path: Path | None = None
    extra_manifest: dict | None = None
    drop_stale: bool = False
    queue_size: int = DEFAULT_QUEUE_SIZE


def run_source(source, *, corridor, corridor_path: Path, ruleset, db_path, info: SourceInfo,
               pipeline=None, options: RunOptions = RunOptions(), guided: Guided | None = None) -> RunSummary:
    """Run ``source`` into the store ``db_path`` (see the module docstring
    and :class:`FlightRun`).

    pipeline: anything with ``perceive(frame_set) -> Perceived`` (default:
    :class:`~.pipeline.Pipeline` over the source's rig and ``options.config``).
    info: the run key, label and queue (:class:`SourceInfo`); options:
    :class:`RunOptions`; guided: the closed loop's guidance, or None.
    """
    return FlightRun(source, corridor=corridor, corridor_path=corridor_path, ruleset=ruleset,
                     db_path=db_path, info=info, pipeline=pipeline, options=options, guided=guided).run()


class FlightRun:
    """One run of a frame set source into a findings store (the module
    docstring says what it does). A reader thread (:meth:`_read`) fills the
    bounded queue; the loop (:meth:`_loop`) perceives each frame set
    (:meth:`_perceive_job`, on the perception thread one frame set ahead
    where :meth:`_pipelined`) and judges and commits it on the main thread
    (:meth:`_finish`); at the end, however the
    loop ended, the source is released (:meth:`_release`) and the summary
    built and the run ended in the store (:meth:`_summarise`). Use once:
    ``FlightRun(...).run()``, as :func:`run_source` does."""

    def __init__(self, source, *, corridor, corridor_path: Path, ruleset, db_path, info: SourceInfo,
                 pipeline=None, options: RunOptions = RunOptions(), guided: Guided | None = None):
        self.t_run, self.c_run = time.perf_counter(), time.process_time()
        self.source, self.corridor, self.corridor_path = source, corridor, corridor_path
        self.ruleset, self.db_path, self.info = ruleset, db_path, info
        self.options, self.guided = options, guided
        self.pm = get_plugin_manager()
        self.owns_pipeline = pipeline is None
        if pipeline is None:
            if source.rig is None:
                raise RecordingError("the source has no rig calibration (give one in its config)")
            pipeline = Pipeline(source.rig, corridor, options.config, registry=build_registry(self.pm))
        self.pipeline = pipeline
        self.photos = (None if options.evidence is None or source.rig is None
                       else EvidenceCamera(source.rig, corridor, options.evidence))
        self.manifest = self._manifest()
        summary = RunSummary(source=info.label, db_path=str(db_path), rules_id=ruleset.id,
                             guided=guided is not None)
        if guided is not None:
            summary.guidance = _jsonable(guided.description)
            summary.standoff_target_m = guided.standoff_target_m
        self.summary = summary
        self.stop = options.stop if options.stop is not None else threading.Event()
        # compact per-frame-set series (8 bytes a value): hours of flight stay a few MB
        self.stage_times = {s: array("d") for s in STAGES}
        self.totals, self.latencies, self.lines = array("d"), array("d"), array("l")
        self.check = CorridorCheck(getattr(options.config, "line_plan_gate_m", 3.0))
        self.engine: Engine | None = None
        self.queue: FrameQueue | None = None
        self.done: set[int] = set()          # frame sets stored (earlier sessions and this one)
        self.judged_here: set[int] = set()   # judged by this session
        self.reader_error: list[BaseException] = []
        self._job_state: dict | None = None  # the state committed with the frame set being judged

    def _manifest(self) -> RunManifest:
        info, options, rig_path = self.info, self.options, self.info.rig_path
        plugins = tuple((p["name"], str(p.get("version") or "")) for p in list_plugins(self.pm))
        extra = {"source": info.label, "judge_params": dataclasses.asdict(options.judge_params),
                 "pipeline": _jsonable(dataclasses.asdict(options.config)), **(info.extra_manifest or {})}
        if self.guided is not None:
            extra["guidance"] = _jsonable(self.guided.description)
        if self.photos is not None:
            extra["evidence"] = _jsonable(dataclasses.asdict(self.options.evidence))
        # read once: the manifest's hash is the hash of the copy the store keeps (_open)
        cpath = Path(self.corridor_path)
        self.corridor_bytes = cpath.read_bytes() if cpath.is_file() else None
        corridor_sha = hashlib.sha256(self.corridor_bytes).hexdigest() if self.corridor_bytes is not None else ""
        return RunManifest.for_ruleset(
            self.ruleset, plugins=plugins, corridor_line_id=self.corridor.line_id,
            corridor_path=str(self.corridor_path), corridor_sha256=corridor_sha,
            local_crs=self.corridor.crs_local, software_version=__version__, rig_path=str(rig_path or ""),
            rig_sha256=_sha256(Path(rig_path)) if rig_path else "", extra=extra)

    def run(self) -> RunSummary:
        summary, status = self.summary, self.options.status
        cfg = self.options.config
        with stop_on_signals(self.stop, self._notify), \
                library_threads(getattr(cfg, "blas_threads", 0), getattr(cfg, "opencv_threads", 0)), \
                FindingsStore(self.db_path) as store:
            run_id = self._open(store)
            self.queue = FrameQueue(self.info.queue_size, drop_oldest=self.info.drop_stale)
            thread = threading.Thread(target=self._read, name="frame-reader", daemon=True)
            error = None
            try:
                thread.start()
                warm_up = getattr(self.pipeline, "warm_up", None)
                if warm_up is not None:
                    warm_up()              # while the reader decodes the first frame set
                self._loop()
            except BaseException as exc:
                error = exc
                raise
            finally:
                self._release(thread)
                self._summarise(store, run_id, error)
            if summary.interrupted and not summary.stop_reason:
                summary.stop_reason = "stopped"
        if status is not None:
            lines = self.lines
            status(summary, self.latencies[-1] if self.latencies else 0.0, int(lines[-1]) if lines else 0,
                   final=True)
        return summary

    def _notify(self, name: str) -> None:
        print(f"{name}: stopping after the current frame set (Ctrl-C again to abort)", file=sys.stderr)
        self.summary.stop_reason = name

    def _open(self, store) -> int:
        """Open (or resume) the run in ``store``; the engine over it. Returns the run id."""
        run_id = store.open_run(self.manifest, run_key=self.info.run_key)
        # the corridor travels with the findings (audit.corridors): kept whole
        if self.corridor_bytes is not None:
            store.keep_corridor(Path(self.corridor_path).name, self.corridor_bytes)
        tracker = SpanTracker(confirm_frames=self.options.confirm_frames)
        # conditions.yaml of a recorded flight (onboard.flight): the survey conductor temperature
        conditions = getattr(getattr(self.source, "flight", None), "conditions", None)
        engine = Engine(self.corridor, self.ruleset, store=store, run_id=run_id, hook=self.pm.hook,
                        tracker=tracker, judge_params=self.options.judge_params,
                        design=design_model(self.corridor, conditions))
        self.engine = engine
        # the wind-swing model (design wind, edge conductors) rides with the design record
        self.summary.design = {**engine.design.describe(), "wind_swing": engine.wind_describe()}
        engine.extra_state = self._extra_state
        # Resume: frames an interrupted run committed stay as they are.
        self.done = {int(f["frame_ts"]) for f in store.frames(run_id)}
        self.summary.resumed_from_state = _resume(store, run_id, self.done, engine, self.pipeline, self.check)
        if self.photos is not None:
            self.photos.restore(store.evidence(run_id=run_id))
        self.pm.hook.clearance_on_run_start(manifest=self.manifest.to_dict())
        return run_id

    def _extra_state(self) -> dict:
        """Committed with every frame set beside the tracker (see _resume):
        the state as of the frame set being committed (the perception
        thread may be a frame set ahead)."""
        return self._job_state if self._job_state is not None else self._state_now()

    def _state_now(self) -> dict:
        out = {"corridor_check": self.check.state()}
        if hasattr(self.pipeline, "state"):
            out["pipeline"] = self.pipeline.state()
        return out

    def _read(self) -> None:
        """The reader thread: frame sets from the source into the queue."""
        q = self.queue
        try:
            for fs in self.source:
                if not q.put((fs, time.perf_counter())):
                    return                 # stopped: this one is not counted as read
                self.summary.frame_sets_read += 1
        except BaseException as exc:       # re-raised in the main thread
            self.reader_error.append(exc)
        finally:
            q.finish()

    def _loop(self) -> None:
        """Frame sets from the queue until the source ends or a stop."""
        if self._pipelined():
            self._loop_pipelined()
            return
        summary = self.summary
        while True:
            if self.stop.is_set():
                summary.interrupted = True
                return
            item = self._next_frame()
            if item is _END:
                return
            if item is not None:
                self._finish(self._perceive_job(*item))

    def _pipelined(self) -> bool:
        """Whether frame set N+1 is perceived while N is judged and committed:
        not in a closed loop (the next frame set waits for this one's
        command) nor with a single-threaded pipeline."""
        return self.guided is None and getattr(self.options.config, "pair_threads", 1) > 1

    def _loop_pipelined(self) -> None:
        """The perception thread perceives frame set N+1 (and runs the
        corridor check) while this thread judges and commits N: the store,
        the engine and the tracker stay on this thread, in frame order. At
        most one perceived frame set waits (a FrameQueue of one); at a stop,
        or when the perception fails, what was perceived before is still
        committed."""
        jobs = FrameQueue(1, drop_oldest=False)
        stopped = []

        def perceive() -> None:
            try:
                while not jobs.closed:
                    if self.stop.is_set():
                        stopped.append(True)
                        return
                    item = self._next_frame()
                    if item is _END:
                        return
                    if item is not None and not jobs.put(self._perceive_job(*item)):
                        return                     # closed: the run has ended
            except BaseException as exc:           # raised again on this thread
                jobs.put(_Failed(exc))
            finally:
                jobs.finish()

        worker = threading.Thread(target=perceive, name="perception", daemon=True)
        worker.start()
        try:
            while (job := jobs.get(timeout=0.1)) is not _END:
                if isinstance(job, _Failed):
                    raise job.error
                if job is not None:
                    self._finish(job)
        finally:
            jobs.close()                           # a perception waiting to hand over stops
            worker.join()
        if stopped:
            self.summary.interrupted = True

    def _next_frame(self):
        """The next frame set to perceive as ``(fs, t_read)``; None when none
        came within 0.1 s or it was committed by an earlier session; _END
        when the source is done. SourceError when the reader failed."""
        summary = self.summary
        item = self.queue.get(timeout=0.1)
        if item is None:
            return None
        if item is _END:
            if self.reader_error:
                exc = self.reader_error[0]
                raise SourceError(f"{self.info.label or 'frame source'}: reading frame sets failed after "
                                  f"{summary.frame_sets_read}: {type(exc).__name__}: {exc}") from exc
            return _END
        fs, _ = item
        if int(fs.frame_ts_ns) in self.done:
            summary.skipped_already_stored += 1
            if self.guided is not None and hasattr(self.source, "command"):
                self.source.command()      # not re-flown: hold and go on
            return None
        return item

    def _perceive(self, fs):
        """(perceived or None, degraded reason or None) of one frame set."""
        reason = fs.degraded
        perceived = None
        if reason is None:
            try:
                perceived = self.pipeline.perceive(fs)
            except StereoPairError as exc:
                reason = str(exc)
            except ClearanceError as exc:
                reason = f"perception: {exc}"
            except Exception as exc:     # a backend failing on one frame set must not end the flight
                text = str(exc).strip()
                reason = f"perception: backend error {type(exc).__name__}: {text.splitlines()[0] if text else ''}"
        return perceived, reason

    def _perceive_job(self, fs, t_read: float) -> "_Job":
        """Perceive one frame set and run the corridor check on it; with the
        judging state as of this frame set (committed with it)."""
        t_start = time.perf_counter()
        perceived, reason = self._perceive(fs)
        mismatch = [] if perceived is None else self.check.observe(fs.frame_ts_ns, perceived)
        state = self._state_now()
        return _Job(fs, t_read, time.perf_counter() - t_start, perceived, reason, mismatch, state)

    def _finish(self, job: "_Job") -> None:
        """Judge and commit a perceived frame set (or store it degraded), then
        guidance and the status line."""
        summary, engine, fs = self.summary, self.engine, job.fs
        self._job_state = job.state
        perceived, reason = job.perceived, job.reason
        if job.mismatch:
            # the row's earlier frame sets measured nothing (no plausible line):
            # stored again, degraded; the newest of them keeps its state
            for ts, why in job.mismatch[:-1]:
                engine.record_degraded(ts, why, state=engine.last_state_bytes)
                if ts in self.judged_here:
                    self.judged_here.discard(ts)
                    summary.judged -= 1
                    summary.degraded[MISMATCH] = summary.degraded.get(MISMATCH, 0) + 1
            reason, perceived = job.mismatch[-1][1], None
        if perceived is None:
            key = reason.split(":")[0].split(" (")[0]
            summary.degraded[key] = summary.degraded.get(key, 0) + 1
            engine.record_degraded(fs.frame_ts_ns, reason)
            n_lines = 0
        else:
            n_lines = self._judge(fs, perceived, job.perceive_s)
        if self.guided is not None:
            _guide(fs, perceived, self.guided, self.source, self.corridor, summary, n_lines, reason)
        self.latencies.append(time.perf_counter() - job.t_read)
        self.done.add(int(fs.frame_ts_ns))
        summary.dropped = self.queue.dropped
        if self.options.status is not None:
            self.options.status(summary, self.latencies[-1], n_lines)

    def _judge(self, fs, perceived, perceive_s: float) -> int:
        """Judge and commit a perceived frame set; its timings and counts. Returns lines seen."""
        summary, engine = self.summary, self.engine
        t0 = time.perf_counter()
        # the photos of the tracks it touched go into the frame set's transaction
        photos = None if self.photos is None else functools.partial(self.photos.capture, fs)
        result = engine.process(perceived, photos=photos)
        perceived.timings_s["judge"] = time.perf_counter() - t0
        for s in STAGES:
            self.stage_times[s].append(perceived.timings_s.get(s, 0.0))
        self.totals.append(perceive_s + time.perf_counter() - t0)      # the work, not the wait
        n_lines = int(perceived.lines_seen)
        self.lines.append(n_lines)
        for why in set(getattr(perceived, "lines_not_measured", ())):
            summary.lines_seen_not_measured[why] = summary.lines_seen_not_measured.get(why, 0) + 1
        summary.judged += 1
        self.judged_here.add(int(fs.frame_ts_ns))
        summary.measurements += len(result.judgement)
        for s, n in result.judgement.counts().items():
            summary.status_counts[s] += n
        tracks = engine.tracker.tracks
        summary.violations_confirmed = sum(t.status == "confirmed" for t in tracks)
        summary.violations_suspected = len(tracks) - summary.violations_confirmed
        if self.options.progress is not None:
            self.options.progress(fs.frame_ts_ns, result, perceived)
        return n_lines

    def _release(self, thread: threading.Thread) -> None:
        """Stop the reader, then release the source, the pipeline and the link."""
        # stop the reader before releasing the source (a live device must
        # not be released under a grab in progress)
        self.summary.unprocessed = self.queue.close()
        if hasattr(self.source, "request_stop"):
            self.source.request_stop()
        thread.join(timeout=10.0)
        self.source.close()
        if self.owns_pipeline and hasattr(self.pipeline, "close"):
            self.pipeline.close()            # its worker thread
        self.summary.dropped = self.queue.dropped
        if self.guided is not None:
            self.guided.link.close()

    def _summarise(self, store, run_id: int, error: BaseException | None) -> None:
        """The summary's totals and statistics; the run's end in the store."""
        summary = self.summary
        tracks = self.engine.tracker.tracks
        summary.violations_confirmed = sum(t.status == "confirmed" for t in tracks)
        summary.violations_suspected = sum(t.status != "confirmed" for t in tracks)
        summary.stage_latency_s = {s: _stats(v) for s, v in self.stage_times.items()}
        summary.stage_budget_s = dict(bk.STAGE_BUDGETS_S)
        summary.stage_over_budget = {s: int(sum(t > budget for t in self.stage_times.get(s, ())))
                                     for s, budget in bk.STAGE_BUDGETS_S.items()}
        summary.total_latency_s = _stats(self.totals)
        summary.latency_s = _stats(self.latencies)
        summary.lines_seen_median = float(np.median(self.lines)) if self.lines else 0.0
        summary.wall_s = time.perf_counter() - self.t_run
        summary.cpu_s = time.process_time() - self.c_run
        if self.guided is not None:
            _guidance_stats(summary)
        if error is not None and not summary.stop_reason:
            summary.stop_reason = f"{type(error).__name__}: {error}"
        if error is not None:
            end = f"error: {summary.stop_reason}"
        elif summary.interrupted:
            end = f"interrupted: {summary.stop_reason or 'stop requested'}"
        else:
            end = "completed"
        store.end_run(run_id, end)
        _run_totals(store, run_id, summary)
        self.pm.hook.clearance_on_run_end(summary=summary.to_dict()
                                          | {"error": None if error is None else str(error)})


def _resume(store, run_id, done, engine, pipeline, check) -> bool:
    """Restore the judging state committed with the run's newest frame set;
    True when it was (False: a new run, or one stored without states, which
    resumes from its tracks alone)."""
    last = store.last_state(run_id)
    if last is None or not done or last[0] != max(done):
        engine.tracker.restore(store.load_tracks(run_id))
        return False
    state = decode_state(last[1])
    try:
        restore_tracker(engine.tracker, state["tracker"])
        if "pipeline" in state and hasattr(pipeline, "restore_state"):
            pipeline.restore_state(state["pipeline"])
        check.restore(state.get("corridor_check", {"row": []}))
    except (KeyError, TypeError, ValueError) as exc:
        raise ClearanceError(f"{store.path}: the stored judging state of run {run_id} is malformed "
                             f"({type(exc).__name__}: {exc})") from None
    engine.last_state_bytes = last[1]
    return True


def _run_totals(store, run_id, summary) -> None:
    """What the whole run (all its sessions) stored: measurements, corridor
    mismatch frame sets, and the warnings they call for."""
    frames = store.frames(run_id)
    summary.run_measurements = sum(int(f["n_points"] or 0) for f in frames)
    summary.corridor_mismatch_frames = sum(
        1 for f in frames if (f["degraded_reason"] or "").startswith(MISMATCH))
    summary.judged_nothing = summary.run_measurements == 0
    if summary.corridor_mismatch_frames:
        summary.warnings.append(
            f"corridor mismatch: {summary.corridor_mismatch_frames} frame set(s) saw conductors far "
            "from every design conductor; is this the corridor flown?")
    if summary.judged_nothing:
        summary.warnings.append(
            f"judged nothing: no measurement in {len(frames)} stored frame set(s); "
            "nothing found is not nothing there")


# --------------------------------------------------------------------------
# guidance
# --------------------------------------------------------------------------

def _guide(fs, perceived, guided: Guided, source, corridor, summary, n_lines, reason) -> None:
    """Next target from the perceived conductors -> flight link -> closed-loop source."""
    pose = fs.upper_pose or fs.lower_pose
    record = {"frame_ts": int(fs.frame_ts_ns), "lines_seen": n_lines, "degraded": reason}
    truth = _truth_of(source, fs.frame_ts_ns)
    if truth is not None:
        record.update(standoff_m=truth.standoff_m, heading_error_deg=truth.heading_error_deg,
                      chainage_m=truth.chainage_m, true_min_distance_m=truth.min_distance_m)
    target = None
    if pose is not None:
        uav = corridor.to_world(pose.lon_deg, pose.lat_deg, pose.alt_m)[0]
        pts = np.empty((0, 3))
        if perceived is not None:
            pts = (perceived.conductor_points_world if perceived.guidance_points_world is None
                   else perceived.guidance_points_world)
        hint = _travel_direction(corridor, uav, guided.direction)
        try:
            target = guided.guidance.next_target(pts, uav, hint)
        except ClearanceError as exc:          # a backend refusing its input: hold
            record["guidance_error"] = str(exc)
            target = None
    status = "none" if target is None else str(target.extra.get("status", "ok"))
    summary.guidance_status[status] = summary.guidance_status.get(status, 0) + 1
    record["guidance"] = status
    if target is not None and pose is not None and guided.keepout is not None:
        # the backend knows only the reconstructed conductors; the corridor knows them all
        ko = guided.keepout.enforce(target.position_world, uav, target.heading_world)
        summary.keepout_status[ko.status] = summary.keepout_status.get(ko.status, 0) + 1
        record["keepout"] = ko.as_dict()
        if ko.status != "clear":
            move = ko.position_world[:2] - uav[:2]
            step = float(move @ target.line_direction_world[:2]) if ko.status == "pushed" else 0.0
            target = dataclasses.replace(target, position_world=ko.position_world, step_m=step,
                                         extra=dict(target.extra, keepout=ko.as_dict()))
    if target is None or pose is None:
        if hasattr(source, "command"):
            source.command()                   # hold where the UAV is
    else:
        guided.link.send(target)
        summary.commands_sent += 1
        lon, lat, h = corridor.to_wgs84(target.position_world[None])[0]
        yaw = _true_yaw(corridor, target.position_world, target.heading_world)
        record.update(target_standoff_m=_num(target.standoff_m), step_m=_num(target.step_m),
                      target_min_distance_m=_num(target.extra.get("min_point_distance_3d_m", math.nan)))
        if hasattr(source, "command"):
            source.command(float(lat), float(lon), float(h), yaw)
    summary.keyframes.append(_jsonable(record))


def _truth_of(source, frame_ts_ns):
    for t in reversed(getattr(source, "truth", ())):
        if t.frame_ts_ns == frame_ts_ns:
            return t
    return None


def _travel_direction(corridor, uav_world, direction: float) -> np.ndarray | None:
    """(3,) the span's from -> to direction (times ``direction``) beside the UAV."""
    where = corridor.locate(np.asarray(uav_world, dtype=np.float64)[None])
    sid = where.span_id[0]
    if sid is None:
        return None
    d = corridor.span(sid).direction * float(direction)
    return np.array([d[0], d[1], 0.0])


def _true_yaw(corridor, position_world, heading_world) -> float:
    """Yaw clockwise from true north of a world-frame heading at a world point
    (the local CRS's grid north differs from true north by the meridian
    convergence, a degree or two in UTM)."""
    p = np.asarray(position_world, dtype=np.float64)
    h = np.asarray(heading_world, dtype=np.float64)
    geo = corridor.to_wgs84(np.vstack([p, p + 10.0 * np.array([h[0], h[1], 0.0])]))
    ned = geom.geodetic_to_ned_points(geo[0, 1], geo[0, 0], geo[0, 2], geo[1:, 1], geo[1:, 0], geo[1:, 2])[0]
    return math.atan2(float(ned[1]), float(ned[0]))


def _guidance_stats(summary: RunSummary) -> None:
    st = np.array([k["standoff_m"] for k in summary.keyframes if "standoff_m" in k], dtype=np.float64)
    he = np.array([k["heading_error_deg"] for k in summary.keyframes if "heading_error_deg" in k],
                  dtype=np.float64)
    if len(st):
        summary.standoff_m = {"median": float(np.median(st)), "p95": float(np.percentile(st, 95)),
                              "min": float(st.min()), "max": float(st.max()), "last": float(st[-1])}
        if math.isfinite(summary.standoff_target_m):
            err = np.abs(st - summary.standoff_target_m)
            summary.standoff_m.update(abs_error_median=float(np.median(err)),
                                      abs_error_max=float(err.max()))
    near = np.array([k["true_min_distance_m"] for k in summary.keyframes if "true_min_distance_m" in k],
                    dtype=np.float64)
    if len(near):
        summary.true_min_distance_m = float(np.nanmin(near))
    if len(he):
        a = np.abs(he)
        summary.heading_error_deg = {"median": float(np.median(he)), "abs_median": float(np.median(a)),
                                     "abs_p95": float(np.percentile(a, 95)), "abs_max": float(a.max())}


# --------------------------------------------------------------------------
# entry points
# --------------------------------------------------------------------------

def run_flight(flight_path, db_path, *, corridor_path=None, standard=None, voltage_kv=None,
               rule_profile=None, paced: bool = False, speed: float = 1.0, loops: int = 1,
               queue_size: int = DEFAULT_QUEUE_SIZE, pipeline=None,
               options: RunOptions = RunOptions()) -> RunSummary:
    """A recorded flight (paced: at its recorded rate; then stale frame sets
    are dropped when processing falls behind). loops: replay it this many
    times, re-stamped (long runs from a short flight). corridor_path:
    default the flight's corridor.yaml; standard, voltage_kv, rule_profile
    override it (:func:`resolve_rules`). pipeline, options: as
    :func:`run_source`."""
    flight_path = Path(flight_path)
    flight = open_flight(flight_path)
    cpath = Path(corridor_path) if corridor_path else flight_path / "corridor.yaml"
    if not cpath.exists():             # a device or folder: load_corridor names what it is
        raise RecordingError(f"{cpath}: no corridor model (give --corridor FILE)")
    corridor = load_corridor(cpath)
    ruleset = resolve_rules(corridor, standard, voltage_kv, rule_profile)
    source = RecordedFlightSource(flight, paced=paced, speed=speed, loops=loops)
    key = f"flight:{flight_path.resolve()}" + (f":loops{loops}" if loops > 1 else "")
    info = SourceInfo(run_key=key, label=str(flight_path), rig_path=flight_path / "rig.yaml",
                      extra_manifest={"flight": str(flight_path), "paced": paced, "speed": speed,
                                      "loops": loops},
                      drop_stale=paced, queue_size=queue_size)
    summary = run_source(source, corridor=corridor, corridor_path=cpath, ruleset=ruleset, db_path=db_path,
                         info=info, pipeline=pipeline, options=options)
    summary.flight = str(flight_path)
    return summary


def sim_guidance(profile: str, rig, corridor, ruleset, *, side: str, span_id: str | None = None,
                 direction: float = 1.0, link_name: str | None = None, guidance_name: str | None = None,
                 registry=None, keepout_allowance_m: float = DESIGN_ALLOWANCE_M,
                 min_line_width_px: float | None = MIN_LINE_WIDTH_PX) -> Guided:
    """Guidance and flight link of a closed-loop run flying ``profile``.

    ``survey``: the profile ``clearance plan`` computes from the rig's
    calibration and the corridor's section (standoff and height above the
    lowest conductor on the UAV's side; GeometricGuidance.from_profile);
    a rig that cannot fly it is a ClearanceError. ``published``: as
    published, the minimum standoff (20 m) from the nearest conductor at
    the conductors' mean height, wherever the lower pair then looks.
    Moves bounded by the RECOMMENDED_* limits of the guidance plugin. Every
    command also keeps the minimum distance (plus ``keepout_allowance_m``)
    from the corridor's design conductors (clearance_engine.judging.keepout).
    ``min_line_width_px``: the survey profile keeps the conductors at least
    this wide in the lower images (detection range); None: no range limit
    (perception that does not detect lines, e.g. the simulator's truth).
    """
    from clearance_engine.judging import plan as planlib
    from clearance_engine.plugins import geometric_guidance as gg

    if profile not in SIM_PROFILES:
        raise ClearanceError(f"unknown guidance profile '{profile}' (profiles: {', '.join(SIM_PROFILES)})")
    reg = registry or build_registry()
    bounds = {"max_step_m": gg.RECOMMENDED_MAX_STEP_M, "max_climb_m": gg.RECOMMENDED_MAX_CLIMB_M,
              "direction_smoothing": SIM_DIRECTION_SMOOTHING, "hint_weight": SIM_HINT_WEIGHT}
    desc = {"profile": profile, **bounds}
    if profile == "survey":
        section = planlib.section_from_corridor(corridor, span_id, side=side)
        diameter = planlib.span_conductor_diameter_m(corridor, span_id)
        pl = _plan(rig, ruleset, section, diameter, min_line_width_px)
        if not pl.feasible:
            raise ClearanceError(f"--profile survey: this rig cannot fly the survey profile: {pl.reason}")
        opts = {"standoff_m": float(pl.point.standoff_m), "vertical_offset_m": float(pl.point.height_m),
                "height_reference": "lowest", "min_distance_m": float(pl.min_distance_m), **bounds}
        desc.update(plan=pl.reason, standoff_m=pl.point.standoff_m, height_m=pl.point.height_m,
                    plan_tolerance_m=pl.point.tolerance_m, slant_range_m=pl.point.slant_range_m)
        target = float(pl.point.standoff_m)
    else:
        # The upper pair looks up (5 deg as published) through a narrow field
        # (about 8 deg at 25 mm): level with the conductors it would see
        # above them only, so fly low enough to centre them in its view.
        below = -gg.DEFAULT_STANDOFF_M * math.tan(_elevation_rad(rig, 0))
        opts = {"standoff_m": gg.DEFAULT_STANDOFF_M, "vertical_offset_m": below, **bounds}
        desc.update(standoff_m=gg.DEFAULT_STANDOFF_M, height_m=below)
        target = gg.DEFAULT_STANDOFF_M
    entry = reg.get_entry(bk.GUIDANCE, guidance_name)
    if entry.name == "geometric" or guidance_name == "geometric":
        guidance = reg.create(bk.GUIDANCE, entry.name, **opts)
    else:                                 # a third-party backend takes its own defaults
        guidance = reg.create(bk.GUIDANCE, entry.name)
    # the log link keeps a bounded history (memory stays flat on long runs)
    link_entry = reg.get_entry(bk.FLIGHT_LINK, link_name)
    link = (reg.create(bk.FLIGHT_LINK, link_entry.name, max_commands=1000) if link_entry.name == "log"
            else reg.create(bk.FLIGHT_LINK, link_entry.name))
    desc.update(guidance=entry.name, flight_link=link_entry.name, options=opts, direction=direction)
    keepout = None
    if corridor.conductors:
        min_distance = float(opts.get("min_distance_m", opts["standoff_m"]))
        keepout = DesignKeepout(corridor, min_distance, keepout_allowance_m, max_move_m=bounds["max_step_m"])
        desc.update(keepout={"min_distance_m": min_distance, "allowance_m": keepout_allowance_m})
    else:
        desc.update(keepout="none: the corridor has no design conductors")
    return Guided(guidance, link, direction, target, desc, keepout)


def _elevation_rad(rig, pair: int) -> float:
    """Elevation (+ up) of the left camera's optical axis of ``pair`` in the
    body frame (FRD: z down), from the rig calibration."""
    R_cam_imu = np.asarray(rig.cameras[2 * pair].T_cam_imu, dtype=np.float64)[:3, :3]
    axis = R_cam_imu[2]                      # optical axis (cam z) in the body frame
    return math.atan2(-axis[2], math.hypot(axis[0], axis[1]))


_PLANS: dict = {}
# The closed loop asks for a profile that survives a 2 m position error; a
# rig that has none within the detection range (the survey rig: 0.5 m, with
# the 26.8 mm conductors at most 32.7 m away) flies the most tolerant one it
# has, down to SIM_MIN_TOLERANCE_M. A position error beyond the tolerance
# costs coverage (unverified), never a false safe.
SIM_PLAN_TOLERANCE_M = 2.0
SIM_MIN_TOLERANCE_M = 0.5
# Each frame set sees 10-15 m of conductor; its plan axis wobbles by a few
# degrees (one key frame measured 9.9 deg off without smoothing).
SIM_DIRECTION_SMOOTHING = 0.5
# The line direction leans half on the span's tower-to-tower direction (the
# measured heading error was up to 4.5 deg survey / 7.3 deg published on
# the reconstructed axis alone).
SIM_HINT_WEIGHT = 0.5


def _plan(rig, ruleset, section, diameter_m: float, min_line_width_px: float | None):
    """The most tolerant survey profile (SIM_PLAN_TOLERANCE_M down to
    SIM_MIN_TOLERANCE_M) with the conductors (``diameter_m``) within the
    lower pair's detection range; remembered per (rig calibration, rule
    table, section) in this process: a pure function of them, and a few
    seconds of search."""
    from clearance_engine.judging import plan as planlib

    cams = tuple((c.name, c.model, tuple(c.intrinsics), tuple(c.distortion_coeffs), tuple(c.resolution),
                  np.asarray(c.T_cam_imu).tobytes()) for c in rig.cameras)
    key = (cams, ruleset.id, np.asarray(section).tobytes(), float(diameter_m), min_line_width_px)
    if key not in _PLANS:
        if len(_PLANS) > 8:
            _PLANS.clear()
        reach = (math.inf if min_line_width_px is None
                 else planlib.detection_range_m(rig, 1, diameter_m, min_line_width_px))
        params = planlib.PlanParams(tolerance_m=SIM_PLAN_TOLERANCE_M, max_range_m=reach)
        pl = planlib.plan_profile(rig, ruleset, section=section, params=params)
        if not pl.feasible and math.isfinite(pl.best_tolerance_m) and pl.best_tolerance_m >= SIM_MIN_TOLERANCE_M:
            params = dataclasses.replace(params, tolerance_m=pl.best_tolerance_m)
            pl = planlib.plan_profile(rig, ruleset, section=section, params=params)
        _PLANS[key] = pl
    return _PLANS[key]


@dataclass(frozen=True)
class SimOptions:
    """The closed-loop flight of :func:`run_sim` (``onboard run --source
    sim``'s options): the scene and its seed, the guidance profile
    (SIM_PROFILES), key frames to fly, the cameras' image scale, flight
    time between key frames (s), the way along the span (+1: from -> to,
    -1: back), the flight link and guidance backends (None: the defaults),
    and min_line_width_px (see :func:`sim_guidance`)."""

    scene: str = "farmland"
    seed: int = 0
    profile: str = "survey"
    keyframes: int = 10
    scale: float = 1.0
    dt_s: float = 5.0
    direction: float = 1.0
    link_name: str | None = None
    guidance_name: str | None = None
    min_line_width_px: float | None = MIN_LINE_WIDTH_PX


def run_sim(db_path, sim: SimOptions = SimOptions(), *, make_pipeline=None,
            options: RunOptions = RunOptions()) -> RunSummary:
    """The closed loop: the simulator flies where the guidance commands.

    make_pipeline: ``make_pipeline(source, corridor) -> pipeline`` instead of
    the perception chain (tests: perception from the simulator's truth);
    options: as :func:`run_source`."""
    from clearance_engine.fixtures import sim as simlib
    from clearance_engine.geo.recording import write_rig

    scene, seed, profile, keyframes, scale, dt_s = (sim.scene, sim.seed, sim.profile, sim.keyframes,
                                                     sim.scale, sim.dt_s)
    if profile not in SIM_PROFILES:
        raise ClearanceError(f"unknown profile '{profile}' (profiles: {', '.join(SIM_PROFILES)})")
    source = SimSource.from_scene(scene, seed=seed, profile=profile, scale=scale, keyframes=keyframes,
                                  dt_s=dt_s)
    world = source.sim.world
    with tempfile.TemporaryDirectory(prefix="clearance-sim-") as tmp:
        # the simulated corridor and rig, as a flight folder would carry them
        cpath, rpath = Path(tmp) / "corridor.yaml", Path(tmp) / "rig.yaml"
        cpath.write_text(simlib._corridor_yaml(world), encoding="utf-8")
        write_rig(source.rig, rpath)
        corridor = load_corridor(cpath)
        ruleset = resolve_rules(corridor)
        reg = build_registry()
        guided = sim_guidance(profile, source.rig, corridor, ruleset,
                              side="right" if world.flight_side > 0 else "left", span_id=world.flight_span,
                              direction=sim.direction, link_name=sim.link_name,
                              guidance_name=sim.guidance_name, registry=reg,
                              min_line_width_px=sim.min_line_width_px)
        key = None        # every closed-loop flight is a run of its own (it cannot be resumed)
        pipeline = None if make_pipeline is None else make_pipeline(source, corridor)
        label = f"sim {scene} seed {seed} profile {profile} scale {scale:g}"
        info = SourceInfo(run_key=key, label=label, rig_path=rpath, drop_stale=False, queue_size=1,
                          extra_manifest={"sim": {"scene": scene, "seed": seed, "profile": profile,
                                                  "keyframes": keyframes, "scale": scale, "dt_s": dt_s,
                                                  "corridor_sha256": _sha256(cpath)}})
        return run_source(source, corridor=corridor, corridor_path=cpath, ruleset=ruleset, db_path=db_path,
                          info=info, pipeline=pipeline, options=options, guided=guided)


def _stats(values) -> dict[str, float]:
    if not len(values):
        return {"median": float("nan"), "p95": float("nan")}
    v = np.asarray(values, dtype=np.float64)
    return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95))}


def _num(x):
    return None if x is None else json_number(float(x))


_jsonable = json_value          # the one JSON helper (clearance_engine.arrays)
