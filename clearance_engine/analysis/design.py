"""Design clearance: a reconstructed conductor point moved from its survey-time
position to its design-condition position (the extra sag at its chainage),
measured to the same surface.

The corridor states each conductor's ``sag_m`` at ``sag_temp_c`` and its
``conductor_type``; ``conditions.yaml`` gives the conductor temperature at
survey time. From the catalogue sag the state-change equation (sag.py) gives
the span at the survey temperature and at each design state of the rule the
point is judged under (``rules.DesignCondition``: a conductor temperature,
and/or the iced conductor without wind); the largest sag among the design
states is "maximum sag". The extra sag at chainage x, design minus survey,
moves the point straight down, so the surface below stays the one measured:

    design_clearance_m = clearance_m - extra_sag_m(x)

Each span is taken as its own ruling span (the corridor does not say where
the strain towers are), level between its attachments (the sag is measured
from the chord, so an inclined span differs only by the chord's slope,
< 0.5 % of the sag below 10 % slope). Anything missing gives NaN and the
reason (``DesignModel.reason``), never a guess.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import ClearanceError
from .conductors import get_conductor
from .sag import SagResult, change_state, survey_state

# The iced design state when the rule file does not state its ice: GB 50545-2010
# designs the iced conductor at -5 degC; 10 mm is the light-ice zone's design ice
# (the commonest zone of the plains). Set ice_mm / ice_temp_c in the rule's design
# condition for the line's ice zone (docs/ANALYSIS.md).
DEFAULT_ICE_MM = 10.0
DEFAULT_ICE_TEMP_C = -5.0
# A judged point without a conductor id is taken to be on the nearest design
# conductor of its span within this plan distance (the pipeline drops lines
# farther than 3 m from every design conductor).
NEAREST_CONDUCTOR_M = 3.0


@dataclass(frozen=True)
class DesignState:
    """One conductor state a distance must hold under."""

    name: str            # e.g. max_temp_40c, ice_10mm
    temp_c: float
    ice_mm: float = 0.0

    def label(self) -> str:
        return f"{self.temp_c:g} °C" + (f", {self.ice_mm:g} mm ice" if self.ice_mm else "")


def states_of(design) -> tuple[DesignState, ...]:
    """The vertical design states of a rules.DesignCondition (empty: not
    temperature- or ice-bound, e.g. a wind-swing check)."""
    if design is None:
        return ()
    out = []
    t = getattr(design, "conductor_temp_c", None)
    if t is not None:
        out.append(DesignState(f"max_temp_{t:g}c", float(t)))
    if getattr(design, "ice", False):
        ice = getattr(design, "ice_mm", None)
        ice = DEFAULT_ICE_MM if ice is None else float(ice)
        ice_t = getattr(design, "ice_temp_c", None)
        ice_t = DEFAULT_ICE_TEMP_C if ice_t is None else float(ice_t)
        if ice > 0:
            out.append(DesignState(f"ice_{ice:g}mm", ice_t, ice))
    return tuple(out)


@dataclass
class _Span:
    model: object                     # corridor.ConductorModel
    catalogue: SagResult | None       # the corridor's sag at sag_temp_c
    survey: SagResult | None          # the same span at the survey temperature
    reason: str | None
    states: dict = field(default_factory=dict)    # DesignState -> SagResult


@dataclass
class DesignModel:
    """Extra sag between survey and design condition per corridor conductor.

    survey_temp_c: the conductor temperature at survey time (None: unknown,
    then every drop is NaN and ``reason`` says why); how: 'measured' or the
    estimate used. reason: why design clearances are null (None when at
    least one conductor can be moved); notes: per-conductor reasons (first 5).
    """

    corridor: object
    survey_temp_c: float | None
    how: str = ""
    reason: str | None = None
    notes: list = field(default_factory=list)
    conditions_type: str | None = None
    _spans: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        conductors = tuple(getattr(self.corridor, "conductors", ()) or ())
        missing = []
        for m in conductors:
            sp = self._build(m)
            self._spans[(m.id, m.span_id)] = sp
            if sp.reason:
                missing.append(sp.reason)
        if self.reason is None and not conductors:
            self.reason = "the corridor has no design conductors (conductors: in corridor.yaml)"
        elif self.reason is None and missing:
            self.notes = missing[:5]
            if len(missing) == len(self._spans):
                self.reason = missing[0] + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else "")

    @property
    def available(self) -> bool:
        return self.reason is None

    def _build(self, m) -> _Span:
        where = f"conductor {m.id} in span {m.span_id}"
        ctype = m.conductor_type or self.conditions_type
        if self.survey_temp_c is None:
            return _Span(m, None, None, self.reason or "no survey conductor temperature")
        if ctype is None:
            return _Span(m, None, None, f"{where}: no conductor_type (corridor.yaml conductor or line key)")
        if m.sag_temp_c is None or not math.isfinite(m.sag_temp_c):
            return _Span(m, None, None, f"{where}: no sag_temp_c (the temperature its sag_m refers to)")
        try:
            conductor = get_conductor(ctype)
            cat = survey_state(conductor, m.span_length_m, m.sag_m, m.sag_temp_c)
            survey = change_state(cat, self.survey_temp_c)
        except ClearanceError as exc:
            return _Span(m, None, None, f"{where}: {exc}")
        return _Span(m, cat, survey, None)

    def _state(self, sp: _Span, st: DesignState) -> SagResult:
        if st not in sp.states:
            sp.states[st] = change_state(sp.catalogue, st.temp_c, ice_mm=st.ice_mm)
        return sp.states[st]

    def assign(self, conductor_id, span_id, points_world) -> list:
        """(N,) the design conductor key (id, span) each judged point lies on:
        by its id, else the nearest of its span in plan within
        NEAREST_CONDUCTOR_M; None where there is none."""
        pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        n = len(pts)
        cid = [None] * n if conductor_id is None else list(conductor_id)
        sid = [None] * n if span_id is None else list(span_id)
        out = [None] * n
        by_span: dict = {}
        for i in range(n):
            if sid[i] is None:
                continue
            if cid[i] is not None and (cid[i], sid[i]) in self._spans:
                out[i] = (cid[i], sid[i])
            else:
                by_span.setdefault(sid[i], []).append(i)
        for span, idx in by_span.items():
            keys = [k for k in self._spans if k[1] == span]
            if not keys:
                continue
            idx = np.asarray(idx)
            best, dist = nearest_in_plan([self._spans[k].model for k in keys], pts[idx])
            for i, j, d in zip(idx, best, dist):
                if d <= NEAREST_CONDUCTOR_M:
                    out[int(i)] = keys[int(j)]
        return out

    def extra_sag_m(self, conductor_id, span_id, chainage_m, points_world, states_per_point) -> np.ndarray:
        """(N,) largest extra vertical sag (m, + lower at design) over each
        point's design states at its chainage; NaN where it cannot be said.

        states_per_point: (N,) sequence of tuples of DesignState (see states_of).
        """
        ch = np.atleast_1d(np.asarray(chainage_m, dtype=np.float64))
        out = np.full(len(ch), np.nan)
        if self.survey_temp_c is None or not len(ch):
            return out
        keys = self.assign(conductor_id, span_id, points_world)
        groups: dict = {}
        for i, (k, sts) in enumerate(zip(keys, states_per_point)):
            if k is not None and sts and np.isfinite(ch[i]):
                groups.setdefault((k, tuple(sts)), []).append(i)
        for (k, sts), idx in groups.items():
            sp = self._spans[k]
            if sp.survey is None:
                continue
            idx = np.asarray(idx)
            x = ch[idx]
            ok = (x >= 0.0) & (x <= sp.model.span_length_m)
            if not ok.any():
                continue
            xs = x[ok]
            base = np.asarray(sp.survey.offset_at_m(xs)[0], dtype=np.float64)
            drop = np.max([np.asarray(self._state(sp, st).offset_at_m(xs)[0], dtype=np.float64) - base
                           for st in sts], axis=0)
            out[idx[ok]] = drop
        return out

    def drop_to_temperature_m(self, conductor_id, span_id, chainage_m, points_world, temp_c: float,
                              ice_mm: float = 0.0) -> np.ndarray:
        """(N,) extra sag at one given condition (the benchmark's 40 / 70 degC)."""
        st = (DesignState(f"t{temp_c:g}", float(temp_c), float(ice_mm)),)
        ch = np.atleast_1d(np.asarray(chainage_m, dtype=np.float64))
        return self.extra_sag_m(conductor_id, span_id, ch, points_world, [st] * len(ch))

    def describe(self) -> dict:
        return {"available": self.available, "survey_temp_c": self.survey_temp_c, "how": self.how,
                "reason": self.reason, "notes": list(self.notes)}


def nearest_in_plan(models, points_world) -> tuple[np.ndarray, np.ndarray]:
    """(index into ``models``, plan distance m) of the corridor conductor
    (ConductorModel) nearest each point (N, 3) in plan at its chainage; inf
    where none spans it."""
    pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    d = np.full((len(models), len(pts)), np.inf)
    for j, m in enumerate(models):
        plan = m.points_world(m.chainage_of(pts))[:, :2]
        dist = np.hypot(*(plan - pts[:, :2]).T)
        d[j] = np.where(np.isfinite(dist), dist, np.inf)
    best = np.argmin(d, axis=0) if len(models) else np.zeros(len(pts), dtype=np.int64)
    return best, (d[best, np.arange(len(pts))] if len(models) else np.full(len(pts), np.inf))


def design_model(corridor, conditions) -> DesignModel:
    """The design model of a corridor under a recording's survey conditions
    (analysis.conditions.SurveyConditions or None)."""
    if conditions is None:
        return DesignModel(corridor, None, reason="no survey conditions (no conditions.yaml in the "
                                                  "recording): the survey conductor temperature is unknown")
    ctype = getattr(conditions, "conductor_type", None)
    if not conditions.has_temperature:
        from .conditions import NO_TEMPERATURE

        return DesignModel(corridor, None, reason=NO_TEMPERATURE, conditions_type=ctype)
    conductor = None
    if conditions.conductor_temp_c is None:
        types = sorted({m.conductor_type for m in getattr(corridor, "conductors", ()) if m.conductor_type})
        name = ctype or (types[0] if types else None)
        if name is None:
            return DesignModel(corridor, None, reason="conditions.yaml: the conductor temperature is to be "
                                                      "estimated, but no conductor_type is known",
                               conditions_type=ctype)
        conductor = get_conductor(name)
    t, how = conditions.conductor_temperature_c(conductor)
    return DesignModel(corridor, float(t), how=how, conditions_type=ctype)


def design_status(status, clearance_m, design_clearance_m, threshold_m, margin_m, observed_depth_m,
                  extra_sag_m, need_depth_m):
    """Status of each measurement at the design condition ((N,) object; None
    where no design clearance could be computed).

    violation: the design clearance breaks the threshold; warning: within
    the margin; a survey-safe column without a surface stays safe only while
    its observed depth below the lowered point still reaches ``need_depth_m``;
    a survey violation no longer broken at design (a survey hotter than the
    design) is unverified there, not safe; else the survey status.
    """
    st = np.asarray(status, dtype=object)
    out = np.array(st, dtype=object)
    drop = np.asarray(extra_sag_m, dtype=np.float64)
    known = np.isfinite(drop)
    out[~known] = None
    dc = np.asarray(design_clearance_m, dtype=np.float64)
    thr = np.asarray(threshold_m, dtype=np.float64)
    mar = np.where(np.isfinite(margin_m), margin_m, 0.0)
    with np.errstate(invalid="ignore"):
        viol = known & np.isfinite(dc) & np.isfinite(thr) & (dc < thr)
        warn = (known & ~viol & np.isfinite(dc) & np.isfinite(thr) & (dc < thr + mar)
                & np.isin(st, ("safe", "warning", "violation")))
        blind = (known & (st == "safe") & ~np.isfinite(dc)
                 & (np.asarray(observed_depth_m, dtype=np.float64) - drop < np.asarray(need_depth_m)))
    eased = known & (st == "violation") & ~viol & ~warn
    out[viol] = "violation"
    out[warn] = "warning"
    out[blind | eased] = "unverified"
    return out
