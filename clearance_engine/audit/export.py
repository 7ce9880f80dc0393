"""Exports of a findings store: GeoJSON (RFC 7946), CSV, KML and GeoPackage.

The contract is findings-export.md (the shared docs, ../shared/docs/): every
property listed there, in that order, with null (never NaN) for missing
values; coordinates [longitude, latitude, ellipsoidal height] in WGS 84.
Properties added here beyond the contract: measurement_id, run_id,
margin_m, review_note and design_status on measurements; run_id,
review_note, condition, grade, years_to_violation and growth_m_per_year on
violations. Kinds beyond the contract (issue 23, asked for by ``kind`` or
with ``kind="all"``; the default stays measurement + violation): ``fall_in``
(a tree beside the line that can fall into it), ``forecast`` (a tree due
to break its rule within the grading's forecast window) and ``wind_swing``
(an object inside the wind-swing distance of a swung edge conductor).

KML (Google Earth) is written with the standard library (xml.etree); its
placemarks are clamped to the ground (see KML_ALTITUDE_NOTE). GeoPackage
(QGIS) is written through pyogrio (GDAL), imported only when asked for.
"""
from __future__ import annotations

import csv
import datetime as _dt
import errno
import io
import json
import math
import os
import xml.etree.ElementTree as ET
from contextlib import contextmanager
from collections.abc import Iterator
from pathlib import Path
from typing import IO

import numpy as np

from ..arrays import json_number
from ..errors import OutputError, StoreError
from ..records import STATUSES, VIOLATION, WARNING
from .photos import track_photo
from .store import FindingsStore

KINDS = ("measurement", "violation", "fall_in", "forecast", "wind_swing")
DEFAULT_KINDS = ("measurement", "violation")
ALL = "all"

# Files that are the store: SQLite keeps a WAL store in three.
STORE_SIDE_FILES = ("", "-wal", "-shm", "-journal")


# --------------------------------------------------------------------------
# output files: never over the store, written whole or not at all
# --------------------------------------------------------------------------

def check_output_path(out_path, store_path) -> Path:
    """The output path, or OutputError when it is the store ``store_path``
    (the same file, by name or by link, or one of its -wal, -shm or
    -journal files) or its folder does not exist."""
    out = Path(out_path)
    store = Path(store_path)
    for suffix in STORE_SIDE_FILES:
        side = Path(str(store) + suffix)
        same = out.resolve() == side.resolve()
        if not same and out.exists() and side.exists():
            try:
                same = os.path.samefile(out, side)
            except OSError:
                same = False
        if same:
            what = "the findings store" if not suffix else f"the findings store's {suffix[1:]} file"
            raise OutputError(f"{out}: is {what} {store}; refusing to write over it "
                              "(choose another --out)")
    if out.is_dir():
        raise OutputError(f"{out}: is a folder; --out needs a file name")
    if not out.parent.is_dir():
        raise OutputError(f"{out}: output folder {out.parent} does not exist")
    return out


def temp_path_for(path) -> Path:
    """A temporary name in the target's own folder (so os.replace is atomic)."""
    path = Path(path)
    return path.with_name(f".{path.name}.tmp-{os.getpid()}{path.suffix}")


def output_failed(path, exc: OSError) -> OutputError:
    """One clear error for a failed write of ``path``."""
    if exc.errno in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT):
        why = "device full or file size limit reached"
    elif exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        why = "permission denied (read-only folder or file)"
    elif exc.errno == errno.ENOENT:
        why = "folder does not exist"
    else:
        why = exc.strerror or str(exc)
    return OutputError(f"{path}: cannot write: {why}")


def write_atomic(path, data: str | bytes) -> Path:
    """Write ``data`` to a temporary file next to ``path``, flush it to disk
    and move it into place: ``path`` is the old file or the new one, never a
    part. OSError (full device, read-only folder) becomes OutputError."""
    path = Path(path)
    tmp = temp_path_for(path)
    raw = data.encode("utf-8") if isinstance(data, str) else bytes(data)
    try:
        with open(tmp, "wb") as fh:
            fh.write(raw)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        _remove_quietly(tmp)
        raise output_failed(path, exc) from None
    except BaseException:
        _remove_quietly(tmp)
        raise
    return path


@contextmanager
def replaced_when_done(path: Path):
    """A temporary path next to ``path`` for a writer that takes a file name
    (openpyxl, laspy): moved onto ``path`` when the block ends, removed
    whatever happens; an OSError becomes OutputError naming ``path``."""
    tmp = temp_path_for(path)
    try:
        yield tmp
        os.replace(tmp, path)
    except OSError as exc:
        raise output_failed(path, exc) from None
    finally:
        _remove_quietly(tmp)


def _remove_quietly(path: Path) -> None:
    try:
        path.unlink()
    except OSError:
        pass

