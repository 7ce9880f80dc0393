"""Wind swing judged per frame set: the edge conductors swung by the design
wind, and their clearance to the buildings and trees beside the line.

GB 50545-2010 states its sideways distances (edge conductor to building,
13.0.5; conductor to trees, 13.0.8: clause numbers recalled, not verified;
values as quoted in ../shared/docs/clearance-standards.md) as clear
distances at the maximum calculated wind swing. Per span the
edge conductors are the phase conductors outermost on each side of the
centreline (the span axis; within EDGE_TOL_M of the outermost offset, so a
bundle's sub-conductors and a vertical circuit's phases all count). Each
measured point of an edge conductor is swung away from the centreline, the
way an object on that side is reached (``wind.swung_points_world``): the
string by its blowout angle, the sag plane by its tilt, at the design wind
(corridor ``line.design_wind_ms``, else the rule's ``design.wind_ms``).

Loads (``analysis/sag.py``, GB 50545-2010 10.1.18, each coefficient cited
there): W0 = V^2/1600, the non-uniformity alpha (swing column), the height
coefficient mu_z (terrain B, GB 50009) at the conductor's average height
(attachment height minus 2/3 of the sag: the usual practice, recalled),
mu_sc, beta_c = 1.0. The insulator string: corridor keys, else the default
per voltage (``wind.default_insulator``). Wind span = weight span = the span
(level suspension spans of equal length: recalled simplification; strain
towers, whose jumpers swing otherwise, are not modelled).

The in-plane sag under wind: the measured still sag scaled by the
state-change equation's ratio (wind state / still state at the same
temperature: the survey's where known, else the catalogue's ``sag_temp_c``;
GB 50545's own maximum-wind case uses its meteorological zone's
temperature, -5 or +10 degC, not modelled) where the corridor gives ``sag_temp_c``; without it the sag is
taken as measured (an inextensible conductor: the elastic stretch under the
wind load, a few per cent of the sag, is left out, which understates the
reach by as much).

Objects: the perceived ground points of the classes with a ``wind_swing``
row, on the same side and farther from the centreline than the edge
conductor at rest. Per swung point: the 3D distance to the nearest such
point (``clearance_3d_m``, judged: GB 50545's clear distance at maximum
swing) and that point's plan distance (``horizontal_clearance_m``).

Never "safe": a point with no object near it is no finding, and the side
band (from the edge conductor at rest out to the swung conductor plus the
required distance and margin) may not have been seen at all. Per 1 m bin of
edge conductor and side, ``observed`` gives how far beyond the swung
conductor the band was seen without a gap (1 m cells across it, each with at
least one ground point); the run summary counts the metres whose band was
seen out to the table's distance plus margin.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import ClearanceError
from .conductors import get_conductor
from .design import NEAREST_CONDUCTOR_M, nearest_in_plan
from .sag import change_state, survey_state, unit_load
from .fallin import finding_number
from .wind import (
    InsulatorString,
    Swing,
    blowout_angle_rad,
    default_insulator,
    insulator_wind_load_n,
    swung_points_world,
)

EDGE_TOL_M = 0.5             # conductors this close to the outermost offset are edge conductors too
BIN_M = 1.0                  # observed band: per 1 m of edge conductor
CELL_M = 1.0                 # ... sampled in 1 m cells across the band
GAP_M = 3.0                  # flagged points farther apart along the span are two findings
MERGE_M = 5.0                # a finding within this chainage of a tracked one is the same
EARTH_PHASES = frozenset({"G", "GW", "E", "EW", "OPGW"})    # earth wires carry no voltage: not judged
_CHUNK = 64                  # swung points per distance block (64 x the objects beside them)


@dataclass(frozen=True)
class EdgeSwing:
    """One edge conductor of one span at the design wind."""

    conductor_id: str
    span_id: str
    side: int                 # +1 right of from -> to, -1 left
    model: object             # corridor.ConductorModel
    swing: Swing
    sag_ratio: float          # in-plane sag under wind / still sag
    blowout_deg: float


@dataclass
class WindSwingModel:
    """The design wind and the swing of every edge conductor of a corridor.

    wind_ms / wind_source: the design wind and where it came from; reason:
    why nothing can be judged (None when at least one edge conductor swings);
    notes: per-conductor reasons (first 5)."""

    wind_ms: float | None
    wind_source: str
    reason: str | None = None
    notes: list = field(default_factory=list)
    edges: dict = field(default_factory=dict)       # (conductor_id, span_id) -> EdgeSwing
    phase_ids: dict = field(default_factory=dict)   # span_id -> [(conductor_id, ConductorModel)]

    @property
    def available(self) -> bool:
        return self.reason is None

    def describe(self) -> dict:
        return {"available": self.available, "design_wind_ms": self.wind_ms, "wind_source": self.wind_source,
                "reason": self.reason, "notes": list(self.notes),
                "edge_conductors": sorted(f"{s}/{c}" for c, s in self.edges),
                "blowout_deg": {f"{s}/{c}": round(e.blowout_deg, 3) for (c, s), e in sorted(self.edges.items())}}


def wind_swing_rules(ruleset, classes) -> list[tuple[str, int, float, float]]:
    """(class, label index, required m, margin m) of every perceived class
    ``classes`` (records.GROUND_CLASSES order) with a wind_swing row."""
    out = []
    for label, cls in enumerate(classes):
        rule = ruleset.rule_for(cls, "wind_swing")
        if rule is not None:
            out.append((cls, label, float(rule.min_distance_m), float(rule.warning_margin_m)))
    return out


def design_wind(corridor, ruleset) -> tuple[float | None, str]:
    """(m/s, source): corridor line.design_wind_ms, else the largest wind_ms
    of the table's wind_swing rows."""
    v = getattr(corridor, "design_wind_ms", None)
    if v is not None:
        return float(v), "corridor.yaml line.design_wind_ms"
    speeds = [r.design.wind_ms for r in getattr(ruleset, "rules", ()) if r.check == "wind_swing"
              and getattr(r.design, "wind_ms", None) is not None]
    if speeds:
        return float(max(speeds)), f"{ruleset.id} wind_swing design.wind_ms"
    return None, "none"


