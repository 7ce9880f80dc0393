"""XLSX workbook of a findings store (issue 24, item 3), through openpyxl.

Sheets: ``register`` (one row per violation track, register.REGISTER_COLUMNS,
then the track's photo where the run kept one: audit/photos.py),
``spans``, ``coverage`` (every conductor of the corridor), ``refly`` and
``manifest`` (key / value rows per run, not JSON). Cells are typed: numbers
are numbers, times are datetimes in UTC (Excel has no time zones; the
header says UTC in a comment), empty for null. Every sheet has a frozen,
bold header row, an autofilter and column widths fitted to the text.

openpyxl is imported inside ``write_xlsx`` only (the ``audit`` extra), so
the core imports without it.
"""
from __future__ import annotations

import datetime as _dt
import json

from ..errors import StoreError
from .export import _resolve, check_output_path, replaced_when_done
from .register import (
    COVERAGE_COLUMNS,
    REFLY_COLUMNS,
    REGISTER_COLUMNS,
    SPAN_COLUMNS,
    coverage_rows,
    refly_rows,
    register_rows,
    span_rows,
)
from .photos import track_photo
from .store import FindingsStore

SHEETS = ("register", "spans", "coverage", "refly", "manifest")
MANIFEST_COLUMNS = ("run_id", "key", "value")
TIME_FORMAT = "yyyy-mm-dd hh:mm:ss.000"
DEG_FORMAT = "0.000000000"
M_FORMAT = "0.000"
FRACTION_FORMAT = "0.0%"
_TIME_KEYS = {"first_seen", "last_seen", "started_at", "ended_at"}
_DEG_KEYS = {"latitude", "longitude"}
_FRACTION_KEYS = {"judged_fraction"}
_MIN_WIDTH, _MAX_WIDTH = 8, 60


def _utc_naive(text: str | None) -> _dt.datetime | None:
    """An ISO 8601 time as a naive UTC datetime (what a spreadsheet cell holds)."""
    if text is None:
        return None
    t = _dt.datetime.fromisoformat(text[:-1] + "+00:00" if text.endswith("Z") else text)
    if t.tzinfo is not None:
        t = t.astimezone(_dt.timezone.utc).replace(tzinfo=None)
    return t