MEASUREMENT_PROPERTIES = (
    "kind", "frame_ts", "span_id", "chainage_m", "conductor_id", "clearance_m", "ground_alt_m",
    "ground_class", "threshold_m", "status", "observed_depth_m", "design_clearance_m", "review",
    "rules",
    # additions
    "measurement_id", "run_id", "margin_m", "review_note",
    # the status at the rule's design condition (null: no design clearance)
    "design_status",
    # issue 24: frame_ts as UTC ISO 8601 (what a spreadsheet or GIS reads as a time)
    "frame_time",
)
VIOLATION_PROPERTIES = (
    "kind", "id", "ground_class", "min_clearance_m", "threshold_m", "span_id", "chainage_m",
    "first_ts", "last_ts", "frames", "status", "review", "rules",
    # additions
    "run_id", "review_note",
    # an obstacle seen only in part (min_clearance_m null, status suspected):
    # why it is suspected ("top outside the view"; null for a measured
    # track), the seen part's top height (ellipsoidal), its plan distance to
    # the conductor
    "suspected_reason", "seen_top_alt_m", "plan_distance_m",
    # issue 23: survey (found at survey time) or design (only at the design
    # condition: min_clearance_m is then the design clearance); the severity
    # grade; for trees the growth forecast (years at growth_m_per_year)
    "condition", "grade", "years_to_violation", "growth_m_per_year",
    # which rate: "measured" (the tree across two surveys of an archive) or "rule"
    "growth_source",
    # issue 24: first_ts / last_ts as UTC ISO 8601
    "first_seen", "last_seen",
    # issue 24: the id of the track's photo (`audit evidence`, audit/photos.py; null: none kept)
    "photo_id",
)
FORECAST_PROPERTIES = (
    "kind", "id", "ground_class", "min_clearance_m", "threshold_m", "span_id", "chainage_m",
    "first_ts", "last_ts", "frames", "grade", "years_to_violation", "growth_m_per_year", "growth_source",
    "rules", "run_id",
    "first_seen", "last_seen",
)
FALL_IN_PROPERTIES = (
    "kind", "id", "span_id", "chainage_m", "conductor_id", "tree_height_m", "horizontal_distance_m",
    "margin_m", "excess_m", "first_ts", "last_ts", "frames", "rules", "run_id",
    "first_seen", "last_seen",
)
# issue 23: an object inside the wind-swing distance of a swung edge
# conductor; the position is the swung conductor point
WIND_SWING_PROPERTIES = (
    "kind", "id", "span_id", "chainage_m", "conductor_id", "side", "ground_class", "horizontal_clearance_m",
    "clearance_3d_m", "required_m", "margin_m", "deficit_m", "blowout_deg", "design_wind_ms", "status", "grade",
    "first_ts", "last_ts", "frames", "rules", "run_id", "first_seen", "last_seen",
)
PROPERTIES = {"measurement": MEASUREMENT_PROPERTIES, "violation": VIOLATION_PROPERTIES,
              "fall_in": FALL_IN_PROPERTIES, "forecast": FORECAST_PROPERTIES,
              "wind_swing": WIND_SWING_PROPERTIES}
COORDINATE_COLUMNS = ("longitude", "latitude", "height_m")

# Sub-millimetre on the ground: 1e-9 deg < 0.1 mm, heights to 0.1 mm.
_DEG_DIGITS, _H_DIGITS = 9, 4


def _num(value) -> float | None:
    """A JSON number (a float) or null: None, NaN and inf become None."""
    return None if value is None else json_number(float(value))


def _utc_iso(ts_ns: int) -> str:
    """A ns timestamp as UTC ISO 8601 to the millisecond (``...T05:46:40.200Z``)."""
    sec, ns = divmod(int(ts_ns), 1_000_000_000)
    t = _dt.datetime.fromtimestamp(sec, _dt.timezone.utc)
    return t.strftime("%Y-%m-%dT%H:%M:%S") + f".{ns // 1_000_000:03d}Z"


def _position(lon, lat, h) -> list[float] | None:
    lon, lat, h = _num(lon), _num(lat), _num(h)
    if lon is None or lat is None:
        return None
    pos = [round(lon, _DEG_DIGITS), round(lat, _DEG_DIGITS)]
    if h is not None:
        pos.append(round(h, _H_DIGITS))
    return pos


def _check_kind(kind: str | None) -> None:
    if kind is not None and kind != ALL and kind not in KINDS:
        raise StoreError(f"export kind '{kind}' is not one of {KINDS} (or '{ALL}')")


def kinds_of(kind: str | None) -> tuple[str, ...]:
    """The kinds an export request covers (None: the contract's two)."""
    _check_kind(kind)
    return DEFAULT_KINDS if kind is None else KINDS if kind == ALL else (kind,)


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
            "review_note": m["review_note"],
            "design_status": m.get("design_status"),
            "frame_time": _utc_iso(m["frame_ts"]),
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
            "review_note": t["review_note"],
        }
        ev = t.get("evidence")
        props.update({
            "suspected_reason": None if ev is None else ev.get("reason"),
            "seen_top_alt_m": None if ev is None else _num(ev.get("seen_top_alt_m")),
            "plan_distance_m": None if ev is None else _num(ev.get("plan_distance_m")),
            "condition": t.get("condition", "survey"),
            "grade": t.get("grade"),
            "years_to_violation": _num(t.get("years_to_violation")),
            "growth_m_per_year": _num(t.get("growth_m_per_year")),
            "growth_source": t.get("growth_source"),
            "first_seen": _utc_iso(t["first_ts"]),
            "last_seen": _utc_iso(t["last_ts"]),
        })
        photo = track_photo(store, t["id"], jpeg=False)
        props["photo_id"] = None if photo is None else int(photo["id"])
        yield props, _position(t["lon"], t["lat"], t["h"])


def forecast_records(store: FindingsStore, judgement_set: int | None = None,
                     status=None) -> Iterator[tuple[dict, list[float] | None]]:
    """(properties, position) per tree due to break its rule soon (growth forecast)."""
    for t in store.tracks(judgement_set=judgement_set, condition="forecast"):
        props = {"kind": "forecast", "id": t["id"], "ground_class": t["ground_class"],
                 "min_clearance_m": _num(t["min_clearance_m"]), "threshold_m": _num(t["threshold_m"]),
                 "span_id": t["span_id"], "chainage_m": _num(t["chainage_m"]), "first_ts": int(t["first_ts"]),
                 "last_ts": int(t["last_ts"]), "frames": int(t["frames"]), "grade": t["grade"],
                 "years_to_violation": _num(t["years_to_violation"]),
                 "growth_m_per_year": _num(t["growth_m_per_year"]), "growth_source": t.get("growth_source"),
                 "rules": t["rules_id"],
                 "run_id": int(t["run_id"]), "first_seen": _utc_iso(t["first_ts"]),
                 "last_seen": _utc_iso(t["last_ts"])}
        yield props, _position(t["lon"], t["lat"], t["h"])


