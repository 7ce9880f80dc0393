"""The line archive in PostgreSQL/PostGIS: a throwaway server (conftest.py:
initdb in a temp folder, run as the `postgres` user, a free port), the surveys of
tests/fleet/test_archive.py merged into it; its history must equal the SQLite
archive's. Skips with the reason where no server with PostGIS can start
(`.ci/run` installs postgresql and postgresql-15-postgis-3).
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

psycopg = pytest.importorskip("psycopg", reason="psycopg 3 is the fleet extra (pip install '.[fleet]')")

sys.path.insert(0, str(Path(__file__).parent))
from test_archive import build_survey_store  # noqa: E402

from clearance_engine.cli import main  # noqa: E402
from clearance_engine.fleet.archive import merge  # noqa: E402
from clearance_engine.fleet.history import survey_history  # noqa: E402


@pytest.fixture(scope="module")
def pg_dsn(pg_database):
    pg_database("line2")
    return pg_database("line")


@pytest.fixture(scope="module")
def surveys(tmp_path_factory):
    root = tmp_path_factory.mktemp("surveys")
    return build_survey_store(root / "s1.db", 1), build_survey_store(root / "s2.db", 2)


def _drop_volatile(hist):
    hist = dict(hist)
    hist.pop("archive")
    return hist


def _clean(v):
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_clean(x) for x in v]
    if isinstance(v, float):
        return None if math.isnan(v) else round(v, 9)
    return v


def test_postgis_archive_tables_geometry_and_idempotent_merge(pg_dsn, surveys, tmp_path):
    res = CliRunner().invoke(main, ["archive", "merge", *map(str, surveys), "--into", pg_dsn])
    assert res.exit_code == 0, res.output
    assert "2 added" in res.output
    again = merge(surveys, pg_dsn)
    assert [r["action"] for s in again["stores"] for r in s["runs"]] == ["unchanged", "unchanged"]
    sqlite_arch = tmp_path / "line.db"
    merge(surveys, sqlite_arch)
    import sqlite3

    lite = sqlite3.connect(sqlite_arch)
    with psycopg.connect(pg_dsn) as c:
        for table in ("runs", "frames", "measurements", "judgements", "tracks", "reviews", "run_state",
                      "archive_sources"):
            n_pg = c.execute(f"SELECT count(*) FROM {table}").fetchone()[0]
            assert n_pg == lite.execute(f"SELECT count(*) FROM {table}").fetchone()[0], table
        # geometry columns in EPSG:4979 with a GiST index, one point per measurement
        srid = c.execute("SELECT srid, type, coord_dimension FROM geometry_columns "
                         "WHERE f_table_name = 'measurements' AND f_geometry_column = 'geom'").fetchone()
        assert srid == (4979, "POINT", 3)
        idx = c.execute("SELECT indexdef FROM pg_indexes WHERE tablename = 'measurements' "
                        "AND indexdef ILIKE '%gist%'").fetchall()
        assert idx and "geom" in idx[0][0]
        assert c.execute("SELECT count(*) FROM measurements WHERE geom IS NULL").fetchone()[0] == 0
        lon, lat, h = c.execute("SELECT ST_X(geom), ST_Y(geom), ST_Z(geom) FROM measurements "
                                "ORDER BY id LIMIT 1").fetchone()
        want = lite.execute("SELECT lon, lat, h FROM measurements ORDER BY id LIMIT 1").fetchone()
        assert (lon, lat, h) == pytest.approx(want, abs=1e-9)
        assert c.execute("SELECT count(*) FROM tracks WHERE geom IS NOT NULL").fetchone()[0] > 0
        ids = [r[0] for r in c.execute("SELECT track_id FROM tracks")]
        assert len(ids) == len(set(ids))
        states = [tuple(r) for r in c.execute("SELECT run_id, frame_ts, state FROM run_state ORDER BY 1, 2")]
        assert states and states == [tuple(r) for r in lite.execute(
            "SELECT run_id, frame_ts, state FROM run_state ORDER BY 1, 2")]
        assert states[0][2] == bytes([1, 0, 0, 255])


def test_history_over_postgis_equals_sqlite(pg_dsn, surveys, tmp_path):
    merge(surveys, pg_dsn)
    sqlite_arch = tmp_path / "line.db"
    merge(surveys, sqlite_arch)
    want = _clean(_drop_volatile(survey_history(sqlite_arch, not_judged_since="2026-01-01")))
    got = _clean(_drop_volatile(survey_history(pg_dsn, not_judged_since="2026-01-01")))
    assert got == want
    assert got["removed"] and got["new"]
    res = CliRunner().invoke(main, ["audit", "history", pg_dsn, "--span", "T1-T2"])
    assert res.exit_code == 0 and "persisting" in res.output


def test_postgis_user_errors(pg_dsn, surveys):
    bad = pg_dsn.rsplit(":", 1)[0] + ":1/line"        # nothing listens on port 1
    res = CliRunner().invoke(main, ["archive", "merge", str(surveys[0]), "--into", bad])
    assert res.exit_code == 2 and res.stderr.startswith("error: cannot connect") and res.stderr.count("\n") == 1
    empty = pg_dsn.rsplit("/", 1)[0] + "/line2"
    res = CliRunner().invoke(main, ["audit", "history", empty])
    assert res.exit_code == 2 and "not a line archive" in res.stderr


def test_audit_commands_read_the_postgis_archive_as_the_sqlite_one(pg_dsn, surveys, tmp_path):
    import json

    merge(surveys, pg_dsn)
    lite = tmp_path / "line.db"
    merge(surveys, lite)
    run = CliRunner()
    for args in (["summary", "--json"], ["list", "--json"], ["list", "--status", "violation"]):
        a = run.invoke(main, ["audit", args[0], str(lite), *args[1:]])
        b = run.invoke(main, ["audit", args[0], pg_dsn, *args[1:]])
        assert a.exit_code == b.exit_code == 0, (args, b.output)
        if "--json" in args:
            ja, jb = json.loads(a.stdout), json.loads(b.stdout)
            ja.pop("path", None), jb.pop("path", None)
            assert ja == jb and ja
        else:
            assert a.stdout.replace(str(lite), "ARCH") == b.stdout.replace(pg_dsn, "ARCH")
    for name, target in (("a.geojson", str(lite)), ("b.geojson", pg_dsn)):
        res = run.invoke(main, ["audit", "export", target, "--format", "geojson", "--out", str(tmp_path / name)])
        assert res.exit_code == 0, res.output
    fa = json.loads((tmp_path / "a.geojson").read_text())
    fb = json.loads((tmp_path / "b.geojson").read_text())
    assert fa["features"] and fa["features"] == fb["features"]
    # a writing command's user error: one line naming the target and the archive, nothing written
    with psycopg.connect(pg_dsn) as c:
        before = c.execute("SELECT count(*) FROM reviews").fetchone()[0]
    res = run.invoke(main, ["audit", "review", pg_dsn, "R9:T1-T2:tree:1", "--accept"])
    assert res.exit_code == 2 and res.stderr.startswith("error: ") and res.stderr.count("\n") == 1
    assert "R9:T1-T2:tree:1" in res.stderr and "127.0.0.1" in res.stderr and "clearance-pg-edit" not in res.stderr
    with psycopg.connect(pg_dsn) as c:
        assert c.execute("SELECT count(*) FROM reviews").fetchone()[0] == before
