"""The per-frame engine: locate, judge, track, store, notify.

Perception (plugins) turns images into points; this module takes the points
of one frame set in world coordinates and does everything that follows,
with no torch and no cv2. The onboard runner and ``clearance demo`` both
drive it.
"""
from __future__ import annotations

import base64
import dataclasses
import json
import math
from dataclasses import dataclass, field, fields

import numpy as np

from ..analysis import fallin, windswing
from ..analysis.design import DesignModel, design_model, design_status, states_of
from ..analysis.grading import DEFAULT_GRADING, years_to_violation
from ..arrays import check_shape
from ..errors import StoreError
from ..records import (
    DESIGN,
    FORECAST,
    GROUND_CLASSES,
    VIOLATION,
    FrameEvidence,
    FrameJudgement,
    Track,
    split_condition,
    with_condition,
)
from .judge import JudgeParams, judge_frame
from .partial import PartialObstacle, PartialParams, find_partial_obstacles
from .tracker import SpanTracker


@dataclass
class FrameResult:
    judgement: FrameJudgement
    touched_tracks: list[Track]
    newly_confirmed: list[Track]
    partial: list[PartialObstacle] = field(default_factory=list)   # seen only in part
    fall_in: list = field(default_factory=list)    # analysis.fallin.FallInFinding touched
    wind_swing: list = field(default_factory=list)   # analysis.windswing.WindSwingFinding touched
    wind_observed: list = field(default_factory=list)   # (span, side, bin, reach_m, need_m) side bands seen


# ground label -> class name, the last entry for a label outside GROUND_CLASSES
_CLASS_NAMES = np.array([*GROUND_CLASSES, None], dtype=object)