def fall_in_records(store: FindingsStore, judgement_set: int | None = None,
                    status=None) -> Iterator[tuple[dict, list[float] | None]]:
    """(properties, position) per fall-in finding; the position is the crown top."""
    for f in store.fall_in(judgement_set=judgement_set):
        props = {"kind": "fall_in", "id": f["id"], "span_id": f["span_id"], "chainage_m": _num(f["chainage_m"]),
                 "conductor_id": f["conductor_id"], "tree_height_m": _num(f["tree_height_m"]),
                 "horizontal_distance_m": _num(f["horizontal_distance_m"]), "margin_m": _num(f["margin_m"]),
                 "excess_m": _num(f["excess_m"]), "first_ts": int(f["first_ts"]), "last_ts": int(f["last_ts"]),
                 "frames": int(f["frames"]), "rules": f["rules_id"], "run_id": int(f["run_id"]),
                 "first_seen": _utc_iso(f["first_ts"]), "last_seen": _utc_iso(f["last_ts"])}
        yield props, _position(f["lon"], f["lat"], f["h"])


def wind_swing_records(store: FindingsStore, judgement_set: int | None = None,
                       status=None) -> Iterator[tuple[dict, list[float] | None]]:
    """(properties, position) per wind-swing finding; the position is the swung conductor point."""
    for f in store.wind_swing(judgement_set=judgement_set):
        props = {"kind": "wind_swing", "id": f["id"], "span_id": f["span_id"], "chainage_m": _num(f["chainage_m"]),
                 "conductor_id": f["conductor_id"], "side": "right" if f["side"] > 0 else "left",
                 "ground_class": f["ground_class"],
                 **{k: _num(f[k]) for k in ("horizontal_clearance_m", "clearance_3d_m", "required_m", "margin_m",
                                            "deficit_m", "blowout_deg", "design_wind_ms")},
                 "status": f["status"], "grade": f["grade"], "first_ts": int(f["first_ts"]),
                 "last_ts": int(f["last_ts"]), "frames": int(f["frames"]), "rules": f["rules_id"],
                 "run_id": int(f["run_id"]), "first_seen": _utc_iso(f["first_ts"]),
                 "last_seen": _utc_iso(f["last_ts"])}
        yield props, _position(f["lon"], f["lat"], f["h"])


RECORDS = {"measurement": measurement_records, "violation": violation_records, "fall_in": fall_in_records,
           "forecast": forecast_records, "wind_swing": wind_swing_records}


def _check_statuses(status) -> None:
    if status is None:
        return
    values = [status] if isinstance(status, str) else list(status)
    bad = sorted(set(values) - set(STATUSES))
    if bad:
        raise StoreError(f"status {bad} not one of {STATUSES}")


def _records(store, kind, judgement_set, status=None):
    kinds = kinds_of(kind)
    _check_statuses(status)
    jset = _resolve(store, judgement_set)
    if jset is None:  # empty store: nothing judged yet
        return
    for k in kinds:
        # status filters measurements only; findings are always kept
        yield from RECORDS[k](store, jset, status=status if k == "measurement" else None)


def export_geojson(store: FindingsStore, *, kind: str | None = None,
                   judgement_set: int | None = None, status=None) -> dict:
    """An RFC 7946 FeatureCollection of measurements and/or violation tracks.

    kind: None (both), "measurement" or "violation". judgement_set: None for
    the latest set. status: measurement status(es) to keep (None: all;
    tracks are always kept). Dump it with ``dumps_geojson`` (no NaN tokens).
    """
    features = []
    for props, pos in _records(store, kind, judgement_set, status):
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
    cols: list[str] = []
    for k in kinds_of(kind):
        cols += [p for p in PROPERTIES[k] if p not in cols]
    return cols + list(COORDINATE_COLUMNS)


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return "" if math.isnan(value) else repr(value)
    return str(value)


def _flat(props: dict, pos) -> dict:
    """Properties with the position as longitude, latitude, height_m (None where unknown)."""
    lon, lat, h = (list(pos) + [None] * 3)[:3] if pos else (None, None, None)
    return {**props, "longitude": lon, "latitude": lat, "height_m": h}


def export_csv(store: FindingsStore, out_stream: IO[str], *, kind: str | None = None,
               judgement_set: int | None = None, status=None) -> int:
    """Write one CSV row per feature (header first) to a text stream; returns the row count.

    Columns: ``csv_columns(kind)``; a property a row's kind lacks, and null,
    are empty cells.
    """
    cols = csv_columns(kind)
    writer = csv.writer(out_stream, lineterminator="\n")
    writer.writerow(cols)
    n = 0
    for props, pos in _records(store, kind, judgement_set, status):
        row = _flat(props, pos)
        writer.writerow([_cell(row.get(c)) for c in cols])
        n += 1
    return n


def dumps_csv(store: FindingsStore, *, kind: str | None = None, judgement_set: int | None = None,
              status=None) -> str:
    """The CSV export as text (built whole before anything is written)."""
    buf = io.StringIO(newline="")
    export_csv(store, buf, kind=kind, judgement_set=judgement_set, status=status)
    return buf.getvalue()