def _offset(m) -> float:
    return 0.5 * (float(m.attach_from[0]) + float(m.attach_to[0]))


def _edge_swing(m, side: int, voltage_kv: float, wind_ms: float, conditions_type, survey_temp_c) -> EdgeSwing:
    where = f"conductor {m.id} in span {m.span_id}"
    ctype = m.conductor_type or conditions_type
    if ctype is None:
        raise ClearanceError(f"{where}: no conductor_type (its weight and diameter set the blowout)")
    cond = get_conductor(ctype)
    if m.insulator_length_m is not None or m.insulator_weight_n is not None:
        base = default_insulator(voltage_kv)
        ins = InsulatorString(base.length_m if m.insulator_length_m is None else float(m.insulator_length_m),
                              base.weight_n if m.insulator_weight_n is None else float(m.insulator_weight_n),
                              base.wind_area_m2, "corridor.yaml")
    else:
        ins = default_insulator(voltage_kv)
    span = float(m.span_length_m)
    height = 0.5 * (float(m.attach_from[1]) + float(m.attach_to[1])) - 2.0 / 3.0 * float(m.sag_m)
    height = max(height, 10.0)      # mu_z's table starts at 10 m
    load = unit_load(cond, 0.0, wind_ms, height_m=height)
    pi = insulator_wind_load_n(ins, wind_ms, height_m=height)
    phi = blowout_angle_rad(pi, ins.weight_n, load.horizontal_n_per_m, load.vertical_n_per_m, span, span)
    ratio = 1.0
    if m.sag_temp_c is not None and math.isfinite(m.sag_temp_c):
        cat = survey_state(cond, span, float(m.sag_m), float(m.sag_temp_c))
        t = float(m.sag_temp_c) if survey_temp_c is None else float(survey_temp_c)
        still = change_state(cat, t)
        windy = change_state(cat, t, wind_ms=wind_ms, height_m=height)
        ratio = windy.sag_m / still.sag_m
    swing = Swing(phi, load.swing_angle_rad, ins.length_m)
    return EdgeSwing(m.id, m.span_id, side, m, swing, float(ratio), math.degrees(phi))