@dataclass
class Engine:
    """Judges frame sets against one corridor and one rule table.

    corridor: clearance_engine.geo.corridor.Corridor (spans, chainage, areas).
    ruleset:  clearance_engine.rules.RuleSet for the corridor's voltage.
    store:    optional FindingsStore; ``run_id`` from ``store.open_run``.
    hook:     optional pluggy hook relay (``pm.hook``) for observers.
    """

    corridor: object
    ruleset: object
    store: object | None = None
    run_id: int | None = None
    hook: object | None = None
    tracker: SpanTracker = field(default_factory=SpanTracker)
    judge_params: JudgeParams = field(default_factory=JudgeParams)
    partial_params: PartialParams = field(default_factory=PartialParams)
    # extra_state(): what else judges the next frame set (the runner's: fusion
    # memory, corridor check), stored with every frame set (exact resume)
    extra_state: object | None = None
    last_state_bytes: bytes | None = None     # the state last committed
    # analysis.design.DesignModel: moves each point to the rule's design
    # condition; None -> one without survey conditions (design clearances
    # null, the reason stored with the run)
    design: DesignModel | None = None

    def __post_init__(self):
        if self.design is None:
            self.design = design_model(self.corridor, None)
        self.grading = getattr(self.ruleset, "grading", None) or DEFAULT_GRADING
        spec = getattr(self.ruleset, "fall_in", None) or {"classes": ["tree"], "margin_check": "wind_swing"}
        # fall-in: (class, label index, margin m) per class the table can judge
        self.fall_in_classes = []
        self.fall_in_notes = []
        for cls in spec["classes"]:
            margin, why = fallin.margin_for(self.ruleset, cls, spec["margin_check"])
            if margin is None or cls not in GROUND_CLASSES:
                self.fall_in_notes.append(why if margin is None else f"'{cls}' is not a perceived ground class")
                continue
            self.fall_in_classes.append((cls, GROUND_CLASSES.index(cls), margin))
        self.fall_in = fallin.FallInTracker()
        # wind swing: the edge conductors at the design wind, judged against the wind_swing rows
        self.wind = windswing.wind_swing_model(self.corridor, self.ruleset, self.design)
        self.wind_rules = windswing.wind_swing_rules(self.ruleset, GROUND_CLASSES)
        self.wind_swing = windswing.WindSwingTracker(self.grading)
        self.forecast_tracker = SpanTracker(confirm_frames=self.tracker.confirm_frames, gap_m=self.tracker.gap_m,
                                            associate_m=self.tracker.associate_m)
        if self.store is not None and self.run_id is not None and hasattr(self.store, "set_run_analysis"):
            self.store.set_run_analysis(self.run_id, design={**self.design.describe(),
                                                             "fall_in_notes": self.fall_in_notes,
                                                             "wind_swing": self.wind_describe(),
                                                             "grading_order": self.grading.order},
                                        grading_source=self.grading.source)
            self.fall_in.restore(self.store.fall_in(run_id=self.run_id))
            self.wind_swing.restore(self.store.wind_swing(run_id=self.run_id))
            self.forecast_tracker.restore(self.store.load_tracks(self.run_id, condition=FORECAST))

    def state(self) -> dict:
        """Everything that affects how the next frame set is judged, as plain
        data (see encode_state): the tracker's, plus ``extra_state()``."""
        out = {"tracker": tracker_state(self.tracker)}
        if self.extra_state is not None:
            out.update(self.extra_state())
        return out

    def _state_bytes(self) -> bytes | None:
        if self.store is None:
            return None
        self.last_state_bytes = encode_state(self.state())
        return self.last_state_bytes

    def process(self, evidence: FrameEvidence, photos=None) -> FrameResult:
        """Judge one frame set's evidence (records.FrameEvidence), update the
        tracks, commit it, call observers. With a ground view, obstacles seen
        only in part beside the columns become suspected tracks, and each
        column counts as observed no deeper than it stays wholly in view.
        photos: ``photos(judgement, touched_tracks) -> [store.EvidencePhoto]``
        (the onboard camera crops), committed with the frame set."""
        e = evidence
        frame_ts, conductor_points_world = e.frame_ts, e.conductor_points_world
        ground_points_world, ground_labels, ground_view = e.ground_points_world, e.ground_labels, e.ground_view
        ray_ends_world, ray_labels = e.ray_ends_world, e.ray_labels
        cond = check_shape(conductor_points_world, ["N", 3], "conductor_points_world")
        where = self.corridor.locate(cond)
        # The part of each support column outside the ground camera's view
        # was not observed, whatever rays crossed the rest of its disk.
        view_depth = (None if ground_view is None
                      else ground_view.column_depth_m(cond, self.judge_params.support_radius_m))
        judgement = judge_frame(
            e, self.ruleset, span_id=where.span_id, chainage_m=where.chainage_m,
            area=self.corridor.area_of(where.span_id), view_depth_m=view_depth, params=self.judge_params)
        area = self.corridor.area_of(where.span_id)
        judgement = self.with_design(judgement, area)
        partial = []
        if ground_view is not None:
            ends = ground_points_world if ray_ends_world is None else ray_ends_world
            labels = ground_labels if ray_ends_world is None else ray_labels
            partial = find_partial_obstacles(
                judgement, ground_view, ends, labels, self.ruleset,
                area=self.corridor.area_of(where.span_id),
                column_radius_m=self.judge_params.support_radius_m,
                ground_points_world=ground_points_world, params=self.partial_params)
        tracked = with_design_rows(judgement)
        update = self.tracker.update(tracked, partial) if partial else self.tracker.update(tracked)
        touched = _unique_tracks(update.new + update.updated)
        # trees due soon: their own tracker, no violation observers called
        fc = self.forecast_tracker.update(forecast_rows(judgement, self.forecast_mask(judgement)))
        touched += _unique_tracks(fc.new + fc.updated)
        for t in touched:
            self.grade(t)
        falls = []
        beside_world, beside_labels = ground_points_world, ground_labels
        if e.side_points_world is not None and len(e.side_points_world):
            # the side band: seen beside the line, judged sideways only
            beside_world = np.vstack([np.asarray(ground_points_world, dtype=np.float64).reshape(-1, 3),
                                      e.side_points_world])
            beside_labels = np.concatenate([np.asarray(ground_labels, dtype=np.int64).reshape(-1),
                                            np.asarray(e.side_labels, dtype=np.int64)])
        for cls, label, margin in self.fall_in_classes:
            cands = fallin.detect(int(frame_ts), beside_world, beside_labels, self.corridor, margin,
                                  tree_label=label)
            falls += self.fall_in.update(int(frame_ts), cands, margin)
        wind = windswing.detect(judgement, beside_world, beside_labels, self.corridor, self.wind,
                                self.wind_rules)
        winds = self.wind_swing.update(int(frame_ts), wind.candidates)
        if self.store is not None:
            labels = np.asarray(ground_labels, dtype=np.int64)
            known = (labels >= 0) & (labels < len(GROUND_CLASSES))
            names = _CLASS_NAMES[np.where(known, labels, len(GROUND_CLASSES))]
            self.store.write_frame(self.run_id, judgement, touched, state=self._state_bytes(), fall_in=falls,
                                   surface=(ground_points_world, names), wind_swing=winds,
                                   wind_observed=wind.observed,
                                   evidence=() if photos is None else photos(judgement, touched))
        if self.hook is not None:
            self.hook.clearance_on_frame_judged(judgement=judgement, frame_ts=int(frame_ts))
            for track in update.newly_confirmed:
                self.hook.clearance_on_violation_confirmed(track=track)
        return FrameResult(judgement, touched, list(update.newly_confirmed), partial, falls, winds, wind.observed)

    def wind_describe(self) -> dict:
        """The wind-swing model of the run (design wind, edge conductors,
        blowout) and the classes judged, or why nothing is."""
        out = self.wind.describe()
        out["classes"] = [{"class": c, "required_m": r, "margin_m": m} for c, _, r, m in self.wind_rules]
        if not self.wind_rules:        # the first reason: no row to judge against
            out["available"] = False
            out["reason"] = f"{self.ruleset.id} has no wind_swing row for a perceived class"
        return out

    def with_design(self, judgement: FrameJudgement, area) -> FrameJudgement:
        """The judgement with its design clearances and design statuses
        (arrays of NaN / None where the design model cannot say)."""
        n = len(judgement)
        if self.design is None or not self.design.available or n == 0:
            return dataclasses.replace(judgement, design_clearance_m=np.full(n, np.nan),
                                       design_status=np.full(n, None, dtype=object))
        rs = self.ruleset
        areas = np.broadcast_to(np.asarray(area, dtype=object), (n,)) if area is not None else [None] * n
        cache: dict = {}
        states, need = [], np.full(n, np.nan)
        for i in range(n):
            cls, ar = judgement.ground_class[i], areas[i]
            key = (cls, ar)
            if key not in cache:
                kw = {} if ar is None else {"area": ar}
                rule = rs.rule_for(cls or "other", "vertical", **kw)
                mv = rs.max_vertical_m(**kw)
                cache[key] = (states_of(rule.design) if rule is not None else (),
                              math.nan if mv is None else mv)
            st, nd = cache[key]
            states.append(st)
            need[i] = nd
        drop = self.design.extra_sag_m(judgement.conductor_id, judgement.span_id, judgement.chainage_m,
                                       judgement.points_world, states)
        design_c = np.asarray(judgement.clearance_m, dtype=np.float64) - drop
        with np.errstate(invalid="ignore"):
            thr_need = np.where(np.isfinite(judgement.threshold_m),
                                judgement.threshold_m + np.nan_to_num(judgement.margin_m), need)
        dstat = design_status(judgement.status, judgement.clearance_m, design_c, judgement.threshold_m,
                              judgement.margin_m, judgement.observed_depth_m, drop, thr_need)
        return dataclasses.replace(judgement, design_clearance_m=design_c, design_status=dstat)

    def forecast_mask(self, j: FrameJudgement) -> np.ndarray:
        """(N,) bool: trees that pass now (at survey and at design) but whose
        clearance growth closes within the grading's forecast window."""
        rate, _ = self.ruleset.growth_rate("tree")
        return forecast_mask(j, rate, self.grading.forecast_years)

    def grade(self, track: Track) -> None:
        """Set a track's severity grade (and a tree's growth forecast)."""
        grade_track(track, self.ruleset, self.grading)

    def record_degraded(self, frame_ts: int, reason: str, state: bytes | None = None) -> None:
        """A frame set that cannot be judged: stored with its reason, the run
        goes on. ``state``: the judging state to store with it (default: the
        current one; an earlier frame set stored again keeps the last)."""
        if self.store is not None:
            self.store.write_frame(self.run_id, None, (), degraded_reason=reason, frame_ts=int(frame_ts),
                                   state=state if state is not None else self._state_bytes())
        if self.hook is not None:
            self.hook.clearance_on_frame_degraded(frame_ts=int(frame_ts), reason=reason)