def list_findings(store: FindingsStore, *, statuses=(VIOLATION, WARNING),
                  judgement_set: int | None = None, span=None, ground_class=None) -> dict:
    """What ``clearance audit list`` shows: violation tracks, the measurements
    of the given statuses, and counts per status over the whole set.

    span, ground_class: a value or a sequence of values; they filter the
    tracks and measurements listed (the counts stay those of the whole set).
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
    spans = None if span is None else ({span} if isinstance(span, str) else set(span))
    classes = None if ground_class is None else (
        {ground_class} if isinstance(ground_class, str) else set(ground_class))

    def keep(props):
        return ((spans is None or props["span_id"] in spans)
                and (classes is None or props["ground_class"] in classes))

    out["tracks"] = [_flat(p, q) for p, q in violation_records(store, jset) if keep(p)]
    if statuses:
        out["measurements"] = [_flat(p, q) for p, q in measurement_records(store, jset, status=statuses)
                               if keep(p)]
    return out


# --------------------------------------------------------------------------
# KML (Google Earth)
# --------------------------------------------------------------------------

KML_NS = "http://www.opengis.net/kml/2.2"
# KML colours are aabbggrr.
KML_STATUS_COLORS = {
    "violation": "ff0000ff", "warning": "ff00a5ff", "safe": "ff00b400", "unverified": "ff9e9e9e",
    "confirmed": "ff0000c8", "suspected": "ff00d7ff",
}
KML_ALTITUDE_MODE = "clampToGround"
KML_ALTITUDE_NOTE = (
    "Altitude: placemarks are clamped to the ground (altitudeMode clampToGround). Our heights are "
    "WGS 84 ellipsoidal; Google Earth's absolute mode means above mean sea level, and no geoid "
    "model is available offline to convert them (the geoid undulation is tens of metres), so no "
    "absolute altitude is written. The conductor's ellipsoidal height is kept as the height_m "
    "field and the clearance as clearance_m / min_clearance_m.")
# KML SimpleField has no 64-bit integer: ns timestamps travel as strings
# (a 32-bit int would overflow, a double would round them).
_KML_INT_FIELDS = {"frames", "measurement_id", "run_id", "photo_id"}
_KML_STRING_INTS = {"frame_ts", "first_ts", "last_ts"}
_KML_DOUBLE_FIELDS = {"chainage_m", "clearance_m", "ground_alt_m", "threshold_m", "observed_depth_m",
                      "design_clearance_m", "margin_m", "min_clearance_m", "height_m",
                      "seen_top_alt_m", "plan_distance_m", "years_to_violation", "growth_m_per_year",
                      "tree_height_m", "horizontal_distance_m", "excess_m",
                      "horizontal_clearance_m", "clearance_3d_m", "required_m", "deficit_m", "blowout_deg",
                      "design_wind_ms",
                      # the line's own layers (line_layers.py)
                      "length_m", "azimuth_deg", "sag_m", "span_length_m", "lowest_alt_m",
                      "sample_step_m", "chainage_from_m", "chainage_to_m",
                      # CSV coordinate columns
                      "longitude", "latitude"}
# UTC ISO 8601 text in GeoJSON, CSV and KML; DateTime fields in GeoPackage.
TIME_FIELDS = {"frame_time", "first_seen", "last_seen"}
# Grade colours (aabbggrr), most severe first; a grading's own grades beyond
# these take KML_GRADE_PALETTE by their place in its order.
KML_GRADE_COLORS = {"critical": "ff0000ff", "serious": "ff0080ff", "general": "ff00e6ff",
                    "forecast": "ffff9900"}
KML_GRADE_PALETTE = ("ff0000ff", "ff0080ff", "ff00e6ff", "ff00ff9e", "ffff9900", "ffff00c8")
UNGRADED = "ungraded"


def _kml_type(name: str) -> str:
    if name in _KML_INT_FIELDS:
        return "int"
    if name in _KML_DOUBLE_FIELDS:
        return "double"
    return "string"


def field_type(name: str) -> str:
    """The OGR field type of an export property: Integer64, Real, DateTime or
    String (the GeoPackage's columns, the CSV's .csvt, the GeoJSON schema)."""
    if name in _GPKG_INT_FIELDS:
        return "Integer64"
    if name in _KML_DOUBLE_FIELDS:
        return "Real"
    if name in TIME_FIELDS:
        return "DateTime"
    return "String"


def grade_order(store) -> list[str]:
    """The grades of the store's grading, most severe first (the stated
    default when no run recorded one)."""
    from ..analysis.grading import DEFAULT_GRADING

    for r in store.run_analysis():
        order = (r["design"] or {}).get("grading_order")
        if order:
            return list(order)
    return list(DEFAULT_GRADING.order)


def _grade_colors(order) -> dict[str, str]:
    return {g: KML_GRADE_COLORS.get(g, KML_GRADE_PALETTE[min(i, len(KML_GRADE_PALETTE) - 1)])
            for i, g in enumerate(order)}


def export_kml(store: FindingsStore, *, kind: str | None = None, judgement_set: int | None = None,
               status=None, corridor=None) -> str:
    """KML 2.2 text (Google Earth): a Folder ``violations`` holding one Folder
    per grade (``violations_critical``, ... in the grading's order, then
    ``violations_ungraded``), placemarks styled by grade; Folders ``fall_in``,
    ``forecast`` and one per measurement status, styled by status; every
    export property in typed ExtendedData (SchemaData), a TimeStamp per
    placemark.

    corridor: the corridor model of the findings (None: no line folders);
    given, Folders ``towers``, ``spans``, ``conductors`` and
    ``violation_extents`` (line_layers.py; extents styled by grade) follow.
    Altitude mode: clampToGround (KML_ALTITUDE_NOTE says why); features without
    a position are left out (the document's description counts them).
    """
    kinds_of(kind)
    _check_statuses(status)
    jset = _resolve(store, judgement_set)
    # Plain tags under a default xmlns on the root: the same document, without
    # ElementTree's per-element namespace resolution (3x faster to serialise).
    root = ET.Element("kml", xmlns=KML_NS)
    doc = _kml_el(root, "Document")
    _kml_el(doc, "name", f"clearance findings: {store.path.name}")
    rules = None if jset is None else store.judgement_set_rules(jset)
    records = [] if jset is None else list(_records(store, kind, jset, status))
    order = grade_order(store)
    seen = [p.get("grade") for p, _ in records if p["kind"] == "violation" and p.get("grade")]
    order += [g for g in dict.fromkeys(seen) if g not in order]
    colors = _grade_colors(order)
    _kml_styles(doc, colors)
    lines = {}
    if corridor is not None:
        from .line_layers import LINE_LAYERS, line_records

        lines = {LINE_LAYERS[k]: rows for k, rows in line_records(store, corridor, jset).items()}
    schemas = _kml_schemas(doc, with_lines=corridor is not None)

    folders: dict[str, object] = {}

    def folder(key, parent=doc):
        if key not in folders:
            f = _kml_el(parent, "Folder")
            _kml_el(f, "name", key)
            folders[key] = f
        return folders[key]

    left_out = 0
    n = 0
    kind_order = {"violation": 0, "wind_swing": 1, "fall_in": 2, "forecast": 3, "measurement": 4}
    rank = {g: i for i, g in enumerate(order)}
    for props, pos in sorted(records, key=lambda r: (kind_order[r[0]["kind"]],
                                                     rank.get(r[0].get("grade"), len(rank)))):
        if pos is None:
            left_out += 1
            continue
        k = props["kind"]
        if k == "violation":
            target = folder(f"violations_{props.get('grade') or UNGRADED}", folder("violations"))
        else:
            target = folder({"fall_in": "fall_in", "forecast": "forecast", "wind_swing": "wind_swing"}.get(k)
                            or f"measurements_{props['status']}")
        _kml_placemark(target, props, pos, schemas[k], _kml_style_of(props, colors))
        n += 1
    n_lines = 0
    for layer, rows in lines.items():
        target = folder(layer)
        for props, geom in rows:
            _kml_line_placemark(target, props, geom, schemas[props["kind"]], _kml_style_of(props, colors))
            n_lines += 1
    grades = ", ".join(f"{g} {_kml_color_name(c)}" for g, c in colors.items())
    desc = (f"Judgement set {jset}, rules {rules}. {n} placemarks"
            + (f"; {left_out} features without a position left out" if left_out else "")
            + (f"; {n_lines} placemarks of the line (towers, spans, conductors, violation extents) "
               f"from corridor model {corridor.line_id}" if corridor is not None
               else "; no corridor model: no towers, spans, conductors or violation extents")
            + f". Violation tracks styled by grade ({grades}; ungraded tracks: confirmed dark red, "
              "suspected yellow). Measurements styled by status: violation red, warning orange, safe "
              "green, unverified grey. " + KML_ALTITUDE_NOTE)
    name = doc.find("name")
    d = ET.Element("description")
    d.text = desc
    doc.insert(list(doc).index(name) + 1, d)
    if n + n_lines <= 5000:  # pretty for people; large files stay compact (and 2x faster)
        ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def _kml_color_name(color: str) -> str:
    return {"ff0000ff": "red", "ff0080ff": "orange", "ff00e6ff": "yellow", "ff00ff9e": "green",
            "ffff9900": "blue", "ffff00c8": "violet"}.get(color, color)


def _kml_style_of(props: dict, colors: dict) -> str:
    """The style id of a feature: its grade's for tracks and extents, else its status's."""
    if props["kind"] in ("violation", "violation_extent") and props.get("grade") in colors:
        return f"grade-{props['grade']}"
    if props["kind"] in ("tower", "span", "conductor"):
        return f"line-{props['kind']}"
    return f"status-{props.get('status') or 'suspected'}"


def _kml_el(parent, tag, text=None, **attrib):
    """A child element ``tag`` of ``parent`` with ``text`` and attributes."""
    e = ET.SubElement(parent, tag, attrib)
    if text is not None:
        e.text = text
    return e


# The line's own features: towers white, spans grey, conductors light blue.
_KML_LINE_COLORS = {"tower": "ffffffff", "span": "ff9e9e9e", "conductor": "ffffd080"}


def _kml_styles(doc, grade_colors: dict) -> None:
    """One Style per KML_STATUS_COLORS key (id status-KEY), per grade
    (grade-GRADE: icon and line) and per line feature (line-KIND)."""
    for key, color in KML_STATUS_COLORS.items():
        style = _kml_el(doc, "Style", id=f"status-{key}")
        icon = _kml_el(style, "IconStyle")
        _kml_el(icon, "color", color)
        _kml_el(icon, "scale", "1.2" if key in ("violation", "confirmed", "suspected") else "0.7")
        label = _kml_el(style, "LabelStyle")
        _kml_el(label, "scale", "0.8" if key in ("confirmed", "suspected") else "0")
    for grade, color in grade_colors.items():
        style = _kml_el(doc, "Style", id=f"grade-{grade}")
        icon = _kml_el(style, "IconStyle")
        _kml_el(icon, "color", color)
        _kml_el(icon, "scale", "1.3")
        _kml_el(_kml_el(style, "LabelStyle"), "scale", "0.8")
        line = _kml_el(style, "LineStyle")
        _kml_el(line, "color", color)
        _kml_el(line, "width", "5")
    for key, color in _KML_LINE_COLORS.items():
        style = _kml_el(doc, "Style", id=f"line-{key}")
        icon = _kml_el(style, "IconStyle")
        _kml_el(icon, "color", color)
        _kml_el(icon, "scale", "1.0")
        line = _kml_el(style, "LineStyle")
        _kml_el(line, "color", color)
        _kml_el(line, "width", "1.5" if key == "conductor" else "2")


def _kml_schemas(doc, with_lines: bool = False) -> dict:
    """One typed Schema per kind (its properties and height_m); returns kind -> properties."""
    kinds = dict(PROPERTIES)
    if with_lines:
        from .line_layers import LINE_PROPERTIES

        kinds.update(LINE_PROPERTIES)
    schemas = {}
    for k, props in kinds.items():
        schema = _kml_el(doc, "Schema", name=k, id=f"schema-{k}")
        for p in (*props, "height_m"):
            sf = _kml_el(schema, "SimpleField", name=p, type=_kml_type(p))
            _kml_el(sf, "displayName", p)
        schemas[k] = props
    return schemas


def _kml_label(props: dict) -> tuple[str, str, int]:
    """A feature's placemark name, description and time stamp (ns)."""
    k = props["kind"]
    if k == "violation":
        mc = props["min_clearance_m"]
        text = (f"{props['status']} violation, {props['ground_class']}: min clearance "
                f"{'unknown (top unseen)' if mc is None else f'{mc:.2f} m'} < "
                f"{props['threshold_m']} m, span {props['span_id']}, {props['frames']} frames"
                + (f", grade {props['grade']}" if props.get("grade") else ""))
        return str(props["id"]), text, props["first_ts"]
    if k == "fall_in":
        text = (f"fall-in risk: tree {props['tree_height_m']:.1f} m tall, "
                f"{props['horizontal_distance_m']:.1f} m beside conductor {props['conductor_id']} "
                f"(margin {props['margin_m']:g} m), span {props['span_id']}")
        return str(props["id"]), text, props["first_ts"]
    if k == "wind_swing":
        text = (f"wind swing {props['status']}: {props['ground_class']} {props['clearance_3d_m']:.2f} m from "
                f"conductor {props['conductor_id']} swung {props['blowout_deg']:.1f} deg at "
                f"{props['design_wind_ms']:g} m/s (required {props['required_m']:g} m), span {props['span_id']}"
                + (f", grade {props['grade']}" if props.get("grade") else ""))
        return str(props["id"]), text, props["first_ts"]
    if k == "forecast":
        text = (f"growth forecast: tree breaks {props['threshold_m']} m in "
                f"{props['years_to_violation']:.1f} years at {props['growth_m_per_year']:g} m/year, "
                f"span {props['span_id']}")
        return str(props["id"]), text, props["first_ts"]
    c = props["clearance_m"]
    name = f"{props['status']} {'-' if c is None else f'{c:.2f} m'}"
    t = props["threshold_m"]
    text = (f"{props['status']}: clearance {'-' if c is None else f'{c:.2f} m'}, "
            f"{props['ground_class'] or 'no surface seen'}, threshold "
            f"{'none' if t is None else f'{t:g} m'}, span {props['span_id']}")
    return name, text, props["frame_ts"]


def _kml_data(pm, props: dict, fields, height_m) -> None:
    """``props``' ``fields`` (and height_m) as the placemark's typed SchemaData."""
    ext = _kml_el(pm, "ExtendedData")
    sd = _kml_el(ext, "SchemaData", schemaUrl=f"#schema-{props['kind']}")
    values = dict(props)
    values["height_m"] = height_m
    for p in (*fields, "height_m"):
        v = values.get(p)
        if v is None:
            continue  # KML has no null: an absent field is unset
        _kml_el(sd, "SimpleData", repr(v) if isinstance(v, float) else str(v), name=p)


def _kml_placemark(folder, props: dict, pos, fields, style: str) -> None:
    """The Placemark of one feature at ``pos`` with its ``fields`` as SchemaData."""
    name, text, ts = _kml_label(props)
    pm = _kml_el(folder, "Placemark")
    _kml_el(pm, "name", name)
    if props.get("review"):
        text += f"; review: {props['review']}" + (f" ({props['review_note']})"
                                                  if props.get("review_note") else "")
    _kml_el(pm, "description", text)
    stamp = _kml_el(pm, "TimeStamp")
    _kml_el(stamp, "when", _utc_iso(ts))
    _kml_el(pm, "styleUrl", f"#{style}")
    _kml_data(pm, props, fields, pos[2] if len(pos) > 2 else None)
    point = _kml_el(pm, "Point")
    _kml_el(point, "altitudeMode", KML_ALTITUDE_MODE)
    _kml_el(point, "coordinates", f"{pos[0]!r},{pos[1]!r}")


def _kml_line_placemark(folder, props: dict, geom: dict, fields, style: str) -> None:
    """A tower, span, conductor or violation extent (line_layers.py), 2D and
    clamped to the ground like every placemark (KML_ALTITUDE_NOTE)."""
    k = props["kind"]
    name = {"tower": props.get("tower_id"), "span": props.get("span_id"),
            "conductor": f"{props.get('conductor_id')} {props.get('span_id')}"}.get(k) or str(props.get("id"))
    pm = _kml_el(folder, "Placemark")
    _kml_el(pm, "name", name)
    if k == "violation_extent":
        _kml_el(pm, "description",
                f"extent of {props['id']} on conductor {props['conductor_id']} ({props['conductor_source']}), "
                f"chainage {props['chainage_from_m']:.1f}-{props['chainage_to_m']:.1f} m of span "
                f"{props['span_id']}")
        span = _kml_el(pm, "TimeSpan")
        _kml_el(span, "begin", props["first_seen"])
        _kml_el(span, "end", props["last_seen"])
    _kml_el(pm, "styleUrl", f"#{style}")
    coords = geom["coordinates"]
    heights = [c[2] for c in ([coords] if geom["type"] == "Point" else coords) if len(c) > 2]
    _kml_data(pm, props, fields, min(heights) if heights else None)
    g = _kml_el(pm, geom["type"])
    if geom["type"] == "LineString":
        _kml_el(g, "tessellate", "1")   # follow the terrain between vertices
    _kml_el(g, "altitudeMode", KML_ALTITUDE_MODE)
    text = (f"{coords[0]!r},{coords[1]!r}" if geom["type"] == "Point"
            else " ".join(f"{c[0]!r},{c[1]!r}" for c in coords))
    _kml_el(g, "coordinates", text)


# --------------------------------------------------------------------------
# GeoPackage (QGIS), through pyogrio
# --------------------------------------------------------------------------

GPKG_LAYERS = {"measurement": "measurements", "violation": "violations", "fall_in": "fall_in",
               "forecast": "forecast", "wind_swing": "wind_swing"}
_GPKG_INT_FIELDS = {"frame_ts", "first_ts", "last_ts", "frames", "measurement_id", "run_id", "photo_id"}
_GPKG_FLOAT_FIELDS = _KML_DOUBLE_FIELDS
_OGR_TZ_UTC = 100   # GDAL's TZFlag for UTC: the DateTime is written with a Z


def export_gpkg(store: FindingsStore, path, *, kind: str | None = None,
                judgement_set: int | None = None, status=None, corridor=None) -> dict[str, int]:
    """Write a GeoPackage with a layer ``measurements`` and/or ``violations``
    (``fall_in``, ``forecast`` when asked for: Point Z, EPSG:4979: lon, lat,
    ellipsoidal height; the export properties as typed fields, 64-bit
    integers for ns timestamps, DateTime (UTC) for the ISO times, REAL for
    numbers even when every value is NULL).

    corridor: the corridor model of the findings; given, layers ``towers``
    (Point), ``spans`` (LineString), ``conductors`` and ``violation_extents``
    (LineString Z) follow (line_layers.py). The file is written next to
    ``path`` and moved into place, so an error leaves no half file; an
    existing file is replaced. Returns {layer: features}. Needs pyogrio (the
    ``audit`` extra); StoreError if it is missing.
    """
    try:
        import pyogrio.raw  # noqa: F401
        import shapely  # noqa: F401
        from pyproj import CRS
    except ImportError:
        raise StoreError("GeoPackage export needs pyogrio: pip install 'clearance-engine[audit]'") \
            from None
    kinds = kinds_of(kind)
    _check_statuses(status)
    path = check_output_path(path, store.path)
    jset = _resolve(store, judgement_set)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}.gpkg")  # GDAL picks the driver by suffix
    try:
        if tmp.exists():
            tmp.unlink()
    except OSError as exc:
        raise output_failed(path, exc) from None
    rules = "" if jset is None else store.judgement_set_rules(jset)
    wkt = CRS("EPSG:4979").to_wkt()
    meta = {"rules": rules or "-", "judgement_set": str(jset), "heights": "WGS 84 ellipsoidal (EPSG:4979)",
            "contract": "findings-export.md v1"}
    counts: dict[str, int] = {}
    try:
        for k in kinds:
            rows = [] if jset is None else list(
                RECORDS[k](store, jset, status=status if k == "measurement" else None))
            features = [(p, None if pos is None else {"type": "Point", "coordinates": pos}) for p, pos in rows]
            counts[GPKG_LAYERS[k]] = _gpkg_layer(tmp, GPKG_LAYERS[k], PROPERTIES[k], features, "Point Z",
                                                 wkt, meta, first=not counts)
        if corridor is not None:
            from .line_layers import LINE_LAYERS, LINE_PROPERTIES, line_records

            line_meta = {**meta, "corridor_line_id": corridor.line_id,
                         "corridor_model": corridor.source_path or "given in memory"}
            for k, features in line_records(store, corridor, jset).items():
                counts[LINE_LAYERS[k]] = _gpkg_layer(tmp, LINE_LAYERS[k], LINE_PROPERTIES[k], features,
                                                     _geometry_type(features, k), wkt, line_meta,
                                                     first=not counts)
        os.replace(tmp, path)
    except BaseException as exc:
        _remove_quietly(tmp)
        if isinstance(exc, (StoreError, KeyboardInterrupt, SystemExit)):
            raise
        if isinstance(exc, OSError):
            raise output_failed(path, exc) from None
        raise OutputError(f"{path}: cannot write the GeoPackage: {exc}") from None
    return counts


