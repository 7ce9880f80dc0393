"""Re-judge stored measurements against another rule table, without re-flying.

What was measured (clearance, observed depth, class below, span, chainage)
stays as stored; only threshold, margin and status are recomputed with the
new RuleSet, by the judge's own status rule (``judge.decide_status``), into a
NEW judgement set. Violation tracks of the new set are rebuilt frame by frame
with ``tracker.SpanTracker`` from the re-judged measurements, so the set is
complete on its own (exports and the report read it like the live set).

Design clearances (issue 23) are measured geometry too: the base set's
``design_clearance_m`` (the conductor moved to the base table's design
condition) is carried over as it is, and judged against the new thresholds
(``analysis.design.design_status``); a table with another design condition
needs a new run with its conditions to move the conductors again. Tracks
found only at the design condition are rebuilt like the others, every track
is graded by the new table's grading, fall-in findings are re-judged
with the new table's margin (their height and distance stay), and
wind-swing findings against its wind_swing rows (their swung clearances
stay: a table with another design wind needs a new run to swing the
conductors again).

The span area type (residential, ...) picks the conductor-to-ground rule of
class "other"; it is not stored per measurement, so it comes from the
corridor model (the run manifest's corridor_path, or one given), or from one
area given for every span.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import records
from ..analysis.design import design_status
from ..analysis.grading import DEFAULT_GRADING
from ..errors import CorridorError, StoreError
from ..judging.engine import forecast_mask, forecast_rows, grade_track, with_design_rows
from ..judging.judge import decide_status
from ..judging.tracker import SpanTracker
from ..records import DEFAULT_AREA, STATUSES, VIOLATION, FrameJudgement
from ..rules import RuleSet
from .store import FindingsStore


@dataclass
class RejudgeResult:
    """What a re-judge wrote and what changed against the base set.

    judgement_set:   id of the new set; base_set: the set compared against.
    transitions:     {(old_status, new_status): count} over every measurement.
    new_violations:  measurements that are violations now and were not (dicts
                     as FindingsStore.measurements, with old_status added).
    cleared:         measurements that were violations and are not now
                     (with new_status and old_status).
    tracks_added / tracks_removed: track ids in the new set and not the base,
                     and the reverse; tracks: the new set's track count.
    """

    judgement_set: int
    base_set: int
    rules_id: str
    base_rules_id: str
    counts: dict[str, int]
    base_counts: dict[str, int]
    transitions: dict[tuple[str, str], int] = field(default_factory=dict)
    new_violations: list[dict] = field(default_factory=list)
    cleared: list[dict] = field(default_factory=list)
    tracks_added: list[str] = field(default_factory=list)
    tracks_removed: list[str] = field(default_factory=list)
    tracks: int = 0

    def to_dict(self) -> dict:
        def clean(m):
            return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in m.items()}
        return {
            "judgement_set": self.judgement_set, "base_set": self.base_set,
            "rules": self.rules_id, "base_rules": self.base_rules_id,
            "counts": self.counts, "base_counts": self.base_counts,
            "transitions": [{"from": a, "to": b, "measurements": n}
                            for (a, b), n in sorted(self.transitions.items())],
            "new_violations": [clean(m) for m in self.new_violations],
            "cleared": [clean(m) for m in self.cleared],
            "tracks_added": self.tracks_added, "tracks_removed": self.tracks_removed,
            "tracks": self.tracks,
        }


def rule_columns(ruleset: RuleSet, ground_class, area) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """threshold_m, margin_m, max_vertical_m (each (N,) float64 m, NaN where no rule)
    for ground_class (N,) object (str or None) and area (N,) object of records.AREAS."""
    n = len(ground_class)
    thr, mar, mv = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
    cache: dict[tuple, tuple[float, float, float]] = {}
    for i in range(n):
        key = (ground_class[i], area[i])
        if key not in cache:
            cls, ar = key
            rule = None if cls is None else ruleset.rule_for(str(cls), "vertical", ar)
            top = ruleset.max_vertical_m(ar)
            cache[key] = (np.nan if rule is None else rule.min_distance_m,
                          np.nan if rule is None else rule.warning_margin_m,
                          np.nan if top is None else float(top))
        thr[i], mar[i], mv[i] = cache[key]
    return thr, mar, mv


def _areas(store: FindingsStore, rows: list[dict], *, corridor=None, area: str | None = None,
           corridor_path: str | Path | None = None) -> np.ndarray:
    """(N,) object area per row: from one area, a corridor, or the runs' manifests."""
    n = len(rows)
    if area is not None:
        if area not in records.AREAS:
            raise CorridorError(f"area '{area}' is not one of {', '.join(records.AREAS)}")
        return np.full(n, area, dtype=object)
    span_ids = np.array([r["span_id"] for r in rows], dtype=object)
    if corridor is None and corridor_path is not None:
        from ..geo.corridor import load_corridor
        corridor = load_corridor(corridor_path)
    if corridor is not None:
        return corridor.area_of(span_ids)
    out = np.full(n, DEFAULT_AREA, dtype=object)
    by_run: dict[int, list[int]] = {}
    for i, r in enumerate(rows):
        by_run.setdefault(int(r["run_id"]), []).append(i)
    from .corridors import corridor_of_run
    for run_id, idx in by_run.items():
        c, why = corridor_of_run(store, run_id)
        if c is None:
            raise CorridorError(
                f"run {run_id}: {why}; the span areas pick the conductor-to-ground rule: "
                "give the corridor file (--corridor) or one area for every span (--area)")
        out[idx] = c.area_of(span_ids[idx])
    return out