def forecast_mask(j: FrameJudgement, rate_m_per_year, forecast_years: float) -> np.ndarray:
    """(N,) bool: trees that pass now (at survey and at design) but whose
    clearance growth at ``rate_m_per_year`` (scalar or (N,)) closes within
    ``forecast_years``."""
    n = len(j)
    out = np.zeros(n, dtype=bool)
    if n == 0:
        return out
    tree = np.asarray(j.ground_class, dtype=object) == "tree"
    rate = np.broadcast_to(np.asarray(rate_m_per_year, dtype=np.float64), (n,))
    if not (tree & (rate > 0)).any():
        return out
    c = np.asarray(j.clearance_m, dtype=np.float64)
    if j.design_clearance_m is not None:
        c = np.fmin(c, np.asarray(j.design_clearance_m, dtype=np.float64))   # the worse of the two
    st = np.asarray(j.status, dtype=object)
    dst = st if j.design_status is None else np.asarray(j.design_status, dtype=object)
    with np.errstate(invalid="ignore", divide="ignore"):
        years = np.where(rate > 0, (c - np.asarray(j.threshold_m, dtype=np.float64)) / rate, np.inf)
        out = tree & np.isfinite(years) & (years >= 0) & (years <= forecast_years) \
            & (st != VIOLATION) & (dst != VIOLATION)
    return out


