"""Exports of a findings store: GeoJSON (RFC 7946) and CSV.

The contract is findings-export.md (the shared docs, ../shared/docs/): every
property listed there, in that order, with null (never NaN) for missing
values; coordinates [longitude, latitude, ellipsoidal height] in WGS 84.
Properties added here beyond the contract: measurement_id, run_id and
margin_m on measurements, run_id on violations.
"""
from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterator
from typing import IO

from .errors import StoreError
from .records import STATUSES, VIOLATION, WARNING
from .store import FindingsStore

KINDS = ("measurement", "violation")

MEASUREMENT_PROPERTIES = (
    "kind", "frame_ts", "span_id", "chainage_m", "conductor_id", "clearance_m", "ground_alt_m",
    "ground_class", "threshold_m", "status", "observed_depth_m", "design_clearance_m", "review",
    "rules",
    # additions
    "measurement_id", "run_id", "margin_m",
)
VIOLATION_PROPERTIES = (
    "kind", "id", "ground_class", "min_clearance_m", "threshold_m", "span_id", "chainage_m",
    "first_ts", "last_ts", "frames", "status", "review", "rules",
    # additions
    "run_id",
)
COORDINATE_COLUMNS = ("longitude", "latitude", "height_m")

# Sub-millimetre on the ground: 1e-9 deg < 0.1 mm, heights to 0.1 mm.
_DEG_DIGITS, _H_DIGITS = 9, 4


def _num(value) -> float | None:
    """A JSON number or null: NaN and None become None."""
    if value is None:
        return None
    v = float(value)
    return None if math.isnan(v) else v


def _int(value) -> int | None:
    return None if value is None else int(value)


def _position(lon, lat, h) -> list[float] | None:
    lon, lat, h = _num(lon), _num(lat), _num(h)
    if lon is None or lat is None:
        return None
    pos = [round(lon, _DEG_DIGITS), round(lat, _DEG_DIGITS)]
    if h is not None:
        pos.append(round(h, _H_DIGITS))
    return pos


def _check_kind(kind: str | None) -> None:
    if kind is not None and kind not in KINDS:
        raise StoreError(f"export kind '{kind}' is not one of {KINDS}")


def _resolve(store: FindingsStore, judgement_set: int | None) -> int | None:
    if judgement_set is None:
        return store.latest_judgement_set()
    store.judgement_set_rules(judgement_set)  # StoreError for an unknown set
    return int(judgement_set)


def measurement_records(store: FindingsStore, judgement_set: int | None = None,
                        status=None) -> Iterator[tuple[dict, list[float] | None]]:
    """(properties, position) per measurement of a judgement set (default latest)."""
    for m in store.measurements(judgement_set=judgement_set, status=status):
        props = {
            "kind": "measurement",
            "frame_ts": int(m["frame_ts"]),
            "span_id": m["span_id"],
            "chainage_m": _num(m["chainage_m"]),
            "conductor_id": m["conductor_id"],
            "clearance_m": _num(m["clearance_m"]),
            "ground_alt_m": _num(m["ground_alt_m"]),
            "ground_class": m["ground_class"],
            "threshold_m": _num(m["threshold_m"]),
            "status": m["status"],
            "observed_depth_m": _num(m["observed_depth_m"]),
            "design_clearance_m": _num(m["design_clearance_m"]),
            "review": m["review"],
            "rules": m["rules_id"],
            "measurement_id": int(m["measurement_id"]),
            "run_id": int(m["run_id"]),
            "margin_m": _num(m["margin_m"]),
        }
        yield props, _position(m["lon"], m["lat"], m["h"])


def violation_records(store: FindingsStore, judgement_set: int | None = None,
                      status=None) -> Iterator[tuple[dict, list[float] | None]]:
    """(properties, position) per violation track of a judgement set (default latest)."""
    for t in store.tracks(judgement_set=judgement_set, status=status):
        props = {
            "kind": "violation",
            "id": t["id"],
            "ground_class": t["ground_class"],
            "min_clearance_m": _num(t["min_clearance_m"]),
            "threshold_m": _num(t["threshold_m"]),
            "span_id": t["span_id"],
            "chainage_m": _num(t["chainage_m"]),
            "first_ts": int(t["first_ts"]),
            "last_ts": int(t["last_ts"]),
            "frames": int(t["frames"]),
            "status": t["status"],
            "review": t["review"],
            "rules": t["rules_id"],
            "run_id": int(t["run_id"]),
        }
        yield props, _position(t["lon"], t["lat"], t["h"])