def rejudge(store: FindingsStore, ruleset: RuleSet, *, base_set: int | None = None,
            corridor=None, corridor_path: str | Path | None = None, area: str | None = None,
            tracker_factory=SpanTracker, note: str | None = None,
            require_column_to_surface: bool | None = None) -> RejudgeResult:
    """Judge the measurements of ``base_set`` (default: the latest set) against
    ``ruleset`` into a new judgement set; rebuild its tracks; diff against the base.

    corridor / corridor_path / area: where the span areas come from (see the
    module docstring); default: each run manifest's corridor_path.
    tracker_factory: () -> SpanTracker-like (``update(FrameJudgement)``,
    ``tracks``), one per run.
    require_column_to_surface: the judge's "covered" test (judge.JudgeParams);
    None: as the first run manifest's ``extra["judge_params"]`` records it,
    else True (the judge's default, the stricter choice).
    """
    base = store.latest_judgement_set() if base_set is None else int(base_set)
    if base is None:
        raise StoreError(f"{store.path}: no judged measurements to re-judge (no run recorded)")
    base_rules = store.judgement_set_rules(base)
    rows = store.measurements(judgement_set=base)
    areas = _areas(store, rows, corridor=corridor, corridor_path=corridor_path, area=area)
    n = len(rows)

    cols = {name: np.array([r[name] for r in rows], dtype=np.float64)
            for name in ("x", "y", "z", "chainage_m", "ground_alt_m", "clearance_m",
                         "observed_depth_m", "design_clearance_m")}

    def col(name):
        return cols[name]

    if require_column_to_surface is None:
        runs = store.runs()
        params = store.manifest(runs[0]["id"]).extra.get("judge_params", {}) if runs else {}
        require_column_to_surface = bool(params.get("require_column_to_surface", True))
    cls = np.array([r["ground_class"] for r in rows], dtype=object)
    thr, mar, mv = rule_columns(ruleset, cls, areas)
    status = decide_status(col("clearance_m"), thr, mar, col("observed_depth_m"), mv,
                           require_column_to_surface=require_column_to_surface)
    pts = np.column_stack([col("x"), col("y"), col("z")]) if n else np.empty((0, 3))
    status[~np.isfinite(pts).all(axis=1)] = records.UNVERIFIED  # as the judge: no point, no claim

    jset = store.new_judgement_set(
        ruleset.id,
        note=note or f"re-judge of set {base} ({base_rules}); rule file sha256 {ruleset.file_sha256}")
    ids = np.array([r["measurement_id"] for r in rows], dtype=np.int64)
    design_c = col("design_clearance_m")
    drop = col("clearance_m") - design_c
    # a stored design clearance without a surface (NaN clearance) has no drop to carry: no design claim
    dstatus = design_status(status, col("clearance_m"), design_c, thr, mar, col("observed_depth_m"), drop,
                            np.where(np.isfinite(thr), thr + np.nan_to_num(mar), mv)) if n \
        else np.array([], dtype=object)
    store.write_judgements(jset, ids, thr, mar, status.astype(str) if n else np.array([], dtype=str),
                           design_clearance_m=design_c if n else None, design_status=dstatus if n else None)

    judged = {"points_world": pts, "ground_class": cls, "threshold_m": thr, "margin_m": mar, "status": status,
              "design_clearance_m": design_c, "design_status": dstatus}
    _rebuild_tracks(store, ruleset, jset, rows, cols, judged, tracker_factory)
    _carry_partial_tracks(store, ruleset, base, jset, rows, areas)
    _carry_fall_in(store, ruleset, base, jset)
    _carry_wind_swing(store, ruleset, base, jset)

    return diff_sets(store, base, jset)