def _geometry_type(features, kind: str) -> str:
    """The OGR geometry type of a line layer: Z when every vertex has a height."""
    base = "Point" if kind == "tower" else "LineString"
    coords = [c for _, g in features
              for c in ([g["coordinates"]] if g["type"] == "Point" else g["coordinates"])]
    return f"{base} Z" if all(len(c) > 2 for c in coords) else base


def _gpkg_layer(tmp, layer: str, names, features, geometry_type: str, wkt: str, meta: dict, *,
                first: bool) -> int:
    """Write one layer of ``features`` ((properties, GeoJSON geometry or None))
    with fields ``names`` typed by field_type; returns the feature count."""
    import pyogrio.raw
    import shapely

    z = geometry_type.endswith(" Z")
    geoms = np.array([None if g is None else _shape(g, z) for _, g in features], dtype=object)
    wkb = (shapely.to_wkb(geoms, output_dimension=3 if z else 2) if len(features)
           else np.array([], dtype=object))
    data, masks, tz = [], [], {}
    for name in names:
        values = [p.get(name) for p, _ in features]
        ftype = field_type(name)
        mask = None
        if ftype == "Integer64":
            m = np.array([v is None for v in values], dtype=bool)
            data.append(np.array([0 if v is None else int(v) for v in values], dtype=np.int64))
            mask = m if m.any() else None
        elif ftype == "Real":
            data.append(np.array([np.nan if v is None else float(v) for v in values], dtype=np.float64))
        elif ftype == "DateTime":
            # naive UTC milliseconds, flagged UTC: GDAL writes "...Z"
            data.append(np.array(["NaT" if v is None else v.rstrip("Z") for v in values],
                                 dtype="datetime64[ms]"))
            tz[name] = np.full(len(values), _OGR_TZ_UTC, dtype=np.int32)
        else:
            data.append(np.array(values, dtype=object))
        masks.append(mask)     # Real: NaN -> NULL (nan_as_null)
    pyogrio.raw.write(
        str(tmp), wkb, data, list(names), field_mask=masks, layer=layer, driver="GPKG",
        geometry_type=geometry_type, crs=wkt, nan_as_null=True, gdal_tz_offsets=tz or None,
        # 1.2: readable by older GDAL / QGIS releases too.
        dataset_options={"VERSION": "1.2"} if first else None, layer_metadata=meta)
    return len(features)


