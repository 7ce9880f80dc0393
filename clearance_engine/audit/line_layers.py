"""GIS layers of the line itself (issue 24, item 7): towers, spans, design
conductors and each violation track's extent along its conductor.

They come from the corridor model the findings were judged against (the
copy kept in the store, see corridors.py, or one given with --corridor); a
store without one gets none of these layers. Each record is
``(properties, geometry)`` with a GeoJSON geometry dict in WGS 84
([lon, lat, ellipsoidal h]) so every writer (GeoJSON, GPKG, KML, CSV as
WKT) takes the same features.

- ``towers``: Point at the tower foot (height: the tower's ground_alt;
  2D when unknown).
- ``spans``: LineString tower to tower (the span axis; 3D through the two
  feet when both ground heights are known, else 2D), plan length in grid
  metres of the local CRS.
- ``conductors``: LineString Z along the design catenary of each
  conductor of each span, sampled every CONDUCTOR_STEP_M of chainage
  (sub-millimetre chord error on a catenary of a few hundred metres).
- ``violation_extents``: LineString Z along the track's conductor from its
  lowest to its highest chainage. The conductor is the one measured at the
  track's minimum (register._minimum_measurements); else the modelled
  conductor of that span nearest the minimum (``conductor_source`` says
  which). A track seen at one chainage is drawn over the judge's support
  disk (EXTENT_MIN_M, centred, clipped to the span) so it stays a line;
  ``chainage_from_m`` / ``chainage_to_m`` keep the measured extent. Tracks
  with no span or chainage (world-xy obstacles) have no extent.
"""
from __future__ import annotations

import math

import numpy as np

from ..arrays import json_number

CONDUCTOR_STEP_M = 1.0
EXTENT_STEP_M = 0.5
EXTENT_MIN_M = 0.5          # the judge's support disk diameter
_DEG_DIGITS, _H_DIGITS = 9, 4

TOWER_PROPERTIES = ("kind", "tower_id", "ground_alt_m", "line_id")
SPAN_PROPERTIES = ("kind", "span_id", "from_tower", "to_tower", "length_m", "azimuth_deg", "area",
                   "line_id")
CONDUCTOR_PROPERTIES = ("kind", "conductor_id", "span_id", "circuit", "phase", "sag_m",
                        "span_length_m", "lowest_alt_m", "conductor_type", "sample_step_m", "line_id")
EXTENT_PROPERTIES = ("kind", "id", "span_id", "conductor_id", "conductor_source", "ground_class",
                     "status", "grade", "condition", "min_clearance_m", "threshold_m",
                     "chainage_from_m", "chainage_to_m", "length_m", "first_ts", "last_ts",
                     "first_seen", "last_seen", "frames", "rules", "run_id")
LINE_PROPERTIES = {"tower": TOWER_PROPERTIES, "span": SPAN_PROPERTIES,
                   "conductor": CONDUCTOR_PROPERTIES, "violation_extent": EXTENT_PROPERTIES}
LINE_KINDS = tuple(LINE_PROPERTIES)
# the layer (GPKG), folder (KML) and file (split GeoJSON / CSV) of each kind
LINE_LAYERS = {"tower": "towers", "span": "spans", "conductor": "conductors",
               "violation_extent": "violation_extents"}
MEASURED, NEAREST = "measured at the minimum", "nearest modelled"


def _n(value, digits: int) -> float | None:
    v = json_number(None if value is None else float(value))
    return None if v is None else round(v, digits)


def _positions(lonlath: np.ndarray, with_height: bool = True) -> list[list[float]]:
    """[lon, lat(, h)] rows rounded as the findings' positions are."""
    out = []
    for lon, lat, h in np.asarray(lonlath, dtype=np.float64).reshape(-1, 3):
        p = [round(float(lon), _DEG_DIGITS), round(float(lat), _DEG_DIGITS)]
        if with_height and math.isfinite(h):
            p.append(round(float(h), _H_DIGITS))
        out.append(p)
    return out


def circuit_of(conductor_id: str, phase: str | None) -> str | None:
    """The circuit a conductor id encodes as ``<circuit><phase>`` (``1C``:
    circuit 1), else None: the corridor has no circuit field of its own."""
    if phase and conductor_id.endswith(phase) and len(conductor_id) > len(phase):
        return conductor_id[: -len(phase)].rstrip("-_ ") or None
    return None


def tower_records(corridor) -> list[tuple[dict, dict]]:
    rows = []
    for t in corridor.towers:
        h = _n(t.ground_alt_m, _H_DIGITS)
        pos = [round(t.lon_deg, _DEG_DIGITS), round(t.lat_deg, _DEG_DIGITS)] + ([] if h is None else [h])
        rows.append(({"kind": "tower", "tower_id": t.id, "ground_alt_m": h, "line_id": corridor.line_id},
                     {"type": "Point", "coordinates": pos}))
    return rows


def span_records(corridor) -> list[tuple[dict, dict]]:
    tower = {t.id: t for t in corridor.towers}
    # one dimension for the layer: 3D only when every foot height is known
    with_h = all(math.isfinite(t.ground_alt_m) for t in corridor.towers)
    rows = []
    for s in corridor.spans:
        a, b = tower[s.from_id], tower[s.to_id]
        ends = np.array([[a.lon_deg, a.lat_deg, a.ground_alt_m], [b.lon_deg, b.lat_deg, b.ground_alt_m]])
        props = {"kind": "span", "span_id": s.id, "from_tower": s.from_id, "to_tower": s.to_id,
                 "length_m": round(s.length_m, 3), "azimuth_deg": round(s.azimuth_deg, 4), "area": s.area,
                 "line_id": corridor.line_id}
        rows.append((props, {"type": "LineString", "coordinates": _positions(ends, with_h)}))
    return rows


