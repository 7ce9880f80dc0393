"""Issue 24, item 7: the line's GIS layers (towers, spans, conductors, violation
extents), KML by grade, one file per kind (--split), ISO 8601 times and typed
all-null fields; read back by GDAL (ogrinfo, and pyogrio's GDAL for OGR_SCHEMA)."""
from __future__ import annotations

import csv
import datetime as dt
import io
import json
import sqlite3
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from clearance_engine.audit.export import (
    FALL_IN_PROPERTIES,
    GPKG_LAYERS,
    KINDS,
    MEASUREMENT_PROPERTIES,
    VIOLATION_PROPERTIES,
    csvt_text,
    export_geojson,
    export_gpkg,
    export_kml,
    split_files,
)
from clearance_engine.audit.line_layers import (
    CONDUCTOR_STEP_M,
    EXTENT_PROPERTIES,
    circuit_of,
    extent_records,
    line_records,
)
from clearance_engine.audit.store import FindingsStore
from clearance_engine.cli import main
from clearance_engine.geo.corridor import load_corridor

sys.path.insert(0, str(Path(__file__).parent))
from test_audit_review import CORRIDOR, COUNTS, TRACK, TS, build_flight_store
from test_export_gis import K, needs_ogrinfo, needs_pyogrio, ogrinfo

N_MEAS = sum(COUNTS.values())
LINE_COUNTS = {"towers": 4, "spans": 3, "conductors": 18, "violation_extents": 1}
# every finding kind has its layer / file, empty where the flight found none
ALL_COUNTS = {**{GPKG_LAYERS[k]: 0 for k in KINDS}, "measurements": N_MEAS, "violations": 1, **LINE_COUNTS}


