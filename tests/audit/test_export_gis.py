"""KML and GeoPackage exports, and every export format opened by GDAL's ogrinfo."""
from __future__ import annotations

import csv
import io
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from click.testing import CliRunner

from clearance_engine.audit.export import (
    KML_ALTITUDE_MODE,
    MEASUREMENT_PROPERTIES,
    VIOLATION_PROPERTIES,
    export_gpkg,
    export_kml,
)
from clearance_engine.audit.store import FindingsStore
from clearance_engine.cli import main
from clearance_engine.errors import StoreError

sys.path.insert(0, str(Path(__file__).parent))
from test_audit_review import COUNTS, TRACK, TS, build_flight_store  # noqa: E402

K = "{http://www.opengis.net/kml/2.2}"
N_MEAS = sum(COUNTS.values())
HAS_OGRINFO = shutil.which("ogrinfo") is not None
needs_ogrinfo = pytest.mark.skipif(not HAS_OGRINFO, reason="ogrinfo (Debian gdal-bin) not installed")
try:
    import pyogrio  # noqa: F401
    HAS_PYOGRIO = True
except ImportError:
    HAS_PYOGRIO = False
needs_pyogrio = pytest.mark.skipif(not HAS_PYOGRIO, reason="pyogrio (the audit extra) not installed")