def _samples(lo: float, hi: float, step: float) -> np.ndarray:
    n = max(1, math.ceil((hi - lo) / step))
    return np.linspace(lo, hi, n + 1)


def conductor_records(corridor) -> list[tuple[dict, dict]]:
    rows = []
    for c in corridor.conductors:
        ch = _samples(0.0, c.span_length_m, CONDUCTOR_STEP_M)
        pts = c.points_world(ch)
        props = {"kind": "conductor", "conductor_id": c.id, "span_id": c.span_id,
                 "circuit": circuit_of(c.id, c.phase), "phase": c.phase, "sag_m": _n(c.sag_m, 3),
                 "span_length_m": round(c.span_length_m, 3), "lowest_alt_m": _n(np.nanmin(pts[:, 2]), 3),
                 "conductor_type": c.conductor_type, "sample_step_m": round(float(ch[1] - ch[0]), 4),
                 "line_id": corridor.line_id}
        rows.append((props, {"type": "LineString", "coordinates": _positions(corridor.to_wgs84(pts))}))
    return rows


def _track_conductor(corridor, track: dict, measured_id: str | None):
    """(ConductorModel, source) of a track, or (None, None)."""
    models = [c for c in corridor.conductors if c.span_id == track["span_id"]]
    if measured_id is not None:
        for c in models:
            if c.id == measured_id:
                return c, MEASURED
    p = np.asarray(track["point_world"], dtype=np.float64)
    if not models or not np.isfinite(p).all():
        return None, None
    ch = np.array([float(track["chainage_m"])])
    dist = [float(np.linalg.norm(c.points_world(ch)[0] - p)) for c in models]
    if not all(math.isfinite(d) for d in dist):
        return None, None
    return models[int(np.argmin(dist))], NEAREST


def extent_records(store, corridor, judgement_set: int | None = None) -> tuple[list[tuple[dict, dict]], int]:
    """(records, left out): one LineString Z per violation track of the set
    (default latest) that lies on a modelled span with a known chainage."""
    from .export import _resolve, _utc_iso
    from .register import _minimum_measurements

    jset = _resolve(store, judgement_set)
    if jset is None:
        return [], 0
    tracks = store.tracks(judgement_set=jset)
    minimum = _minimum_measurements(store, jset, tracks)
    spans = {s.id: s for s in corridor.spans}
    rows, left_out = [], 0
    for t in tracks:
        lo, hi = float(t["chainage_lo_m"]), float(t["chainage_hi_m"])
        span = spans.get(t["span_id"])
        m = minimum.get(t["id"])
        cond, source = (None, None) if span is None or not (math.isfinite(lo) and math.isfinite(hi)) \
            else _track_conductor(corridor, t, None if m is None else m["conductor_id"])
        if cond is None:
            left_out += 1
            continue
        a, b = lo, hi
        if b - a < EXTENT_MIN_M:
            mid = 0.5 * (a + b)
            a, b = mid - 0.5 * EXTENT_MIN_M, mid + 0.5 * EXTENT_MIN_M
        a, b = max(a, 0.0), min(b, span.length_m)
        pts = cond.points_world(_samples(a, b, EXTENT_STEP_M))
        props = {"kind": "violation_extent", "id": t["id"], "span_id": t["span_id"],
                 "conductor_id": cond.id, "conductor_source": source, "ground_class": t["ground_class"],
                 "status": t["status"], "grade": t.get("grade"), "condition": t.get("condition", "survey"),
                 "min_clearance_m": _n(t["min_clearance_m"], 4), "threshold_m": _n(t["threshold_m"], 4),
                 "chainage_from_m": round(lo, 3), "chainage_to_m": round(hi, 3),
                 "length_m": round(hi - lo, 3), "first_ts": int(t["first_ts"]), "last_ts": int(t["last_ts"]),
                 "first_seen": _utc_iso(t["first_ts"]), "last_seen": _utc_iso(t["last_ts"]),
                 "frames": int(t["frames"]), "rules": t["rules_id"], "run_id": int(t["run_id"])}
        rows.append((props, {"type": "LineString", "coordinates": _positions(corridor.to_wgs84(pts))}))
    return rows, left_out


def line_records(store, corridor, judgement_set: int | None = None) -> dict[str, list[tuple[dict, dict]]]:
    """{line kind: records} of every LINE_KINDS kind (violation_extent from the store's tracks)."""
    return {"tower": tower_records(corridor), "span": span_records(corridor),
            "conductor": conductor_records(corridor),
            "violation_extent": extent_records(store, corridor, judgement_set)[0]}


__all__ = ["CONDUCTOR_PROPERTIES", "EXTENT_PROPERTIES", "LINE_KINDS", "LINE_LAYERS", "LINE_PROPERTIES",
           "SPAN_PROPERTIES", "TOWER_PROPERTIES", "circuit_of", "conductor_records", "extent_records",
           "line_records", "span_records", "tower_records"]
