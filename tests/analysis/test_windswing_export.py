"""Every field issue 23 added, read back from the files: GeoJSON, CSV (through
``clearance audit export``) and GeoPackage (opened with sqlite3, the format
being SQLite): design_clearance_m / design_status on measurements,
condition / grade / years_to_violation / growth_m_per_year on violations,
the fall_in, forecast and wind_swing kinds; and wind_swing through the line
archive."""
from __future__ import annotations

import csv
import json
import sqlite3

import pytest
from click.testing import CliRunner
from test_design_engine import _frame
from test_windswing import corridor as _corridor_fixture  # noqa: F401  (fixture)
from test_windswing import engine_on, run_frames, scene

from clearance_engine.analysis.conditions import parse_conditions
from clearance_engine.analysis.design import design_model
from clearance_engine.audit.export import PROPERTIES, WIND_SWING_PROPERTIES
from clearance_engine.audit.store import FindingsStore
from clearance_engine.cli import main
from clearance_engine.rules import load_ruleset

corridor = _corridor_fixture

NEW_FIELDS = {
    "measurement": ("design_clearance_m", "design_status"),
    "violation": ("condition", "grade", "years_to_violation", "growth_m_per_year"),
    "fall_in": ("tree_height_m", "horizontal_distance_m", "margin_m", "excess_m", "conductor_id"),
    "forecast": ("grade", "years_to_violation", "growth_m_per_year", "min_clearance_m"),
    "wind_swing": ("conductor_id", "side", "ground_class", "horizontal_clearance_m", "clearance_3d_m",
                   "required_m", "margin_m", "deficit_m", "blowout_deg", "design_wind_ms", "status", "grade"),
}
LAYERS = {"measurement": "measurements", "violation": "violations", "fall_in": "fall_in",
          "forecast": "forecast", "wind_swing": "wind_swing"}


@pytest.fixture(scope="module")
def db(tmp_path_factory, corridor):
    """One run with every kind: a tree breaking its rule only at the design
    condition, a tall tree beside the line (fall-in), a tree due within the
    forecast window, a building inside the wind-swing distance."""
    tmp = tmp_path_factory.mktemp("wexport")
    rs = load_ruleset("gb50545", 220)
    store, engine = engine_on(tmp / "f.db", corridor, rs)
    engine.design = design_model(corridor, parse_conditions({"conductor_temperature_c": 10.0}))
    with store:
        run_frames(engine, [_frame(corridor, tree_clearance_m=5.3, beside=(24.0, 18.0))] * 2
                   + [_frame(corridor, tree_clearance_m=6.0)] * 2
                   + [scene(corridor, building=(-13.0, 10.0))] * 2)
        counts = {k: len(v) for k, v in (("violation", store.tracks()),
                                         ("forecast", store.tracks(condition="forecast")),
                                         ("fall_in", store.fall_in()), ("wind_swing", store.wind_swing()))}
    assert all(n >= 1 for n in counts.values()), counts
    return tmp / "f.db"


def _export(db, fmt, out, kind="all"):
    r = CliRunner().invoke(main, ["audit", "export", str(db), "--format", fmt, "--kind", kind, "--out", str(out)])
    assert r.exit_code == 0, r.output


def test_geojson_file_has_every_new_field_with_values(db, tmp_path):
    _export(db, "geojson", tmp_path / "all.geojson")
    feats = json.loads((tmp_path / "all.geojson").read_text())["features"]
    by_kind: dict = {}
    for f in feats:
        by_kind.setdefault(f["properties"]["kind"], []).append(f["properties"])
    assert set(by_kind) == set(NEW_FIELDS)
    for kind, fields in NEW_FIELDS.items():
        assert list(by_kind[kind][0]) == list(PROPERTIES[kind]), kind
        for name in fields:
            assert any(p[name] is not None for p in by_kind[kind]), (kind, name)
    (w,) = by_kind["wind_swing"]
    assert w["status"] == "violation" and w["side"] == "left" and w["clearance_3d_m"] < w["required_m"]
    assert w["deficit_m"] == pytest.approx(w["required_m"] - w["clearance_3d_m"])
    only = json.loads(CliRunner().invoke(main, ["audit", "export", str(db), "--format", "geojson",
                                                "--kind", "wind_swing"]).output)["features"]
    assert [f["properties"]["kind"] for f in only] == ["wind_swing"]
    assert len(only[0]["geometry"]["coordinates"]) == 3