def _records(store, kind, judgement_set):
    _check_kind(kind)
    jset = _resolve(store, judgement_set)
    if jset is None:  # empty store: nothing judged yet
        return
    if kind in (None, "measurement"):
        yield from measurement_records(store, jset)
    if kind in (None, "violation"):
        yield from violation_records(store, jset)


def export_geojson(store: FindingsStore, *, kind: str | None = None,
                   judgement_set: int | None = None) -> dict:
    """An RFC 7946 FeatureCollection of measurements and/or violation tracks.

    kind: None (both), "measurement" or "violation". judgement_set: None for
    the latest set. Dump it with ``dumps_geojson`` (no NaN tokens).
    """
    features = []
    for props, pos in _records(store, kind, judgement_set):
        geometry = None if pos is None else {"type": "Point", "coordinates": pos}
        features.append({"type": "Feature", "geometry": geometry, "properties": props})
    return {"type": "FeatureCollection", "features": features}


def dumps_geojson(collection: dict) -> str:
    """JSON text of a collection; raises StoreError rather than write a NaN token."""
    try:
        return json.dumps(collection, allow_nan=False, separators=(",", ":")) + "\n"
    except ValueError as exc:
        raise StoreError(f"export would not be valid JSON: {exc}") from None


def csv_columns(kind: str | None = None) -> list[str]:
    """CSV header: the properties of the kind(s), then longitude, latitude, height_m."""
    _check_kind(kind)
    cols: list[str] = []
    for k, props in (("measurement", MEASUREMENT_PROPERTIES), ("violation", VIOLATION_PROPERTIES)):
        if kind in (None, k):
            cols += [p for p in props if p not in cols]
    return cols + list(COORDINATE_COLUMNS)


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return "" if math.isnan(value) else repr(value)
    return str(value)


def export_csv(store: FindingsStore, out_stream: IO[str], *, kind: str | None = None,
               judgement_set: int | None = None) -> int:
    """Write one CSV row per feature (header first) to a text stream; returns the row count.

    Columns: ``csv_columns(kind)``; a property a row's kind lacks, and null,
    are empty cells.
    """
    cols = csv_columns(kind)
    writer = csv.writer(out_stream, lineterminator="\n")
    writer.writerow(cols)
    n = 0
    for props, pos in _records(store, kind, judgement_set):
        row = dict(props)
        lon, lat, h = (list(pos) + [None] * 3)[:3] if pos else (None, None, None)
        row.update(longitude=lon, latitude=lat, height_m=h)
        writer.writerow([_cell(row.get(c)) for c in cols])
        n += 1
    return n


def list_findings(store: FindingsStore, *, statuses=(VIOLATION, WARNING),
                  judgement_set: int | None = None) -> dict:
    """What ``clearance audit list`` shows: violation tracks, the measurements
    of the given statuses, and counts per status over the whole set.

    Returns {"judgement_set", "rules", "counts": {status: n},
    "track_counts": {status: n}, "tracks": [properties], "measurements":
    [properties]}; each properties dict as in the export plus longitude,
    latitude, height_m.
    """
    statuses = tuple(statuses)
    bad = sorted(set(statuses) - set(STATUSES))
    if bad:
        raise StoreError(f"status {bad} not one of {STATUSES}")
    jset = _resolve(store, judgement_set)
    counts, track_counts = store.status_counts(jset)
    out = {"judgement_set": jset, "rules": None if jset is None else store.judgement_set_rules(jset),
           "counts": counts, "track_counts": track_counts, "tracks": [], "measurements": []}
    if jset is None:
        return out

    def flat(props, pos):
        lon, lat, h = (list(pos) + [None] * 3)[:3] if pos else (None, None, None)
        return {**props, "longitude": lon, "latitude": lat, "height_m": h}

    out["tracks"] = [flat(p, q) for p, q in violation_records(store, jset)]
    if statuses:
        out["measurements"] = [flat(p, q) for p, q in measurement_records(store, jset, status=statuses)]
    return out