@pytest.fixture(scope="module")
def db(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("gis") / "flight.sqlite"
    s = build_flight_store(path)
    s.set_review("violation", TRACK, "accepted", "crew confirmed")
    s.close()
    return path


def run(*args):
    return CliRunner().invoke(main, ["audit", *map(str, args)], catch_exceptions=False)


def ogrinfo(path: Path) -> dict[str, dict]:
    """{layer: {"count": n, "fields": {name: type}}} from ``ogrinfo -ro -al -so``."""
    out = subprocess.run(["ogrinfo", "-ro", "-al", "-so", str(path)], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert "ERROR" not in out.stderr, out.stderr
    layers: dict[str, dict] = {}
    cur = None
    for line in out.stdout.splitlines():
        if line.startswith("Layer name: "):
            cur = layers.setdefault(line[len("Layer name: "):], {"count": None, "fields": {}})
        elif cur is not None and line.startswith("Feature Count: "):
            cur["count"] = int(line.split(": ")[1])
        elif cur is not None and (m := re.match(r"^(\w+): (\w+) \(", line)):
            cur["fields"][m.group(1)] = m.group(2)
    return layers


# --- KML -------------------------------------------------------------------------------

def test_kml_placemarks_styles_altitude_and_data(db):
    with FindingsStore(db, create=False) as s:
        text = export_kml(s)
    root = ET.fromstring(text.encode())
    doc = root.find(f"{K}Document")
    desc = doc.find(f"{K}description").text
    assert "clampToGround" in desc and "ellipsoidal" in desc and "sea level" in desc
    top = {f.find(f"{K}name").text: f for f in doc.findall(f"{K}Folder")}
    assert {k: len(f.findall(f"{K}Placemark")) for k, f in top.items()} == {
        "violations": 0, **{f"measurements_{k}": v for k, v in COUNTS.items()}}
    # violations sit in a folder per grade inside "violations" (this track has no grade)
    folders = {f.find(f"{K}name").text: f.findall(f"{K}Placemark") for f in top["violations"].findall(f"{K}Folder")}
    assert {k: len(v) for k, v in folders.items()} == {"violations_ungraded": 1}
    folders.update({k: f.findall(f"{K}Placemark") for k, f in top.items() if k != "violations"})
    styles = {st.get("id"): st.find(f"{K}IconStyle/{K}color").text for st in doc.findall(f"{K}Style")}
    assert styles["status-violation"] == "ff0000ff" and styles["status-safe"] != styles["status-violation"]
    for name, marks in folders.items():
        for pm in marks:
            status = name.split("_")[1] if name != "violations_ungraded" else "confirmed"
            assert pm.find(f"{K}styleUrl").text == f"#status-{status}"
            point = pm.find(f"{K}Point")
            assert point.find(f"{K}altitudeMode").text == KML_ALTITUDE_MODE == "clampToGround"
            lon, lat = map(float, point.find(f"{K}coordinates").text.split(","))  # 2D: no altitude
            assert 113.9 < lon < 114.0 and 30.9 < lat < 31.0
    (track,) = folders["violations_ungraded"]
    data = {d.get("name"): d.text for d in track.iter(f"{K}SimpleData")}
    assert data["id"] == TRACK and data["review"] == "accepted" and data["review_note"] == "crew confirmed"
    assert int(data["first_ts"]) == TS[0]  # ns kept exactly (a string field)
    assert "accepted (crew confirmed)" in track.find(f"{K}description").text
    assert track.find(f"{K}TimeStamp/{K}when").text.endswith("Z")
    # A missing value is left out, never written as nan.
    unver = folders["measurements_unverified"][0]
    names = {d.get("name") for d in unver.iter(f"{K}SimpleData")}
    assert "clearance_m" not in names and "observed_depth_m" in names
    assert "nan" not in text.lower().replace("nan_", "")


def test_kml_kind_and_status_filters(db):
    with FindingsStore(db, create=False) as s:
        root = ET.fromstring(export_kml(s, kind="measurement", status="violation").encode())
        assert len(list(root.iter(f"{K}Placemark"))) == COUNTS["violation"]
        with pytest.raises(StoreError, match="status"):
            export_kml(s, status="bogus")


# --- GeoPackage ------------------------------------------------------------------------

def test_gpkg_layers_types_nulls_and_crs(db, tmp_path):
    pyogrio = pytest.importorskip("pyogrio")
    out = tmp_path / "f.gpkg"
    with FindingsStore(db, create=False) as s:
        assert export_gpkg(s, out) == {"measurements": N_MEAS, "violations": 1}
    assert sorted(name for name, _ in pyogrio.list_layers(out)) == ["measurements", "violations"]
    info = pyogrio.read_info(out, layer="measurements")
    assert info["crs"] == "EPSG:4979" and info["geometry_type"] == "Point Z"
    assert list(info["fields"]) == list(MEASUREMENT_PROPERTIES)
    table = pyogrio.raw.read(out, layer="measurements")
    names = list(table[0]["fields"])
    cols = dict(zip(names, table[3]))
    assert int(cols["frame_ts"][0]) == TS[0] and str(cols["frame_ts"].dtype) == "int64"
    unverified = cols["status"] == "unverified"
    assert unverified.sum() == COUNTS["unverified"]
    assert all(v != v for v in cols["clearance_m"][unverified])  # NULL read back as NaN
    vio = pyogrio.raw.read(out, layer="violations")
    vcols = dict(zip(vio[0]["fields"], vio[3]))
    assert vcols["id"][0] == TRACK and vcols["review"][0] == "accepted"


@needs_pyogrio
def test_gpkg_cli_needs_out_and_replaces_files(db, tmp_path):
    res = run("export", db, "--format", "gpkg")
    assert res.exit_code == 2 and "--out" in res.output
    out = tmp_path / "v.gpkg"
    out.write_text("old")
    res = run("export", db, "--format", "gpkg", "--out", out, "--kind", "violation")
    assert res.exit_code == 0 and "violations: 1" in res.output
    assert out.read_bytes()[:16] == b"SQLite format 3\x00"
    assert not list(tmp_path.glob(".v.gpkg.tmp*"))


# --- ogrinfo opens every export -----------------------------------------------------------

@needs_ogrinfo
@pytest.mark.parametrize("fmt, suffix", [("geojson", "geojson"), ("csv", "csv"), ("kml", "kml"),
                                         pytest.param("gpkg", "gpkg", marks=needs_pyogrio)])
def test_ogrinfo_reads_every_export(db, tmp_path, fmt, suffix):
    out = tmp_path / f"findings.{suffix}"
    res = run("export", db, "--format", fmt, "--out", out)
    assert res.exit_code == 0, res.output
    layers = ogrinfo(out)
    line_layers = {"towers": 4, "spans": 3, "conductors": 18, "violation_extents": 1}
    if fmt in ("kml", "gpkg"):  # the line's layers from the corridor model (fixtures/corridor_demo.yaml)
        assert {k: layers.pop(k)["count"] for k in line_layers} == line_layers
    total = sum(v["count"] for v in layers.values())
    assert total == N_MEAS + 1, layers
    every = [f for v in layers.values() for f in v["fields"]]
    if fmt in ("geojson", "csv"):
        (layer,) = layers.values()
        fields = layer["fields"]
        assert set(MEASUREMENT_PROPERTIES) | set(VIOLATION_PROPERTIES) <= set(fields)
        if fmt == "geojson":
            assert fields["frame_ts"] == "Integer64" and fields["clearance_m"] == "Real"
        else:
            assert {"longitude", "latitude", "height_m"} <= set(fields)
            rows = list(csv.DictReader(io.StringIO(out.read_text())))
            assert len(rows) == N_MEAS + 1
    elif fmt == "kml":
        assert layers["violations_ungraded"]["count"] == 1 and layers["violations"]["count"] == 0
        assert {k: layers[f"measurements_{k}"]["count"] for k in COUNTS} == COUNTS
        assert set(VIOLATION_PROPERTIES) <= set(layers["violations_ungraded"]["fields"])
        assert set(MEASUREMENT_PROPERTIES) <= set(layers["measurements_safe"]["fields"])
        assert layers["violations_ungraded"]["fields"]["min_clearance_m"] == "Real"
    else:
        assert layers["measurements"]["count"] == N_MEAS and layers["violations"]["count"] == 1
        assert layers["measurements"]["fields"]["frame_ts"] == "Integer64"
        assert list(layers["violations"]["fields"]) == list(VIOLATION_PROPERTIES)
    assert "kind" in every