@pytest.fixture(scope="module")
def db(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("layers") / "flight.sqlite"
    build_flight_store(path).close()
    return path


@pytest.fixture(scope="module")
def graded_db(tmp_path_factory) -> Path:
    """Two runs of the flight, so two tracks; their grades set as the engine's
    grading would (critical for run 2, serious for run 1)."""
    path = tmp_path_factory.mktemp("graded") / "flight.sqlite"
    build_flight_store(path).close()
    build_flight_store(path, run_key="flight-2").close()
    with sqlite3.connect(path) as db:
        db.execute("UPDATE tracks SET grade = CASE run_id WHEN 1 THEN 'serious' ELSE 'critical' END")
    return path


@pytest.fixture(scope="module")
def corridor():
    return load_corridor(CORRIDOR)


def run(*args):
    return CliRunner().invoke(main, ["audit", *map(str, args)], catch_exceptions=False)


def ns_of(iso: str) -> int:
    return round(dt.datetime.fromisoformat(iso.replace("Z", "+00:00")).timestamp() * 1e3) * 1_000_000


# --- the line's records -------------------------------------------------------------------

def test_towers_spans_conductors_from_the_corridor_model(db, corridor):
    with FindingsStore(db, readonly=True) as s:
        layers = line_records(s, corridor)
    towers = {p["tower_id"]: g["coordinates"] for p, g in layers["tower"]}
    assert towers["T1"] == [113.95, 30.92, 14.2] and len(towers) == 4
    spans = {p["span_id"]: (p, g) for p, g in layers["span"]}
    p, g = spans["T2-T3"]
    assert (p["from_tower"], p["to_tower"]) == ("T2", "T3")
    assert p["length_m"] == pytest.approx(corridor.span("T2-T3").length_m, abs=1e-3)
    assert g["coordinates"] == [towers["T2"], towers["T3"]]         # tower to tower, 3D through the feet
    conductors = {(p["conductor_id"], p["span_id"]): (p, g) for p, g in layers["conductor"]}
    assert len(conductors) == 18
    p, g = conductors[("1C", "T1-T2")]
    assert (p["circuit"], p["phase"]) == ("1", "C")
    model = corridor.conductor("1C", "T1-T2")
    coords = np.array(g["coordinates"])
    assert coords.shape[1] == 3 and len(coords) >= model.span_length_m / CONDUCTOR_STEP_M
    # the vertices lie on the catenary: heights at their chainage, attachments at the ends
    world = corridor.to_world(coords[:, 0], coords[:, 1], coords[:, 2])
    ch = np.clip(model.chainage_of(world), 0.0, model.span_length_m)   # the ends project a hair outside
    assert np.abs(model.height_at(ch) - coords[:, 2]).max() < 2e-3
    assert coords[0, 2] == pytest.approx(14.2 + 21.0, abs=1e-3)
    assert p["lowest_alt_m"] == pytest.approx(coords[:, 2].min(), abs=1e-3)
    assert p["lowest_alt_m"] < coords[0, 2] - 9.0        # the sag (10.2 m below the chord)


def test_circuit_and_phase_from_the_conductor_id():
    assert circuit_of("1C", "C") == "1" and circuit_of("L2-B", "B") == "L2"
    assert circuit_of("C", "C") is None and circuit_of("north", "A") is None and circuit_of("1A", None) is None


def test_violation_extent_runs_along_the_measured_conductor(db, corridor):
    with FindingsStore(db, readonly=True) as s:
        (track,) = s.tracks()
        (rows, left_out) = extent_records(s, corridor)
    assert left_out == 0
    ((p, g),) = rows
    assert list(p) == list(EXTENT_PROPERTIES)
    assert (p["id"], p["conductor_id"], p["conductor_source"]) == (TRACK, "2C", "measured at the minimum")
    assert (p["chainage_from_m"], p["chainage_to_m"]) == (track["chainage_lo_m"], track["chainage_hi_m"])
    assert (p["chainage_from_m"], p["chainage_to_m"]) == (130.5, 139.5)   # the tree's violating stretch
    model = corridor.conductor("2C", "T1-T2")
    ends = corridor.to_wgs84(model.points_world([130.5, 139.5]))
    coords = np.array(g["coordinates"])
    assert g["type"] == "LineString" and coords.shape == (19, 3)      # every 0.5 m
    assert np.allclose(coords[[0, -1]], ends, atol=1e-8)
    assert p["first_seen"] == "2025-12-06T05:46:40.000Z" and ns_of(p["last_seen"]) == TS[-1]


def test_extent_of_a_one_point_track_on_the_nearest_conductor(tmp_path, corridor):
    """A track seen at one chainage whose minimum matches no stored measurement:
    drawn over the 0.5 m support disk on the nearest modelled conductor."""
    db = tmp_path / "f.sqlite"
    build_flight_store(db).close()
    with sqlite3.connect(db) as con:   # moved 5 cm: no measurement at the minimum any more
        con.execute("UPDATE tracks SET chainage_lo_m = 135.0, chainage_hi_m = 135.0, z = z + 0.05")
    with FindingsStore(db, readonly=True) as s:
        ((p, g),), left_out = extent_records(s, corridor)
    assert left_out == 0
    assert (p["conductor_id"], p["conductor_source"]) == ("2C", "nearest modelled")
    assert (p["chainage_from_m"], p["chainage_to_m"], p["length_m"]) == (135.0, 135.0, 0.0)
    ends = corridor.to_wgs84(corridor.conductor("2C", "T1-T2").points_world([134.75, 135.25]))
    coords = np.array(g["coordinates"])
    assert len(coords) == 2 and np.allclose(coords, ends, atol=1e-8)


# --- GeoPackage: line layers, typed empty columns, DateTime ---------------------------------

@needs_ogrinfo
@needs_pyogrio
def test_gpkg_line_layers_and_all_null_fields_stay_real(db, corridor, tmp_path):
    out = tmp_path / "line.gpkg"
    with FindingsStore(db, readonly=True) as s:
        counts = export_gpkg(s, out, kind="all", corridor=corridor)
        meas = s.measurements()
    assert counts == ALL_COUNTS
    assert all(m["design_clearance_m"] != m["design_clearance_m"] for m in meas)   # all NULL (NaN) ...
    layers = ogrinfo(out)
    m = layers["measurements"]["fields"]
    assert m["design_clearance_m"] == "Real" and m["frame_time"] == "DateTime"     # ... yet REAL
    v = layers["violations"]["fields"]
    assert v["years_to_violation"] == v["seen_top_alt_m"] == "Real" and v["first_seen"] == "DateTime"
    assert layers["fall_in"]["fields"]["tree_height_m"] == "Real"                  # empty layer: typed too
    assert layers["conductors"]["fields"]["sag_m"] == "Real"
    assert {k: layers[k]["count"] for k in LINE_COUNTS} == LINE_COUNTS
    info = subprocess.run(["ogrinfo", "-ro", "-so", str(out)], capture_output=True, text=True, timeout=60,
                          check=True).stdout
    for layer, geom in [("towers", "3D Point"), ("spans", "3D Line String"), ("conductors", "3D Line String"),
                        ("violation_extents", "3D Line String")]:
        assert f"{layer} ({geom})" in info
    full = subprocess.run(["ogrinfo", "-ro", "-al", str(out), "violations"], capture_output=True, text=True,
                          timeout=60, check=True).stdout
    assert "first_seen (DateTime) = 2025/12/06 05:46:40+00" in full                 # UTC, read as such


# --- KML: folders per grade, styles, the line --------------------------------------------------

def test_kml_violations_by_grade_and_the_line(graded_db, corridor):
    with FindingsStore(graded_db, readonly=True) as s:
        root = ET.fromstring(export_kml(s, corridor=corridor).encode())
    doc = root.find(f"{K}Document")
    top = {f.find(f"{K}name").text: f for f in doc.findall(f"{K}Folder")}
    assert list(top)[:1] == ["violations"]
    assert {"towers", "spans", "conductors", "violation_extents"} <= set(top)
    grades = [(f.find(f"{K}name").text, [pm.find(f"{K}name").text for pm in f.findall(f"{K}Placemark")])
              for f in top["violations"].findall(f"{K}Folder")]
    assert grades == [("violations_critical", ["R2:T1-T2:tree:1"]), ("violations_serious", [TRACK])]  # severe first
    colors = {st.get("id"): st.find(f"{K}IconStyle/{K}color").text for st in doc.findall(f"{K}Style")}
    assert colors["grade-critical"] == "ff0000ff" and colors["grade-serious"] != colors["grade-critical"]
    pm = top["violations"].find(f"{K}Folder/{K}Placemark")
    assert pm.find(f"{K}styleUrl").text == "#grade-critical"
    extents = top["violation_extents"].findall(f"{K}Placemark")
    assert sorted(e.find(f"{K}styleUrl").text for e in extents) == ["#grade-critical", "#grade-serious"]
    line = extents[0].find(f"{K}LineString")
    assert line.find(f"{K}altitudeMode").text == "clampToGround"
    assert len(line.find(f"{K}coordinates").text.split()) == 19
    towers = top["towers"].findall(f"{K}Placemark")
    assert [t.find(f"{K}name").text for t in towers] == ["T1", "T2", "T3", "T4"]
    assert len(top["conductors"].findall(f"{K}Placemark")) == 18
    desc = doc.find(f"{K}description").text
    assert "critical red" in desc and "L220-Demo-Hubei" in desc


@needs_ogrinfo
def test_kml_with_the_line_opens_in_gdal(graded_db, tmp_path):
    out = tmp_path / "f.kml"
    res = run("export", graded_db, "--format", "kml", "--out", out)
    assert res.exit_code == 0 and "from the file" in res.output
    layers = ogrinfo(out)
    assert layers["violations_critical"]["count"] == layers["violations_serious"]["count"] == 1
    assert {k: layers[k]["count"] for k in LINE_COUNTS} == {**LINE_COUNTS, "violation_extents": 2}
    assert layers["conductors"]["fields"]["sag_m"] == "Real"


# --- one file per kind --------------------------------------------------------------------------

@needs_ogrinfo
def test_split_geojson_one_kind_per_file(db, tmp_path):
    out = tmp_path / "split"
    res = run("export", db, "--format", "geojson", "--split", "--out", out)
    assert res.exit_code == 0, res.output
    expected = ALL_COUNTS
    assert {p.stem for p in out.glob("*.geojson")} == set(expected)
    for name, n in expected.items():
        doc = json.loads((out / f"{name}.geojson").read_text())
        assert doc["type"] == "FeatureCollection" and len(doc["features"]) == n
        assert len({f["properties"]["kind"] for f in doc["features"]}) <= 1          # no layer mixes kinds
        (layer,) = ogrinfo(out / f"{name}.geojson").values()
        assert layer["count"] == n
    assert (out / "measurements.ogr_schema.json").is_file() and not (out / "fall_in.ogr_schema.json").exists()
    meas = ogrinfo(out / "measurements.geojson")["measurements"]["fields"]
    assert list(meas) == list(MEASUREMENT_PROPERTIES) and meas["frame_ts"] == "Integer64"
    assert meas["frame_time"] == "DateTime"
    ext = json.loads((out / "violation_extents.geojson").read_text())["features"][0]
    assert ext["geometry"]["type"] == "LineString" and len(ext["geometry"]["coordinates"][0]) == 3
    # the default stays the contract's one collection: points only, no line kinds, integer times
    with FindingsStore(db, readonly=True) as s:
        feats = export_geojson(s)["features"]
    assert {f["properties"]["kind"] for f in feats} == {"measurement", "violation"}
    assert {f["geometry"]["type"] for f in feats} == {"Point"}
    assert all(isinstance(f["properties"].get("frame_ts", f["properties"].get("first_ts")), int) for f in feats)


def test_geojson_schema_types_all_null_fields_for_gdal(db, tmp_path):
    """GDAL >= 3.11 (pyogrio's own) reads the sidecar with -oo OGR_SCHEMA; without it,
    a property null in every feature reads as a string."""
    pyogrio = pytest.importorskip("pyogrio")
    if tuple(map(int, pyogrio.__gdal_version_string__.split(".")[:2])) < (3, 11):
        pytest.skip("OGR_SCHEMA needs GDAL >= 3.11")
    out = tmp_path / "findings.geojson"
    assert run("export", db, "--format", "geojson", "--out", out).exit_code == 0
    schema = tmp_path / "findings.ogr_schema.json"
    plain = dict(zip(*[pyogrio.read_info(out)[k] for k in ("fields", "dtypes")]))
    typed = dict(zip(*[pyogrio.read_info(out, OGR_SCHEMA=str(schema))[k] for k in ("fields", "dtypes")]))
    assert plain["design_clearance_m"] == "object" and typed["design_clearance_m"] == "float64"
    assert typed["years_to_violation"] == typed["clearance_m"] == "float64"
    assert typed["frame_ts"] == "int64" and typed["first_seen"] == "datetime64[ms]"


@needs_ogrinfo
def test_split_csv_with_csvt_and_wkt_lines(db, tmp_path):
    out = tmp_path / "csv"
    res = run("export", db, "--format", "csv", "--split", "--out", out)
    assert res.exit_code == 0, res.output
    assert (out / "measurements.csvt").read_text().count(",") == len(MEASUREMENT_PROPERTIES) + 2
    rows = list(csv.DictReader(io.StringIO((out / "measurements.csv").read_text())))
    assert len(rows) == N_MEAS and all(r["design_clearance_m"] == "" for r in rows)
    assert ns_of(rows[0]["frame_time"]) == int(rows[0]["frame_ts"])
    fields = ogrinfo(out / "measurements.csv")["measurements"]["fields"]
    assert fields["design_clearance_m"] == "Real" and fields["frame_ts"] == "Integer64"
    assert fields["frame_time"] == "DateTime" and fields["latitude"] == "Real"
    assert ogrinfo(out / "fall_in.csv")["fall_in"]["fields"]["excess_m"] == "Real"
    assert list(ogrinfo(out / "fall_in.csv")["fall_in"]["fields"]) == list(FALL_IN_PROPERTIES) + [
        "longitude", "latitude", "height_m"]
    text = subprocess.run(["ogrinfo", "-ro", "-al", "-q", str(out / "conductors.csv")], capture_output=True,
                          text=True, timeout=60, check=True).stdout
    assert text.count("\n  LINESTRING Z (") == 18                        # the WKT column is the geometry
    assert ogrinfo(out / "towers.csv")["towers"]["count"] == 4


def test_single_csv_gets_its_csvt(db, tmp_path):
    out = tmp_path / "f.csv"
    assert run("export", db, "--format", "csv", "--out", out, "--kind", "violation").exit_code == 0
    header = out.read_text().splitlines()[0].split(",")
    types = (tmp_path / "f.csvt").read_text().strip().split(",")
    assert len(types) == len(header) == len(VIOLATION_PROPERTIES) + 3
    assert dict(zip(header, types))["first_seen"] == '"DateTime"'
    assert dict(zip(header, types))["first_ts"] == '"Integer64"'
    assert csvt_text(["WKT", "clearance_m"]) == '"WKT","Real"\n'


# --- ISO 8601 in every format ------------------------------------------------------------------

def test_iso_times_beside_the_integers(db):
    with FindingsStore(db, readonly=True) as s:
        feats = export_geojson(s, kind="all")["features"]
        kml = ET.fromstring(export_kml(s, kind="violation").encode())
        files = split_files(s, "csv", kind="violation")
    for f in feats:
        p = f["properties"]
        if p["kind"] == "measurement":
            assert ns_of(p["frame_time"]) == p["frame_ts"] and p["frame_time"].endswith("Z")
        else:
            assert ns_of(p["first_seen"]) == p["first_ts"] and ns_of(p["last_seen"]) == p["last_ts"]
    data = {d.get("name"): d.text for d in kml.iter(f"{K}SimpleData")}
    assert ns_of(data["first_seen"]) == int(data["first_ts"]) == TS[0]
    (row,) = csv.DictReader(io.StringIO(files["violations.csv"][0]))
    assert ns_of(row["last_seen"]) == int(row["last_ts"]) == TS[-1]


# --- without a corridor model, and refusals ----------------------------------------------------

@needs_pyogrio
def test_no_corridor_model_says_so_and_corridor_option_adds_the_line(tmp_path):
    db = tmp_path / "gone.sqlite"
    build_flight_store(db, corridor_path=tmp_path / "tmp-sim" / "corridor.yaml").close()
    res = run("export", db, "--format", "gpkg", "--out", tmp_path / "a.gpkg")
    assert res.exit_code == 0
    assert "no corridor model" in res.output and "towers" in res.output
    assert "violations: 1 -> " in res.output and "conductors" not in res.output.split("\n")[-2]
    res = run("export", db, "--format", "gpkg", "--out", tmp_path / "b.gpkg", "--corridor", CORRIDOR)
    assert res.exit_code == 0 and "overrides" in res.output and "conductors: 18" in res.output
    res = run("export", db, "--format", "geojson", "--split", "--out", tmp_path / "s")
    assert res.exit_code == 0 and not (tmp_path / "s" / "towers.geojson").exists()


@pytest.mark.parametrize("args, message", [
    (("--format", "geojson", "--split"), "--split writes"),
    (("--format", "kml", "--split", "--out", "{tmp}/k"), "--split writes"),
    (("--format", "csv", "--split", "--out", "{tmp}/no/such"), "does not exist"),
    (("--format", "csv", "--split", "--out", "{tmp}/file.txt"), "is a file"),
    (("--format", "geojson", "--out", "{tmp}/d"), "is a folder"),
])
def test_split_refusals_exit_2(db, tmp_path, args, message):
    (tmp_path / "file.txt").write_text("keep")
    (tmp_path / "d").mkdir()
    res = CliRunner().invoke(main, ["audit", "export", str(db), *[a.format(tmp=tmp_path) for a in args]])
    assert res.exit_code == 2 and message in res.output, res.output
    assert "Traceback" not in res.output and (tmp_path / "file.txt").read_text() == "keep"


def test_split_never_writes_over_the_store(tmp_path):
    store = tmp_path / "violations.geojson"       # a store named like one of the files
    build_flight_store(store).close()
    before = store.read_bytes()
    res = CliRunner().invoke(main, ["audit", "export", str(store), "--format", "geojson", "--split",
                                    "--out", str(tmp_path)])
    assert res.exit_code == 2 and "findings store" in res.output
    assert store.read_bytes() == before and not (tmp_path / "measurements.geojson").exists()
