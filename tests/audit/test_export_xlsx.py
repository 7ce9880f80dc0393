"""XLSX export (issue 24, item 3), read back with openpyxl."""
from __future__ import annotations

import datetime as dt
import hashlib
import re
import sys
import zipfile
from pathlib import Path

import pytest

openpyxl = pytest.importorskip("openpyxl", reason="openpyxl (the audit extra) not installed")

from clearance_engine.audit.export_xlsx import MANIFEST_COLUMNS, REGISTER_SHEET_COLUMNS, SHEETS, write_xlsx  # noqa: E402
from clearance_engine.audit.register import (
    COVERAGE_COLUMNS,
    REFLY_COLUMNS,
    REGISTER_COLUMNS,
    SPAN_COLUMNS,
    register_rows,
)
from clearance_engine.audit.store import FindingsStore  # noqa: E402
from clearance_engine.errors import OutputError, StoreError  # noqa: E402
from clearance_engine.geo.corridor import load_corridor  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from test_audit_review import CORRIDOR, build_flight_store  # noqa: E402

NUMBER_COLUMNS = ("latitude", "longitude", "altitude_m", "tower_distance_m", "clearance_m",
                  "required_m", "deficit_m")
TEXT_COLUMNS = ("track_id", "span_id", "nearest_tower", "conductor_id", "class", "review",
                "review_note")