def grade_track(track: Track, ruleset, grading=None, growth: tuple[float, str] | None = None) -> None:
    """Set a track's severity grade by ``grading`` (default: the table's, else
    the stated default) and, for a tree, its growth forecast (years until
    growth closes its clearance) at ``growth`` = (m/year, "measured") where
    the tree's growth was measured across surveys, else at the table's rate
    for the class (growth_source "rule")."""
    grading = grading or getattr(ruleset, "grading", None) or DEFAULT_GRADING
    track.grade = None
    c, thr = track.min_clearance_m, track.threshold_m
    if not (math.isfinite(c) and math.isfinite(thr) and thr > 0):
        return            # seen only in part: its clearance is unknown
    cls, condition = split_condition(track.ground_class)
    if cls == "tree" and (growth is not None or hasattr(ruleset, "growth_rate")):
        rate, source = growth if growth is not None else (ruleset.growth_rate(cls)[0], "rule")
        track.growth_m_per_year = float(rate)
        track.growth_source = source
        track.years_to_violation = float(years_to_violation(c, thr, rate))
    if condition == FORECAST:
        years = track.years_to_violation
        track.grade = grading.forecast_grade if years <= grading.forecast_years else None
        return
    track.grade = grading.grade(c, thr)


def with_design_rows(j: FrameJudgement) -> FrameJudgement:
    """The judgement the tracker folds in: every point, plus a copy of each
    point that breaks its rule only at the design condition, as a violation
    of ``<class>@design`` at its design clearance (own tracks; the survey
    findings stay as they were)."""
    if j.design_status is None:
        return j
    only = np.flatnonzero((np.asarray(j.design_status, dtype=object) == VIOLATION)
                          & (np.asarray(j.status, dtype=object) != VIOLATION))
    if only.size == 0:
        return j
    # own track ids (``T1-T2:tree@design:1``); the store keeps class and condition apart
    cls = np.array([with_condition(c or "other", DESIGN) for c in j.ground_class[only]], dtype=object)
    extra = {
        "points_world": j.points_world[only], "conductor_id": j.conductor_id[only],
        "span_id": j.span_id[only], "chainage_m": j.chainage_m[only], "ground_alt_m": j.ground_alt_m[only],
        "ground_class": cls, "clearance_m": j.design_clearance_m[only], "threshold_m": j.threshold_m[only],
        "margin_m": j.margin_m[only], "observed_depth_m": j.observed_depth_m[only],
        "status": np.full(only.size, VIOLATION, dtype=object),
    }
    cat = {k: np.concatenate([np.asarray(getattr(j, k)), v]) for k, v in extra.items()}
    return dataclasses.replace(j, **cat, design_clearance_m=None, design_status=None)


