"""Run a recorded flight through perception and the engine into a findings store.

``run_flight`` is what ``clearance onboard run --source FLIGHT`` does: open the
flight, take the corridor (its corridor.yaml, else a given file) and the rule
table (corridor, else flags, else a clear error), resolve the backends once,
then per frame set: perceive, judge, track, commit (one transaction). A
degraded frame set is stored with its reason and the run goes on.
"""
from __future__ import annotations

import dataclasses
import hashlib
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from clearance_engine import __version__
from clearance_engine.corridor import load_corridor
from clearance_engine.engine import Engine
from clearance_engine.errors import ClearanceError, RecordingError
from clearance_engine.judge import JudgeParams
from clearance_engine.pluginmanager import build_registry, get_plugin_manager, list_plugins
from clearance_engine.records import STATUSES
from clearance_engine.rules import load_ruleset
from clearance_engine.store import FindingsStore, RunManifest
from clearance_engine.tracker import SpanTracker

from .flight import open_flight
from .pipeline import STAGES, Pipeline, PipelineConfig
from .sources import RecordedFlightSource


@dataclass
class RunSummary:
    """What a run did. Latencies in seconds per stage: median and 95th percentile."""

    flight: str
    db_path: str
    rules_id: str
    frame_sets_read: int = 0
    judged: int = 0
    degraded: dict[str, int] = field(default_factory=dict)
    measurements: int = 0
    status_counts: dict[str, int] = field(default_factory=lambda: {s: 0 for s in STATUSES})
    stage_latency_s: dict[str, dict[str, float]] = field(default_factory=dict)
    total_latency_s: dict[str, float] = field(default_factory=dict)
    skipped_already_stored: int = 0   # frame sets committed by an earlier (interrupted) run
    violations_suspected: int = 0
    violations_confirmed: int = 0
    lines_seen_median: float = 0.0


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else ""


def resolve_rules(corridor, standard=None, voltage_kv=None, rule_profile=None):
    """Standard, profile and voltage: from the corridor, else the flags, else an error."""
    std = corridor.standard or standard
    volt = corridor.voltage_kv or voltage_kv
    prof = corridor.profile if corridor.profile is not None else rule_profile
    if not std or not volt:
        raise ClearanceError("no rule table: the corridor names no standard/voltage; "
                             "give --standard and --voltage")
    return load_ruleset(std, float(volt), prof)


def run_flight(flight_path, db_path, *, corridor_path=None, standard=None, voltage_kv=None,
               rule_profile=None, config: PipelineConfig = PipelineConfig(),
               confirm_frames: int = 2, progress=None) -> RunSummary:
    flight_path = Path(flight_path)
    flight = open_flight(flight_path)
    cpath = Path(corridor_path) if corridor_path else flight_path / "corridor.yaml"
    if not cpath.is_file():
        raise RecordingError(f"{cpath}: no corridor model (give --corridor FILE)")
    corridor = load_corridor(cpath)
    ruleset = resolve_rules(corridor, standard, voltage_kv, rule_profile)
    pm = get_plugin_manager()
    pipeline = Pipeline(flight.rig, corridor, config, registry=build_registry(pm))
    plugins = tuple((p["name"], str(p.get("version") or "")) for p in list_plugins(pm))
    manifest = RunManifest.for_ruleset(
        ruleset, plugins=plugins, corridor_line_id=corridor.line_id, corridor_path=str(cpath),
        corridor_sha256=_sha256(cpath), local_crs=corridor.crs_local, software_version=__version__,
        rig_path=str(flight_path / "rig.yaml"), rig_sha256=_sha256(flight_path / "rig.yaml"),
        extra={"flight": str(flight_path), "judge_params": dataclasses.asdict(JudgeParams()),
               "pipeline": _jsonable(dataclasses.asdict(config))},
    )
    summary = RunSummary(flight=str(flight_path), db_path=str(db_path), rules_id=ruleset.id)
    stage_times = {s: [] for s in STAGES}
    totals, lines = [], []
    with FindingsStore(db_path) as store:
        run_id = store.open_run(manifest, run_key=f"flight:{flight_path.resolve()}")
        tracker = SpanTracker(confirm_frames=confirm_frames)
        # Resume: frames an interrupted run committed stay as they are.
        tracker.restore(store.load_tracks(run_id))
        done = {int(f["frame_ts"]) for f in store.frames(run_id)}
        engine = Engine(corridor, ruleset, store=store, run_id=run_id, hook=pm.hook, tracker=tracker)
        pm.hook.clearance_on_run_start(manifest=manifest.to_dict())
        with RecordedFlightSource(flight) as source:
            for fs in source:
                summary.frame_sets_read += 1
                if int(fs.frame_ts_ns) in done:
                    summary.skipped_already_stored += 1
                    continue
                t_start = time.perf_counter()
                reason = fs.degraded
                perceived = None
                if reason is None:
                    try:
                        perceived = pipeline.perceive(fs)
                    except ClearanceError as exc:
                        reason = f"perception: {exc}"
                if perceived is None:
                    key = reason.split(":")[0]
                    summary.degraded[key] = summary.degraded.get(key, 0) + 1
                    engine.record_degraded(fs.frame_ts_ns, reason)
                    continue
                t0 = time.perf_counter()
                result = engine.process(
                    perceived.frame_ts, perceived.conductor_points_world,
                    perceived.ground_points_world, perceived.ground_labels,
                    observed_depth_m=perceived.observed_depth_m,
                    conductor_id=perceived.conductor_id,
                    column_reaches_surface=perceived.column_reaches_surface)
                perceived.timings_s["judge"] = time.perf_counter() - t0
                for s in STAGES:
                    stage_times[s].append(perceived.timings_s.get(s, 0.0))
                totals.append(time.perf_counter() - t_start)
                lines.append(perceived.lines_seen)
                summary.judged += 1
                summary.measurements += len(result.judgement)
                for s, n in result.judgement.counts().items():
                    summary.status_counts[s] += n
                if progress is not None:
                    progress(fs.frame_ts_ns, result, perceived)
        tracks = engine.tracker.tracks
        summary.violations_confirmed = sum(t.status == "confirmed" for t in tracks)
        summary.violations_suspected = sum(t.status != "confirmed" for t in tracks)
        pm.hook.clearance_on_run_end(summary=dataclasses.asdict(summary))
    summary.stage_latency_s = {s: _stats(v) for s, v in stage_times.items()}
    summary.total_latency_s = _stats(totals)
    summary.lines_seen_median = float(np.median(lines)) if lines else 0.0
    return summary


def _stats(values) -> dict[str, float]:
    if not values:
        return {"median": float("nan"), "p95": float("nan")}
    v = np.asarray(values, dtype=np.float64)
    return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95))}


def _jsonable(value):
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value