class TreeGrowth:
    """The growth rate of each tree measurement and track (issue 23 point 7):
    measured where the store (a line archive) has the tree's obstacle in two
    or more surveys (``fleet.history.measured_growth``: minus its change of
    minimum clearance per year; matched by span and plan position within
    ``link_m`` of the obstacle's points), else the rule table's class rate.
    """

    def __init__(self, store: FindingsStore, ruleset: RuleSet, rows: list[dict], points_world: np.ndarray,
                 link_m: float = 2.0):
        from ..fleet.history import measured_growth  # lazily: fleet is above audit

        self.link_m = float(link_m)
        self.rule_m_per_year = float(ruleset.growth_rate("tree")[0])
        self.measured = [o for o in measured_growth(store, link_m=link_m) if o["ground_class"] == "tree"]
        n = len(rows)
        self.rate_rows = np.full(n, self.rule_m_per_year)     # (N,) m/year per measurement row
        self.measured_rows = np.zeros(n, dtype=bool)
        if not (self.measured and n):
            return
        span = np.array([r["span_id"] for r in rows], dtype=object)
        tree = np.array([r["ground_class"] == "tree" for r in rows])
        for o in self.measured:
            idx = np.flatnonzero(tree & (span == o["span_id"]))
            near = idx[_plan_distance(points_world[idx, :2], o["points_xy"]) <= self.link_m]
            self.rate_rows[near] = o["rate_m_per_year"]
            self.measured_rows[near] = True

    def of_track(self, track) -> tuple[float, str] | None:
        """(m/year, "measured") for a tree track on a measured obstacle, else
        None (grade_track then takes the table's rate, source "rule")."""
        if records.split_condition(track.ground_class)[0] != "tree":
            return None
        p = np.asarray(track.point_world, dtype=np.float64)[None, :2]
        if not np.isfinite(p).all():
            return None
        best = None
        for o in self.measured:
            if o["span_id"] == track.span_id:
                d = float(_plan_distance(p, o["points_xy"])[0])
                if d <= self.link_m and (best is None or d < best[0]):
                    best = (d, o["rate_m_per_year"])
        return None if best is None else (best[1], "measured")