def forecast_rows(j: FrameJudgement, mask: np.ndarray) -> FrameJudgement:
    """The points of ``mask`` as ``tree@forecast`` rows (at the worse of the
    survey and design clearance) for the forecast tracker."""
    idx = np.flatnonzero(mask)
    c = np.asarray(j.clearance_m, dtype=np.float64)[idx]
    if j.design_clearance_m is not None:
        c = np.fmin(c, np.asarray(j.design_clearance_m, dtype=np.float64)[idx])
    extra = {
        "points_world": j.points_world[idx], "conductor_id": j.conductor_id[idx], "span_id": j.span_id[idx],
        "chainage_m": j.chainage_m[idx], "ground_alt_m": j.ground_alt_m[idx],
        "ground_class": np.array([with_condition(str(g), FORECAST) for g in j.ground_class[idx]], dtype=object),
        "clearance_m": c, "threshold_m": j.threshold_m[idx], "margin_m": j.margin_m[idx],
        "observed_depth_m": j.observed_depth_m[idx], "status": np.full(idx.size, VIOLATION, dtype=object),
    }
    return dataclasses.replace(j, **extra, design_clearance_m=None, design_status=None)


def _unique_tracks(tracks: list[Track]) -> list[Track]:
    seen, out = set(), []
    for t in tracks:
        if t.id not in seen:
            seen.add(t.id)
            out.append(t)
    return out


def clearance_errors(judged: FrameJudgement, true_clearance_m: np.ndarray) -> np.ndarray:
    """Measured minus true clearance where a clearance was measured, (K,) float64."""
    ok = np.isfinite(judged.clearance_m)
    return judged.clearance_m[ok] - np.asarray(true_clearance_m, dtype=np.float64)[ok]


# --------------------------------------------------------------------------
# judging state: a versioned, deterministic encoding (never pickle: a store
# may come from anywhere, and decoding it must not run code)
# --------------------------------------------------------------------------

STATE_FORMAT = "clearance-state"
STATE_VERSION = 1


def encode_state(state: dict) -> bytes:
    """JSON of plain data; numeric numpy arrays as dtype, shape and base64
    of their little-endian bytes (bit-exact), non-finite floats tagged.
    Sorted keys, no whitespace: equal states give equal bytes."""
    doc = {"format": STATE_FORMAT, "version": STATE_VERSION, "state": _enc(state)}
    return json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=False).encode("utf-8")