def _scalar(value):
    """A manifest value as one cell: numbers and text as they are, lists and
    dicts as compact JSON text."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return json.dumps(value, sort_keys=True, separators=(",", ":"))


def manifest_rows(store: FindingsStore, corridor, judgement_set: int | None) -> list[dict]:
    """Key / value rows (MANIFEST_COLUMNS): the store's, then each run's
    manifest field by field (run_id empty for the store-wide keys)."""
    summary = store.summary()
    rows = [
        {"run_id": None, "key": "store", "value": str(store.path)},
        {"run_id": None, "key": "schema_version", "value": summary["schema_version"]},
        {"run_id": None, "key": "judgement_set", "value": judgement_set},
        {"run_id": None, "key": "rules",
         "value": None if judgement_set is None else store.judgement_set_rules(judgement_set)},
        {"run_id": None, "key": "corridor_line_id", "value": None if corridor is None else corridor.line_id},
        {"run_id": None, "key": "corridor_used",
         "value": "none (nearest tower and coverage of unmeasured conductors unknown)"
         if corridor is None else (corridor.source_path or "given in memory")},
        {"run_id": None, "key": "frames", "value": summary["frames"]},
        {"run_id": None, "key": "degraded_frames", "value": summary["degraded_frames"]},
    ]
    rows += [{"run_id": None, "key": f"measurements.{k}", "value": v}
             for k, v in summary["measurements"].items()]
    rows += [{"run_id": None, "key": f"tracks.{k}", "value": v} for k, v in summary["tracks"].items()]
    for run in store.runs():
        rid = run["id"]
        for key in ("run_key", "started_at", "ended_at", "end_reason"):
            rows.append({"run_id": rid, "key": key, "value": run[key]})
        fields = store.manifest(rid).to_dict()
        for key in sorted(fields):
            if key in ("started_at", "extra", "plugins"):
                continue
            rows.append({"run_id": rid, "key": key, "value": _scalar(fields[key])})
        for name, version in fields["plugins"]:
            rows.append({"run_id": rid, "key": f"plugin.{name}", "value": version})
        for key in sorted(fields["extra"]):
            rows.append({"run_id": rid, "key": f"extra.{key}", "value": _scalar(fields["extra"][key])})
    return rows


def _sheet(wb, title: str, columns, rows: list[dict], bold) -> int:
    ws = wb.create_sheet(title)
    ws.append(list(columns))
    for cell in ws[1]:
        cell.font = bold
    widths = [len(c) for c in columns]
    time_valued = {"started_at", "ended_at"}  # manifest keys whose value is a time
    for r_i, row in enumerate(rows, start=2):
        for c_i, name in enumerate(columns, start=1):
            value = row.get(name)
            fmt = None
            if name in _TIME_KEYS or (name == "value" and row.get("key") in time_valued):
                value, fmt = _utc_naive(value), TIME_FORMAT
            elif isinstance(value, float):
                fmt = (DEG_FORMAT if name in _DEG_KEYS else FRACTION_FORMAT if name in _FRACTION_KEYS
                       else M_FORMAT)
            cell = ws.cell(row=r_i, column=c_i, value=value)
            if fmt is not None and value is not None:
                cell.number_format = fmt
            text = len(TIME_FORMAT) if isinstance(value, _dt.datetime) else len(str(value or ""))
            widths[c_i - 1] = max(widths[c_i - 1], text)
    from openpyxl.utils import get_column_letter

    for i, w in enumerate(widths, start=1):
        ws.column_dimensions[get_column_letter(i)].width = min(_MAX_WIDTH, max(_MIN_WIDTH, w + 2))
    ws.freeze_panes = "A2"
    if rows:
        ws.auto_filter.ref = ws.dimensions
    return len(rows)


PHOTO_COLUMN = "photo"
PHOTO_PX = (160, 120)           # shown size in the register; the JPEG keeps its own resolution
REGISTER_SHEET_COLUMNS = (*REGISTER_COLUMNS, PHOTO_COLUMN)


def _photos(ws, store: FindingsStore, register: list[dict]) -> int:
    """Each register row's photo (photos.track_photo) anchored in its
    ``photo`` cell (the last column), the row made tall enough; returns photos placed."""
    from io import BytesIO

    from openpyxl.drawing.image import Image
    from openpyxl.utils import get_column_letter

    letter = get_column_letter(REGISTER_SHEET_COLUMNS.index(PHOTO_COLUMN) + 1)
    ws.column_dimensions[letter].width = PHOTO_PX[0] / 7.0 + 1     # ~7 px per character width
    placed = 0
    for r_i, row in enumerate(register, start=2):
        photo = track_photo(store, row["track_id"])
        if photo is None:
            continue
        img = Image(BytesIO(photo["jpeg"]))
        img.width, img.height = PHOTO_PX
        ws.add_image(img, f"{letter}{r_i}")
        ws.row_dimensions[r_i].height = PHOTO_PX[1] * 0.75 + 4        # points (0.75 pt per px)
        placed += 1
    return placed


def write_xlsx(store: FindingsStore, path, corridor, *, judgement_set: int | None = None,
               bin_m: float = 1.0) -> dict[str, int]:
    """Write the workbook to ``path``; returns {sheet: data rows} and
    ``photos``: the register rows given their track's photo (column ``photo``).

    corridor: the corridor model the findings were judged against (see
    report.load_corridor_of), or None. judgement_set: None for the latest.
    bin_m: coverage bin (m). The file is written next to ``path`` and moved
    into place (an error leaves no half file; an existing file is
    replaced). StoreError when openpyxl is missing; OutputError (export.check_output_path)
    when the folder does not exist or ``path`` is the store or one of its files.
    """
    try:
        import openpyxl
        from openpyxl.comments import Comment
        from openpyxl.styles import Font
    except ImportError:
        raise StoreError("XLSX export needs openpyxl: pip install 'clearance-engine[audit]'") from None
    path = check_output_path(path, store.path)      # never the store or its -wal/-shm; folder exists
    jset = _resolve(store, judgement_set)
    rows = [] if jset is None else store.measurements(judgement_set=jset)
    register = register_rows(store, corridor, jset)
    cov = coverage_rows(store, corridor, jset, bin_m=bin_m, measurements=rows)
    tables = {
        "register": (REGISTER_SHEET_COLUMNS, register),
        "spans": (SPAN_COLUMNS, span_rows(store, corridor, jset, register=register,
                                          coverage_table=cov, measurements=rows)),
        "coverage": (COVERAGE_COLUMNS, cov),
        "refly": (REFLY_COLUMNS, refly_rows(cov)),
        "manifest": (MANIFEST_COLUMNS, manifest_rows(store, corridor, jset)),
    }
    wb = openpyxl.Workbook()
    wb.remove(wb.active)
    bold = Font(bold=True)
    counts = {name: _sheet(wb, name, cols, data, bold) for name, (cols, data) in tables.items()}
    reg = wb["register"]
    for cell in reg[1]:
        if cell.value in _TIME_KEYS:
            cell.comment = Comment("UTC", "clearance-engine")
    counts["photos"] = _photos(reg, store, register)
    wb.properties.title = f"clearance findings: {store.path.name}"
    wb.properties.creator = "clearance-engine"
    with replaced_when_done(path) as tmp:
        wb.save(tmp)
    return counts


__all__ = ["SHEETS", "MANIFEST_COLUMNS", "REGISTER_SHEET_COLUMNS", "manifest_rows", "write_xlsx"]