def wind_swing_model(corridor, ruleset, design=None) -> WindSwingModel:
    """The swing of the corridor's edge conductors at the design wind.
    ``design``: the run's analysis.design.DesignModel (its survey temperature
    and the conductor type of conditions.yaml), or None."""
    wind, source = design_wind(corridor, ruleset)
    model = WindSwingModel(wind, source)
    conductors = [m for m in (getattr(corridor, "conductors", ()) or ())
                  if str(m.phase or "").upper() not in EARTH_PHASES]
    for m in conductors:
        model.phase_ids.setdefault(m.span_id, []).append((m.id, m))
    if wind is None:
        model.reason = ("no design wind: set line.design_wind_ms in corridor.yaml or design.wind_ms of the "
                        "table's wind_swing rows")
        return model
    if not conductors:
        model.reason = "the corridor has no phase conductors (conductors: in corridor.yaml)"
        return model
    survey_t = getattr(design, "survey_temp_c", None)
    ctype = getattr(design, "conditions_type", None)
    missing = []
    for span_id, members in model.phase_ids.items():
        for side in (-1, 1):
            offs = [(abs(_offset(m)), m) for _, m in members if _offset(m) * side > 0]
            if not offs:
                continue
            far = max(o for o, _ in offs)
            for o, m in offs:
                if o < far - EDGE_TOL_M:
                    continue
                try:
                    model.edges[(m.id, span_id)] = _edge_swing(m, side, corridor.voltage_kv, wind, ctype, survey_t)
                except ClearanceError as exc:
                    missing.append(str(exc))
    if missing:
        model.notes = missing[:5]
    if not model.edges:
        model.reason = missing[0] if missing else "no edge conductor beside the centreline"
    return model


@dataclass
class FrameWind:
    """One frame set's wind-swing result: candidates (dicts, one per object
    and side) and observed bands ((span_id, side, bin, reach_m, need_m))."""

    candidates: list
    observed: list
    swung_points: int = 0


def _assign(model: WindSwingModel, j) -> list:
    """(N,) the EdgeSwing each judged point lies on, or None."""
    n = len(j)
    out = [None] * n
    pts = np.asarray(j.points_world, dtype=np.float64)
    pending: dict = {}
    for i in range(n):
        sid, cid = j.span_id[i], j.conductor_id[i]
        if sid is None or not np.isfinite(pts[i]).all():
            continue
        if cid is not None and any(c == cid for c, _ in model.phase_ids.get(sid, ())):
            out[i] = model.edges.get((cid, sid))
        elif cid is None:
            pending.setdefault(sid, []).append(i)
    for sid, idx in pending.items():
        members = model.phase_ids.get(sid, [])
        if not members:
            continue
        idx = np.asarray(idx)
        best, dist = nearest_in_plan([m for _, m in members], pts[idx])
        for i, k, d in zip(idx, best, dist):
            if d <= NEAREST_CONDUCTOR_M:
                cid, _ = members[int(k)]
                out[int(i)] = model.edges.get((cid, sid))
    return out