@pytest.fixture(scope="module")
def db(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("xlsx") / "flight.sqlite"
    s = build_flight_store(path)
    (t,) = s.tracks()
    s.set_review("violation", t["id"], "accepted", "crew confirmed")
    s.close()
    return path


@pytest.fixture(scope="module")
def corridor():
    return load_corridor(CORRIDOR)


@pytest.fixture(scope="module")
def book(db, corridor, tmp_path_factory):
    out = tmp_path_factory.mktemp("xlsx-out") / "findings.xlsx"
    with FindingsStore(db, readonly=True) as store:
        counts = write_xlsx(store, out, corridor)
        expected = register_rows(store, corridor)
        tracks = store.tracks()
    return out, counts, expected, tracks


def _rows(ws) -> tuple[list, list[tuple]]:
    values = list(ws.iter_rows(values_only=True))
    return list(values[0]), values[1:]


def test_sheets_headers_frozen_and_widths(book):
    out, counts, _, _ = book
    wb = openpyxl.load_workbook(out)
    assert wb.sheetnames == list(SHEETS)
    headers = {"register": REGISTER_SHEET_COLUMNS, "spans": SPAN_COLUMNS, "coverage": COVERAGE_COLUMNS,
               "refly": REFLY_COLUMNS, "manifest": MANIFEST_COLUMNS}
    for name in SHEETS:
        ws = wb[name]
        header, data = _rows(ws)
        assert header == list(headers[name]), name
        assert len(data) == counts[name], name
        assert ws.freeze_panes == "A2", name
        assert all(c.font.bold for c in ws[1]), name
        for i, col in enumerate(header, start=1):
            width = ws.column_dimensions[openpyxl.utils.get_column_letter(i)].width
            assert width >= len(col) + 2, (name, col, width)
    assert counts["coverage"] == 18  # every conductor of the demo corridor
    assert not list(out.parent.glob(".*tmp*")), "temporary file left behind"


def test_register_sheet_row_per_violation_with_typed_cells(book):
    out, _, expected, tracks = book
    ws = openpyxl.load_workbook(out)["register"]
    header, data = _rows(ws)
    assert len(data) == len(tracks) == len(expected) == 1
    row = dict(zip(header, data[0]))
    exp = expected[0]
    assert set(row) == set(REGISTER_SHEET_COLUMNS) and row["photo"] is None   # no photos in this store
    for col in NUMBER_COLUMNS:
        assert isinstance(row[col], (int, float)) and not isinstance(row[col], bool), col
        assert row[col] == pytest.approx(exp[col], abs=1e-9), col
    for col in TEXT_COLUMNS:
        assert row[col] == exp[col] and isinstance(row[col], str), col
    assert row["track_id"] == tracks[0]["id"] and row["conductor_id"] == "2C"
    for col in ("first_seen", "last_seen"):
        assert isinstance(row[col], dt.datetime), col
        stamp = dt.datetime.fromtimestamp(tracks[0][col.replace("seen", "ts")] / 1e9, dt.timezone.utc)
        assert row[col] == stamp.replace(tzinfo=None), col
    cells = {h: c for h, c in zip(header, ws[2])}
    assert "yyyy" in cells["first_seen"].number_format and ".000" in cells["first_seen"].number_format
    assert cells["latitude"].number_format == "0.000000000"
    # in the file a date serial (t="n"), not text: every spreadsheet reads it as a date
    col = openpyxl.utils.get_column_letter(header.index("first_seen") + 1)
    with zipfile.ZipFile(out) as z:
        sheet = z.read("xl/worksheets/sheet1.xml").decode()
    m = re.search(rf'<c r="{col}2" s="\d+" t="n"><v>([0-9.]+)</v>', sheet)
    assert m, f"{col}2 is not a number cell"
    serial = dt.datetime(1899, 12, 30) + dt.timedelta(days=float(m.group(1)))
    assert abs(serial - row["first_seen"]) < dt.timedelta(milliseconds=1)
    # empty cells for what is not known yet
    assert row["design_clearance_m"] is None and row["grade"] is None and row["reviewer"] is None


def test_coverage_refly_and_manifest_sheets(book):
    out, _, _, _ = book
    wb = openpyxl.load_workbook(out)
    header, data = _rows(wb["coverage"])
    cov = [dict(zip(header, r)) for r in data]
    measured = {(r["span_id"], r["conductor_id"]) for r in cov if r["measured"] is True}
    assert measured == {("T1-T2", "1C"), ("T1-T2", "2C")}
    assert all(isinstance(r["judged_fraction"], (int, float)) for r in cov)
    header, data = _rows(wb["refly"])
    reasons = [dict(zip(header, r))["reason"] for r in data]
    assert reasons.count("not inspected") == 16
    header, data = _rows(wb["manifest"])
    kv = {(r[0], r[1]): r[2] for r in data}
    assert kv[(1, "local_crs")] == "EPSG:4547"
    assert kv[(1, "voltage_kv")] == 220 and kv[(1, "plugin.test")] == "1"
    assert kv[(1, "extra.scene")] == "audit-test"
    assert isinstance(kv[(1, "started_at")], dt.datetime)
    assert kv[(None, "measurements.violation")] == 30 and kv[(None, "tracks.confirmed")] == 1
    assert not any(isinstance(v, str) and v.startswith("{") for v in kv.values()), "JSON in manifest"


def test_replaces_an_existing_file_and_refuses_bad_targets(db, corridor, tmp_path):
    out = tmp_path / "o.xlsx"
    out.write_bytes(b"old")
    digest = hashlib.sha256(db.read_bytes()).hexdigest()
    with FindingsStore(db, readonly=True) as store:
        write_xlsx(store, out, corridor)
        assert openpyxl.load_workbook(out).sheetnames == list(SHEETS)
        with pytest.raises(OutputError, match="does not exist"):
            write_xlsx(store, tmp_path / "missing" / "o.xlsx", corridor)
        with pytest.raises(OutputError, match="is the findings store"):
            write_xlsx(store, db, corridor)
    assert hashlib.sha256(db.read_bytes()).hexdigest() == digest
    assert not (tmp_path / "missing").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.xlsx"]


def test_without_corridor_and_on_an_empty_store(db, tmp_path):
    with FindingsStore(db, readonly=True) as store:
        counts = write_xlsx(store, tmp_path / "nc.xlsx", None)
    assert counts["register"] == 1 and counts["coverage"] == 2  # only what was measured
    header, data = _rows(openpyxl.load_workbook(tmp_path / "nc.xlsx")["register"])
    assert dict(zip(header, data[0]))["nearest_tower"] is None
    with FindingsStore(tmp_path / "empty.sqlite") as empty:
        counts = write_xlsx(empty, tmp_path / "e.xlsx", None)
    assert counts["register"] == counts["coverage"] == counts["refly"] == 0
    wb = openpyxl.load_workbook(tmp_path / "e.xlsx")
    assert _rows(wb["register"])[0] == list(REGISTER_SHEET_COLUMNS)


def test_audit_export_xlsx_writes_the_register_from_the_cli(db, tmp_path):
    from click.testing import CliRunner

    from clearance_engine.cli import main

    out = tmp_path / "register.xlsx"
    res = CliRunner().invoke(main, ["audit", "export", str(db), "--format", "xlsx", "--out", str(out),
                                    "--corridor", str(CORRIDOR)])
    assert res.exit_code == 0, res.output
    assert f"-> {out}" in res.output
    wb = openpyxl.load_workbook(out, read_only=True)
    header, rows = _rows(wb["register"])
    with FindingsStore(db, readonly=True) as store:
        want = [r["track_id"] for r in register_rows(store, load_corridor(CORRIDOR))]
    assert [r[header.index("track_id")] for r in rows] == want and want
    # a binary deliverable is never written to standard output
    res = CliRunner().invoke(main, ["audit", "export", str(db), "--format", "xlsx"])
    assert res.exit_code == 2 and "needs --out" in res.output