def _shape(geom: dict, z: bool):
    """A shapely geometry of a GeoJSON geometry dict (NaN height where a Z layer has none)."""
    import shapely

    def pt(c):
        return (c[0], c[1], c[2] if len(c) > 2 else np.nan) if z else (c[0], c[1])

    if geom["type"] == "Point":
        return shapely.Point(*pt(geom["coordinates"]))
    return shapely.LineString([pt(c) for c in geom["coordinates"]])


# --------------------------------------------------------------------------
# typed sidecars and one file per kind
# --------------------------------------------------------------------------

SPLIT_FORMATS = ("geojson", "csv")
WKT_COLUMN = "WKT"   # GDAL's CSV driver reads a column of this name as the geometry
SCHEMA_SUFFIX = ".ogr_schema.json"
_LINE_GEOMETRY_LAYERS = ("spans", "conductors", "violation_extents")


def csvt_text(columns) -> str:
    """A GDAL ``.csvt`` sidecar: one line, the OGR type of each column in
    order (Integer64, Real, DateTime, String; WKT for the geometry column),
    so a column whose every cell is empty still reads as a number."""
    types = ["WKT" if c == WKT_COLUMN else field_type(c) for c in columns]
    return ",".join(f'"{t}"' for t in types) + "\n"


def csvt_path(path) -> Path:
    """The sidecar GDAL looks for: the CSV's name with ``.csvt``."""
    return Path(path).with_suffix(".csvt")