def _plan_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) plan distance (m) from each point of a (N, 2) to the nearest of b (K, 2); inf for no b."""
    out = np.full(len(a), np.inf)
    if not len(b):
        return out
    for k in range(0, len(a), 256):
        d2 = ((a[k:k + 256, None, :] - b[None, :, :]) ** 2).sum(axis=2)
        out[k:k + 256] = np.sqrt(d2.min(axis=1))
    return out


def _rebuild_tracks(store: FindingsStore, ruleset: RuleSet, jset: int, rows: list[dict], cols: dict,
                    judged: dict, tracker_factory) -> None:
    """Violation tracks and the growth forecast's trees (``tree@forecast``, as
    the live engine makes them) of the new set: each run's frames replayed in
    time order through fresh trackers, every track graded, trees at their
    measured growth rate where the archive has one (``TreeGrowth``)."""
    grading = getattr(ruleset, "grading", None) or DEFAULT_GRADING
    growth = TreeGrowth(store, ruleset, rows, judged["points_world"])
    by_frame: dict[tuple[int, int], list[int]] = {}
    for i, r in enumerate(rows):
        by_frame.setdefault((int(r["run_id"]), int(r["frame_ts"])), []).append(i)
    trackers: dict[int, tuple] = {}
    for (run_id, ts), idx in sorted(by_frame.items()):
        idx = np.asarray(idx)
        if run_id not in trackers:
            trackers[run_id] = (tracker_factory(), tracker_factory())
        tracker, forecast = trackers[run_id]
        j = FrameJudgement(
            frame_ts=ts, conductor_id=np.array([rows[i]["conductor_id"] for i in idx], dtype=object),
            span_id=np.array([rows[i]["span_id"] for i in idx], dtype=object),
            chainage_m=cols["chainage_m"][idx], ground_alt_m=cols["ground_alt_m"][idx],
            clearance_m=cols["clearance_m"][idx], observed_depth_m=cols["observed_depth_m"][idx],
            rules_id=ruleset.id, **{k: v[idx] for k, v in judged.items()})
        tracker.update(with_design_rows(j))
        forecast.update(forecast_rows(j, forecast_mask(j, growth.rate_rows[idx], grading.forecast_years)))
    for run_id, (tracker, forecast) in trackers.items():
        tracks = [*tracker.tracks, *forecast.tracks]
        for t in tracks:
            grade_track(t, ruleset, grading, growth.of_track(t))
        if tracks:
            store.write_tracks(jset, run_id, tracks)


def _carry_fall_in(store: FindingsStore, ruleset: RuleSet, base: int, jset: int) -> None:
    """Fall-in findings of the base set with the new table's margin: height
    and distance are measured, the margin is the table's; those still at
    risk are written into the new set."""
    from ..analysis.fallin import FallInFinding, margin_for
    from ..analysis.grading import fall_in_risk

    spec = getattr(ruleset, "fall_in", None) or {"classes": ["tree"], "margin_check": "wind_swing"}
    margin, _ = margin_for(ruleset, "tree", spec["margin_check"])
    if margin is None or "tree" not in spec["classes"]:
        return
    by_run: dict[int, list] = {}
    for f in store.fall_in(judgement_set=base):
        risk = fall_in_risk(f["tree_height_m"], f["horizontal_distance_m"], margin)
        if risk.at_risk:
            by_run.setdefault(int(f["run_id"]), []).append(FallInFinding(
                id=f["tracker_id"], span_id=f["span_id"], chainage_m=f["chainage_m"],
                conductor_id=f["conductor_id"], point_world=f["point_world"], tree_height_m=f["tree_height_m"],
                horizontal_distance_m=f["horizontal_distance_m"], margin_m=margin, excess_m=risk.excess_m,
                first_ts=f["first_ts"], last_ts=f["last_ts"], frames=f["frames"]))
    for run_id, findings in by_run.items():
        store.write_fall_in(jset, run_id, findings)


def _carry_wind_swing(store: FindingsStore, ruleset: RuleSet, base: int, jset: int) -> None:
    """Wind-swing findings of the base set judged against the new table's
    wind_swing rows: the swung geometry (clearances, blowout, design wind)
    is measured and stays; required distance, margin, status and grade are
    the new table's. A finding that passes the new row, or whose class has
    none, is not carried (no finding, not "safe")."""
    from ..analysis.grading import DEFAULT_GRADING
    from ..analysis.windswing import finding_from_row, judged

    grading = getattr(ruleset, "grading", None) or DEFAULT_GRADING
    by_run: dict[int, list] = {}
    for f in store.wind_swing(judgement_set=base):
        rule = ruleset.rule_for(f["ground_class"], "wind_swing")
        if rule is None:
            continue
        status, grade = judged(f["clearance_3d_m"], rule.min_distance_m, rule.warning_margin_m, grading)
        if status is not None:
            by_run.setdefault(int(f["run_id"]), []).append(finding_from_row(
                f, required_m=rule.min_distance_m, margin_m=rule.warning_margin_m, status=status, grade=grade))
    for run_id, findings in by_run.items():
        store.write_wind_swing(jset, run_id, findings)


def _carry_partial_tracks(store: FindingsStore, ruleset: RuleSet, base: int, jset: int, rows, areas) -> None:
    """Obstacles seen only in part have no measurement to re-judge: their
    tracks are carried into the new set with the new table's reach of their
    class (the widest over the span's areas); a class the new table has no
    rule for is dropped."""
    from ..judging.partial import rule_reach

    span_areas: dict = {}
    for r, a in zip(rows, areas):
        span_areas.setdefault(r["span_id"], set()).add(a)
    for run_id in sorted({int(r["run_id"]) for r in rows}):
        keep = []
        for t in store.load_tracks(run_id, base):
            if not t.seen_in_part:
                continue
            names = sorted(span_areas.get(t.span_id) or {DEFAULT_AREA})
            reach = rule_reach(ruleset, [t.ground_class], names)
            if np.isfinite(reach).any():
                t.threshold_m = float(np.nanmax(reach))
                keep.append(t)
        if keep:
            store.write_tracks(jset, run_id, keep)


def diff_sets(store: FindingsStore, base_set: int, judgement_set: int) -> RejudgeResult:
    """What changed from ``base_set`` to ``judgement_set`` (measurements judged in both)."""
    old = {m["measurement_id"]: m for m in store.measurements(judgement_set=base_set)}
    new = store.measurements(judgement_set=judgement_set)
    trans: Counter = Counter()
    added, cleared = [], []
    for m in new:
        o = old.get(m["measurement_id"])
        if o is None:
            continue
        a, b = o["status"], m["status"]
        trans[(a, b)] += 1
        if b == VIOLATION and a != VIOLATION:
            added.append({**m, "old_status": a, "old_threshold_m": o["threshold_m"]})
        elif a == VIOLATION and b != VIOLATION:
            cleared.append({**m, "new_status": b, "old_status": a, "old_threshold_m": o["threshold_m"]})
    counts, _ = store.status_counts(judgement_set)
    base_counts, _ = store.status_counts(base_set)
    old_tracks = {t["id"] for t in store.tracks(judgement_set=base_set)}
    new_tracks = [t["id"] for t in store.tracks(judgement_set=judgement_set)]
    return RejudgeResult(
        judgement_set=int(judgement_set), base_set=int(base_set),
        rules_id=store.judgement_set_rules(judgement_set),
        base_rules_id=store.judgement_set_rules(base_set), counts=counts, base_counts=base_counts,
        transitions=dict(trans), new_violations=added, cleared=cleared,
        tracks_added=[t for t in new_tracks if t not in old_tracks],
        tracks_removed=sorted(old_tracks - set(new_tracks)), tracks=len(new_tracks))


def format_result(result: RejudgeResult, *, limit: int = 20) -> str:
    """The text ``clearance audit rejudge`` prints."""
    lines = [f"judgement set {result.judgement_set}: rules {result.rules_id}",
             f"compared with set {result.base_set}: rules {result.base_rules_id}"]
    lines.append("measurements: " + "  ".join(
        f"{s} {result.base_counts.get(s, 0)} -> {result.counts.get(s, 0)}" for s in STATUSES))
    changed = {k: v for k, v in result.transitions.items() if k[0] != k[1]}
    if not changed:
        lines.append("no measurement changed status")
    for (a, b), n in sorted(changed.items()):
        lines.append(f"  {a} -> {b}: {n}")
    lines.append(f"new violations: {len(result.new_violations)}")
    for m in result.new_violations[:limit]:
        lines.append("  " + _line(m, m["old_status"]))
    if len(result.new_violations) > limit:
        lines.append(f"  ... {len(result.new_violations) - limit} more")
    lines.append(f"cleared violations: {len(result.cleared)}")
    for m in result.cleared[:limit]:
        lines.append("  " + _line(m, m["new_status"]))
    if len(result.cleared) > limit:
        lines.append(f"  ... {len(result.cleared) - limit} more")
    lines.append(f"tracks: {result.tracks} in the new set; new {', '.join(result.tracks_added) or '-'}; "
                 f"gone {', '.join(result.tracks_removed) or '-'}")
    return "\n".join(lines)


def _f(v) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.2f} m"


def _line(m: dict, other: str) -> str:
    return (f"measurement {m['measurement_id']}  {m.get('ground_class') or '-'}  span "
            f"{m.get('span_id') or '-'} @ {_f(m['chainage_m'])}  clearance {_f(m['clearance_m'])}  "
            f"threshold {_f(m.get('old_threshold_m'))} -> {_f(m['threshold_m'])}  "
            f"({'was' if m['status'] == VIOLATION else 'now'} {other})  ts {m['frame_ts']}")


__all__ = ["RejudgeResult", "rejudge", "diff_sets", "rule_columns", "format_result"]