def decode_state(data: bytes) -> dict:
    """Inverse of encode_state; StoreError for anything else."""
    try:
        doc = json.loads(bytes(data).decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise StoreError(f"judging state: not readable ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != STATE_FORMAT:
        raise StoreError("judging state: not a clearance-engine state")
    if doc.get("version") != STATE_VERSION:
        raise StoreError(f"judging state: version {doc.get('version')} is not supported "
                         f"(this software reads v{STATE_VERSION})")
    try:
        return _dec(doc["state"])
    except (KeyError, TypeError, ValueError) as exc:
        raise StoreError(f"judging state: malformed ({exc})") from None


_NUMERIC = {"f8": np.float64, "f4": np.float32, "i8": np.int64, "i4": np.int32, "u1": np.uint8, "b1": np.bool_}


def _enc(v):
    if isinstance(v, dict):
        return {"__map__": [[_enc(k), _enc(x)] for k, x in v.items()]} if any(
            not isinstance(k, str) for k in v) else {k: _enc(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_enc(x) for x in v]
    if isinstance(v, np.ndarray):
        if v.dtype == object:
            items = v.tolist()
            if v.ndim == 1 and all(type(x) is str for x in items):    # conductor ids: as _enc gives them
                return {"__obj__": items, "shape": list(v.shape)}
            return {"__obj__": [_enc(x) for x in items], "shape": list(v.shape)}
        code = next((c for c, t in _NUMERIC.items() if v.dtype == t), None)
        if code is None:
            raise StoreError(f"judging state: arrays of {v.dtype} are not encoded")
        raw = np.ascontiguousarray(v).astype(v.dtype.newbyteorder("<"), copy=False).tobytes()
        return {"__nd__": code, "shape": list(v.shape), "b64": base64.b64encode(raw).decode("ascii")}
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        f = float(v)
        return f if math.isfinite(f) else {"__f__": repr(f)}
    if v is None or isinstance(v, str):
        return v
    raise StoreError(f"judging state: a {type(v).__name__} is not encoded")


def _dec(v):
    if isinstance(v, list):
        return [_dec(x) for x in v]
    if isinstance(v, dict):
        if "__nd__" in v:
            dt = np.dtype(_NUMERIC[v["__nd__"]]).newbyteorder("<")
            arr = np.frombuffer(base64.b64decode(v["b64"], validate=True), dtype=dt)
            return arr.reshape(v["shape"]).astype(dt.newbyteorder("="))
        if "__obj__" in v:
            items = [_dec(x) for x in v["__obj__"]]
            out = np.empty(len(items), dtype=object)
            out[:] = items
            return out.reshape(v["shape"])
        if "__f__" in v:
            if v["__f__"] not in ("nan", "inf", "-inf"):
                raise ValueError(f"bad float {v['__f__']!r}")
            return float(v["__f__"])
        if "__map__" in v:
            return {_key(_dec(k)): _dec(x) for k, x in v["__map__"]}
        return {k: _dec(x) for k, x in v.items()}
    return v


def _key(k):
    return tuple(k) if isinstance(k, list) else k


def tracker_state(tracker: SpanTracker) -> dict:
    """A SpanTracker's whole memory: its tracks (every field), the world-xy
    extents of tracks outside any chainage, the id counters and the frames
    folded in (which make an update idempotent)."""
    return {"tracks": [{f.name: getattr(t, f.name) for f in fields(Track)} for t in tracker._tracks],
            "boxes": dict(tracker._boxes),
            "counters": [[span, cls, n] for (span, cls), n in tracker._counters.items()],
            "frames_seen": sorted(tracker._frames_seen)}


def restore_tracker(tracker: SpanTracker, state: dict) -> None:
    """Put ``tracker_state`` back into a fresh tracker (exact resume)."""
    if tracker._tracks or tracker._frames_seen:
        raise StoreError("judging state: the tracker has already been updated")
    tracks = []
    for d in state["tracks"]:
        d = dict(d)
        d["point_world"] = np.asarray(d["point_world"], dtype=np.float64)
        d["frame_ts_seen"] = [int(x) for x in d["frame_ts_seen"]]
        tracks.append(Track(**d))
    tracker._tracks = tracks
    tracker._boxes = {str(k): np.asarray(b, dtype=np.float64) for k, b in state["boxes"].items()}
    tracker._counters = {(span, cls): int(n) for span, cls, n in state["counters"]}
    tracker._frames_seen = {int(x) for x in state["frames_seen"]}