def geojson_schema(collection: dict, layer: str) -> dict | None:
    """An OGR_SCHEMA document (GDAL >= 3.11, open option ``-oo
    OGR_SCHEMA=FILE``) typing every property the collection's features carry:
    GDAL's GeoJSON reader otherwise types a property that is null in every
    feature as String. GDAL refuses a schema naming a field the file lacks, or
    none: an empty collection has no schema (None)."""
    names = list(dict.fromkeys(k for f in collection["features"] for k in f["properties"]))
    if not names:
        return None
    return {"layers": [{"name": layer, "schemaType": "Patch",
                        "fields": [{"name": n, "type": field_type(n)} for n in names]}]}


def schema_path(path) -> Path:
    path = Path(path)
    return path.with_name(path.stem + SCHEMA_SUFFIX)


def _schema_text(collection: dict, layer: str) -> str | None:
    schema = geojson_schema(collection, layer)
    return None if schema is None else json.dumps(schema, indent=1) + "\n"


def _write_or_drop(path: Path, text: str | None) -> Path:
    """Write ``text``; None (no schema) removes a sidecar left by an earlier
    export, which would no longer match its file."""
    if text is not None:
        return write_atomic(path, text)
    _remove_quietly(path)
    return path


def _csv_text(columns, rows) -> str:
    buf = io.StringIO(newline="")
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([_cell(row.get(c)) for c in columns])
    return buf.getvalue()