def _nearest(q: np.ndarray, objects: np.ndarray, reach_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(K,) 3D distance from each q to its nearest object point within
    ``reach_m`` in plan (inf beyond) and that point's plan distance."""
    d3 = np.full(len(q), np.inf)
    dh = np.full(len(q), np.inf)
    if not len(objects):
        return d3, dh
    for a in range(0, len(q), _CHUNK):
        qq = q[a:a + _CHUNK]
        lo, hi = qq[:, :2].min(axis=0) - reach_m, qq[:, :2].max(axis=0) + reach_m
        obj = objects[np.all((objects[:, :2] >= lo) & (objects[:, :2] <= hi), axis=1)]
        if not len(obj):
            continue
        diff = qq[:, None, :] - obj[None, :, :]
        dist = np.sqrt(np.einsum("kmi,kmi->km", diff, diff))
        k = np.argmin(dist, axis=1)
        r = np.arange(len(qq))
        d3[a:a + _CHUNK] = dist[r, k]
        dh[a:a + _CHUNK] = np.hypot(diff[r, k, 0], diff[r, k, 1])
    return d3, dh


def detect(judgement, ground_points_world, ground_labels, corridor, model: WindSwingModel, rules) -> FrameWind:
    """Wind-swing candidates of one frame set (see the module docstring).

    judgement: the frame's records.FrameJudgement (its conductor points,
    ids, spans, chainages); rules: ``wind_swing_rules`` of the table."""
    if not model.available or not rules or len(judgement) == 0:
        return FrameWind([], [])
    edge = _assign(model, judgement)
    need = max(req + mar for _, _, req, mar in rules)
    reach_max = need + 30.0           # farther objects cannot be within the distance of a swung point
    on_edge = np.array([e is not None for e in edge], dtype=bool)
    if not on_edge.any():
        return FrameWind([], [])
    cp = np.asarray(judgement.points_world, dtype=np.float64)[on_edge]
    lo, hi = cp[:, :2].min(axis=0) - reach_max, cp[:, :2].max(axis=0) + reach_max
    pts = np.asarray(ground_points_world, dtype=np.float64).reshape(-1, 3)
    labels = np.asarray(ground_labels).reshape(-1)
    ok = np.isfinite(pts).all(axis=1) & np.all((pts[:, :2] >= lo) & (pts[:, :2] <= hi), axis=1)
    pts, labels = pts[ok], labels[ok]
    loc = corridor.locate(pts)
    g_span = np.asarray(loc.span_id, dtype=object)
    g_ch, g_lat = np.asarray(loc.chainage_m), np.asarray(loc.lateral_m)
    groups: dict = {}
    for i, e in enumerate(edge):
        if e is not None and np.isfinite(judgement.chainage_m[i]):
            groups.setdefault((e.conductor_id, e.span_id), []).append(i)
    cands, observed_bins = [], {}
    n_swung = 0
    for key, idx in sorted(groups.items()):
        e = model.edges[key]
        m = e.model
        idx = np.asarray(idx)
        p = np.asarray(judgement.points_world, dtype=np.float64)[idx]
        x = np.asarray(judgement.chainage_m, dtype=np.float64)[idx]
        chord = m.z_from_m + (m.z_to_m - m.z_from_m) * x / m.span_length_m
        still = np.clip(chord - p[:, 2], 0.0, None)
        span = corridor.span(e.span_id)
        u = np.asarray(span.direction)
        away = e.side * np.array([u[1], -u[0]])           # right of from -> to is +lateral
        q = swung_points_world(p, away, e.swing, still, still * e.sag_ratio)
        n_swung += len(q)
        lateral_swing = np.asarray(e.swing.offset_from_chord_m(still * e.sag_ratio)[0], dtype=np.float64)
        rest = abs(_offset(m))
        on_side = (g_span == e.span_id) & np.isfinite(g_lat) & (g_lat * e.side > rest)
        near = on_side & (g_ch >= x.min() - reach_max) & (g_ch <= x.max() + reach_max)
        # observed band per 1 m bin: contiguous 1 m cells with ground from the conductor at rest outward
        bins = np.floor(x / BIN_M).astype(np.int64)
        gi = np.flatnonzero(near)
        gb = np.floor(g_ch[gi] / BIN_M).astype(np.int64)
        gc = np.floor((g_lat[gi] * e.side - rest) / CELL_M).astype(np.int64)
        ub, inv = np.unique(bins, return_inverse=True)
        lat_b = np.zeros(len(ub))
        np.maximum.at(lat_b, inv, lateral_swing)
        cap = np.floor((lat_b + need) / CELL_M).astype(np.int64) + 1     # cells out to the band's far edge
        grid = np.zeros((len(ub), int(cap.max()) + 1), dtype=bool)
        pos = np.clip(np.searchsorted(ub, gb), 0, len(ub) - 1)
        hit = (ub[pos] == gb) & (gc >= 0) & (gc < grid.shape[1])
        grid[pos[hit], gc[hit]] = True
        seen = np.minimum(np.cumprod(grid, axis=1).sum(axis=1), cap)    # cells seen without a gap from rest
        for b, reach in zip(ub, seen * CELL_M - lat_b):
            k = (e.span_id, e.side, int(b))
            if k not in observed_bins or reach > observed_bins[k][3]:
                observed_bins[k] = (e.span_id, e.side, int(b), float(reach), need)
        for cls, label, req, mar in rules:
            obj = pts[near & (labels == label)]
            if not len(obj):
                continue
            d3, dh = _nearest(q, obj, req + mar)
            flag = np.flatnonzero(d3 < req + mar)
            if not flag.size:
                continue
            order = flag[np.argsort(x[flag], kind="stable")]
            start = 0
            for k in range(1, len(order) + 1):
                if k == len(order) or x[order[k]] - x[order[k - 1]] > GAP_M:
                    run = order[start:k]
                    w = int(run[np.argmin(d3[run])])
                    cands.append({"span_id": e.span_id, "side": e.side, "chainage_m": float(x[w]),
                                  "conductor_id": e.conductor_id, "ground_class": cls,
                                  "horizontal_clearance_m": float(dh[w]), "clearance_3d_m": float(d3[w]),
                                  "required_m": req, "margin_m": mar, "blowout_deg": e.blowout_deg,
                                  "design_wind_ms": float(model.wind_ms), "point_world": q[w].copy()})
                    start = k
    return FrameWind(_worst_per_side(cands), sorted(observed_bins.values()), n_swung)


def _worst_per_side(cands: list[dict]) -> list[dict]:
    """Sub-conductors of one bundle see the same object: one candidate per
    (span, side, class) and stretch of chainage, the closest."""
    out: list[dict] = []
    for c in sorted(cands, key=lambda c: c["clearance_3d_m"]):
        if not any(o["span_id"] == c["span_id"] and o["side"] == c["side"] and o["ground_class"] == c["ground_class"]
                   and abs(o["chainage_m"] - c["chainage_m"]) <= MERGE_M for o in out):
            out.append(c)
    return out


@dataclass(frozen=True)
class WindSwingFinding:
    """An object inside the wind-swing distance of a swung edge conductor,
    followed across frame sets (its worst frame kept)."""

    id: str
    span_id: str | None
    side: int
    chainage_m: float
    conductor_id: str | None
    ground_class: str
    horizontal_clearance_m: float
    clearance_3d_m: float
    required_m: float
    margin_m: float
    blowout_deg: float
    design_wind_ms: float
    point_world: np.ndarray          # (3,) the swung conductor point, world frame
    status: str                      # violation | warning
    grade: str | None
    first_ts: int
    last_ts: int
    frames: int

    @property
    def deficit_m(self) -> float:
        """How far inside the required distance (negative: within the margin only)."""
        return self.required_m - self.clearance_3d_m


def judged(clearance_3d_m: float, required_m: float, margin_m: float, grading) -> tuple[str | None, str | None]:
    """(status, grade) of a wind-swing clearance: violation below the
    required distance, warning within the margin, else None (no finding:
    never "safe")."""
    if clearance_3d_m < required_m:
        return "violation", grading.grade(clearance_3d_m, required_m)
    if clearance_3d_m < required_m + margin_m:
        return "warning", None
    return None, None


class WindSwingTracker:
    """Wind-swing findings followed across frame sets (span, side, class, chainage)."""

    def __init__(self, grading):
        self.grading = grading
        self._findings: list[WindSwingFinding] = []
        self._counters: dict = {}

    @property
    def findings(self) -> list[WindSwingFinding]:
        return list(self._findings)

    def restore(self, rows) -> None:
        """Resume from the store's findings of this run (FindingsStore.wind_swing rows)."""
        for r in rows:
            f = finding_from_row(r)
            self._findings.append(f)
            self._counters[f.span_id] = max(self._counters.get(f.span_id, 0), finding_number(f.id))

    def update(self, frame_ts: int, candidates: list[dict]) -> list[WindSwingFinding]:
        """Fold one frame set's candidates in; returns the findings it touched."""
        touched: dict = {}
        ts = int(frame_ts)
        for c in candidates:
            status, grade = judged(c["clearance_3d_m"], c["required_m"], c["margin_m"], self.grading)
            if status is None:
                continue
            idx = next((j for j, f in enumerate(self._findings)
                        if (f.span_id, f.side, f.ground_class) == (c["span_id"], c["side"], c["ground_class"])
                        and abs(f.chainage_m - c["chainage_m"]) <= MERGE_M), None)
            if idx is None:
                n = self._counters.get(c["span_id"], 0) + 1
                self._counters[c["span_id"]] = n
                f = WindSwingFinding(id=f"{c['span_id']}:wind_swing:{n}", status=status, grade=grade,
                                     first_ts=ts, last_ts=ts, frames=1, **c)
                self._findings.append(f)
            else:
                f = self._findings[idx]
                seen_now = f.id in touched or ts == f.last_ts        # one frame set counts once
                worst = dict(c, status=status, grade=grade) if c["clearance_3d_m"] < f.clearance_3d_m else {}
                f = replace(f, first_ts=min(f.first_ts, ts), last_ts=max(f.last_ts, ts),
                            frames=f.frames if seen_now else f.frames + 1, **worst)
                self._findings[idx] = f
            touched[f.id] = f
        return list(touched.values())


def finding_from_row(r: dict, **changes) -> WindSwingFinding:
    """A WindSwingFinding from a FindingsStore.wind_swing row (its tracker id)."""
    f = WindSwingFinding(
        id=r["tracker_id"], span_id=r["span_id"], side=int(r["side"]), chainage_m=r["chainage_m"],
        conductor_id=r["conductor_id"], ground_class=r["ground_class"],
        horizontal_clearance_m=r["horizontal_clearance_m"], clearance_3d_m=r["clearance_3d_m"],
        required_m=r["required_m"], margin_m=r["margin_m"], blowout_deg=r["blowout_deg"],
        design_wind_ms=r["design_wind_ms"], point_world=np.asarray(r["point_world"], dtype=np.float64),
        status=r["status"], grade=r["grade"], first_ts=int(r["first_ts"]), last_ts=int(r["last_ts"]),
        frames=int(r["frames"]))
    return replace(f, **changes) if changes else f