def test_csv_file_has_every_new_field_with_the_geojson_values(db, tmp_path):
    _export(db, "csv", tmp_path / "all.csv")
    _export(db, "geojson", tmp_path / "all.geojson")
    rows = list(csv.DictReader((tmp_path / "all.csv").open(newline="", encoding="utf-8")))
    feats = json.loads((tmp_path / "all.geojson").read_text())["features"]
    assert len(rows) == len(feats)
    for kind, fields in NEW_FIELDS.items():
        mine = [r for r in rows if r["kind"] == kind]
        assert mine, kind
        for name in fields:
            assert any(r[name] != "" for r in mine), (kind, name)
    for rec, f in zip(rows, feats):
        for name, value in f["properties"].items():
            assert rec[name] == ("" if value is None else str(value)), name


def test_gpkg_read_back_with_sqlite(db, tmp_path):
    pytest.importorskip("pyogrio")
    out = tmp_path / "all.gpkg"
    _export(db, "gpkg", out)
    con = sqlite3.connect(out)
    try:
        layers = {r[0] for r in con.execute("SELECT table_name FROM gpkg_contents")}
        assert set(LAYERS.values()) <= layers
        for kind, fields in NEW_FIELDS.items():
            cols = [r[1] for r in con.execute(f'PRAGMA table_info("{LAYERS[kind]}")')]
            assert [c for c in cols if c in PROPERTIES[kind]] == list(PROPERTIES[kind]), kind
            for name in fields:
                n = con.execute(f'SELECT count(*) FROM "{LAYERS[kind]}" WHERE "{name}" IS NOT NULL').fetchone()[0]
                assert n >= 1, (kind, name)
        row = con.execute('SELECT status, clearance_3d_m, required_m, deficit_m, blowout_deg, design_wind_ms '
                          'FROM wind_swing').fetchone()
        with FindingsStore(db, readonly=True) as s:
            (f,) = s.wind_swing()
        assert row == ("violation", pytest.approx(f["clearance_3d_m"]), 5.0, pytest.approx(f["deficit_m"]),
                       pytest.approx(f["blowout_deg"]), 23.5)
        types = {r[1]: r[2] for r in con.execute('PRAGMA table_info("wind_swing")')}
        assert types["clearance_3d_m"] in ("REAL", "DOUBLE") and types["frames"].startswith(("INT", "MEDIUMINT"))
    finally:
        con.close()


def test_kml_has_a_wind_swing_folder(db):
    import xml.etree.ElementTree as ET

    from clearance_engine.audit.export import KML_NS, export_kml

    with FindingsStore(db, readonly=True) as s:
        root = ET.fromstring(export_kml(s, kind="wind_swing").encode())
    k = f"{{{KML_NS}}}"
    folders = {f.find(f"{k}name").text: len(list(f.iter(f"{k}Placemark"))) for f in root.iter(f"{k}Folder")}
    assert folders == {"wind_swing": 1}
    assert "wind swing violation: building" in ET.tostring(root, encoding="unicode")


def test_export_contract_doc_lists_every_new_field(repo_root):
    doc = (repo_root / "docs" / "AUDIT.md").read_text(encoding="utf-8")
    for kind, fields in NEW_FIELDS.items():
        for name in fields:
            assert f"`{name}`" in doc, (kind, name)
    assert "`wind_swing`" in doc and set(WIND_SWING_PROPERTIES) >= set(NEW_FIELDS["wind_swing"])


def test_archive_merges_wind_swing_with_the_run_prefix(db, tmp_path):
    from clearance_engine.fleet.archive import merge

    arch = tmp_path / "archive.db"
    merge([db], arch)
    merge([db], arch)                      # unchanged: nothing added
    with FindingsStore(arch, readonly=True) as a, FindingsStore(db, readonly=True) as s:
        (src,) = s.wind_swing()
        (got,) = a.wind_swing()
        (fall,) = a.fall_in()
        run = got["run_id"]
        assert got["id"] == f"R{run}:{src['tracker_id']}" and fall["id"].startswith(f"R{run}:")
        assert got["clearance_3d_m"] == src["clearance_3d_m"] and got["status"] == src["status"]
        assert a.summary()["wind_swing"] == 1
        assert a.wind_swing_observed()["observed_m"] == s.wind_swing_observed()["observed_m"] > 0