def _wkt(geom: dict | None) -> str | None:
    import shapely

    if geom is None:
        return None
    z = all(len(c) > 2 for c in ([geom["coordinates"]] if geom["type"] == "Point" else geom["coordinates"]))
    return shapely.to_wkt(_shape(geom, z), rounding_precision=-1)


def split_files(store: FindingsStore, fmt: str, *, kind: str | None = None, judgement_set: int | None = None,
                status=None, corridor=None) -> dict[str, tuple[str, int]]:
    """{file name: (text, features)} of a per-kind export: one file per
    finding kind (default every kind, ``kind`` keeps one) and, with the
    corridor model, one per line layer (towers, spans, conductors,
    violation_extents). GeoJSON files are FeatureCollections of one kind,
    each with its OGR_SCHEMA sidecar; CSV files have their ``.csvt``, the
    line layers' geometry in a WKT column (lon lat h)."""
    if fmt not in SPLIT_FORMATS:
        raise StoreError(f"--split writes {' or '.join(SPLIT_FORMATS)}, not '{fmt}'")
    kinds = KINDS if kind is None else kinds_of(kind)
    _check_statuses(status)
    jset = _resolve(store, judgement_set)
    layers: list[tuple[str, tuple, list]] = []  # (layer, properties, [(props, GeoJSON geometry)])
    for k in kinds:
        rows = [] if jset is None else RECORDS[k](store, jset, status=status if k == "measurement" else None)
        layers.append((GPKG_LAYERS[k], PROPERTIES[k],
                       [(p, None if pos is None else {"type": "Point", "coordinates": pos}) for p, pos in rows]))
    if corridor is not None:
        from .line_layers import LINE_LAYERS, LINE_PROPERTIES, line_records

        layers += [(LINE_LAYERS[k], LINE_PROPERTIES[k], feats)
                   for k, feats in line_records(store, corridor, jset).items()]
    files: dict[str, tuple[str, int]] = {}
    for layer, names, feats in layers:
        if fmt == "geojson":
            collection = {"type": "FeatureCollection",
                          "features": [{"type": "Feature", "geometry": g, "properties": p} for p, g in feats]}
            files[f"{layer}.geojson"] = (dumps_geojson(collection), len(feats))
            files[f"{layer}{SCHEMA_SUFFIX}"] = (_schema_text(collection, layer), 0)
            continue
        if layer not in _LINE_GEOMETRY_LAYERS:   # points: the contract's coordinate columns
            cols = list(names) + list(COORDINATE_COLUMNS)
            rows = [_flat(p, None if g is None else g["coordinates"]) for p, g in feats]
        else:
            cols = list(names) + [WKT_COLUMN]
            rows = [{**p, WKT_COLUMN: _wkt(g)} for p, g in feats]
        files[f"{layer}.csv"] = (_csv_text(cols, rows), len(feats))
        files[f"{layer}.csvt"] = (csvt_text(cols), 0)
    return files


def export_split(store: FindingsStore, out_dir, fmt: str, *, kind: str | None = None,
                 judgement_set: int | None = None, status=None, corridor=None) -> dict[str, int]:
    """Write split_files into the folder ``out_dir`` (made when its parent
    exists); returns {data file: features}. Every file is built before the
    first is written and each is written whole (write_atomic); none may be
    the store or one of its files."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: is a file; --split --out needs a folder")
    if not out.exists() and not out.parent.is_dir():
        raise OutputError(f"{out}: output folder {out.parent} does not exist")
    files = split_files(store, fmt, kind=kind, judgement_set=judgement_set, status=status, corridor=corridor)
    if not out.exists():
        try:
            out.mkdir()
        except OSError as exc:
            raise output_failed(out, exc) from None
    targets = {name: check_output_path(out / name, store.path) for name in files}
    for name, (text, _) in files.items():
        _write_or_drop(targets[name], text)
    return {name: n for name, (_, n) in files.items() if not name.endswith((".csvt", SCHEMA_SUFFIX))}


def write_geojson_file(path, collection: dict, store_path=None) -> list[Path]:
    """The collection to ``path`` and its OGR_SCHEMA sidecar beside it
    (layer: the file's stem, as GDAL names it); returns both paths. Neither
    may be the store ``store_path`` or one of its files."""
    path = Path(path)
    side = schema_path(path)
    if store_path is not None:
        check_output_path(path, store_path), check_output_path(side, store_path)
    text = dumps_geojson(collection)
    return [write_atomic(path, text), _write_or_drop(side, _schema_text(collection, path.stem))]


def write_csv_file(path, text: str, kind: str | None = None, store_path=None) -> list[Path]:
    """The CSV text to ``path`` and its ``.csvt`` beside it; returns both paths."""
    path = Path(path)
    side = csvt_path(path)
    if store_path is not None:
        check_output_path(path, store_path), check_output_path(side, store_path)
    out = [write_atomic(path, text)]
    if side != path:
        out.append(write_atomic(side, csvt_text(csv_columns(kind))))
    return out
