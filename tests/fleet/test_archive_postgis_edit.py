"""The writing audit commands on a PostgreSQL/PostGIS line archive (`review`,
`rejudge`), and every `clearance audit` subcommand run against a DSN and
against the equivalent SQLite archive, their outputs compared.

The archives are the two surveys of tests/fleet/test_archive.py merged into
a fresh database (the server: conftest.py) and into a SQLite file.
"""
from __future__ import annotations

import json
import re
import sys
import tempfile
from pathlib import Path

import pytest
from click.testing import CliRunner

psycopg = pytest.importorskip("psycopg", reason="psycopg 3 is the fleet extra (pip install '.[fleet]')")

sys.path.insert(0, str(Path(__file__).parent))
from test_archive import build_survey_store  # noqa: E402

from clearance_engine.cli import audit as audit_cli  # noqa: E402
from clearance_engine.cli import main  # noqa: E402
from clearance_engine.fleet.archive import merge  # noqa: E402


@pytest.fixture(scope="module")
def surveys(tmp_path_factory):
    root = tmp_path_factory.mktemp("surveys")
    return build_survey_store(root / "s1.db", 1), build_survey_store(root / "s2.db", 2)


@pytest.fixture
def archives(request, pg_database, surveys, tmp_path):
    """(SQLite archive path, DSN) holding the same merge."""
    dsn = pg_database(re.sub(r"[^a-z0-9]+", "_", request.node.name.lower())[:40])
    merge(surveys, dsn)
    lite = tmp_path / "line.db"
    merge(surveys, lite)
    return lite, dsn


def cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def pg_rows(dsn, sql, args=()):
    with psycopg.connect(dsn) as c:
        return c.execute(sql, args).fetchall()


_TIME = re.compile(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d(\.\d+)?(\+00:00|Z)?")


def same_text(text: str, target) -> str:
    """Output with the archive's name and the times of day taken out (a
    reader names a PostgreSQL archive by its database: DBNAME.db)."""
    name = Path(str(target)).name if not str(target).startswith("postgresql:") else str(target).rsplit("/", 1)[1] + ".db"
    # (the report names the local copy it read: its folder is left out)
    text = re.sub(re.escape(tempfile.gettempdir()) + r"/clearance-pg-snapshot-[A-Za-z0-9_]+/", "", text)
    return _TIME.sub("TIME", text.replace(str(target), "ARCHIVE").replace(name, "ARCHIVE"))


def untimed(obj):
    """A JSON value with its times of day taken out (reviews made a moment apart)."""
    return json.loads(_TIME.sub("TIME", json.dumps(obj)))


def test_review_writes_the_postgis_archive_and_every_reader_sees_it(archives, tmp_path):
    lite, dsn = archives
    track = json.loads(cli("audit", "list", dsn, "--json").stdout)["tracks"][0]["id"]
    before = pg_rows(dsn, "SELECT count(*) FROM reviews")[0][0]
    for target in (lite, dsn):
        a = cli("audit", "review", target, track, "--reject", "--note", "a hedge, not the tree")
        b = cli("audit", "review", target, track, "--accept", "--note", "crew saw it")
        assert a.exit_code == b.exit_code == 0, (a.output, b.output)
        assert b.stdout.startswith(f"violation {track}: accepted at ")
    # the rows are in PostgreSQL, history kept (the survey's own review, then both)
    rows = pg_rows(dsn, "SELECT target_kind, target_id, review, note FROM reviews WHERE target_id = %s "
                        "ORDER BY id", (track,))
    assert rows[-2:] == [("violation", track, "rejected", "a hedge, not the tree"),
                         ("violation", track, "accepted", "crew saw it")]
    assert pg_rows(dsn, "SELECT count(*) FROM reviews")[0][0] == before + 2
    # recorded in the archive itself: not tied to a merged source (never dropped by a re-merge)
    assert pg_rows(dsn, "SELECT count(*) FROM archive_reviews WHERE review_id IN "
                        "(SELECT id FROM reviews WHERE note = 'crew saw it')")[0][0] == 0
    shown = json.loads(cli("audit", "show", dsn, track, "--json").stdout)
    assert [r["review"] for r in shown["reviews"]][-2:] == ["rejected", "accepted"]
    assert untimed(shown) == untimed(json.loads(cli("audit", "show", lite, track, "--json").stdout))
    listed = {t["id"]: t for t in json.loads(cli("audit", "list", dsn, "--json").stdout)["tracks"]}
    assert (listed[track]["review"], listed[track]["review_note"]) == ("accepted", "crew saw it")
    feats = json.loads(cli("audit", "export", dsn, "--format", "geojson").stdout)["features"]
    assert [f["properties"]["review"] for f in feats if f["properties"].get("id") == track] == ["accepted"]
    assert _normalise("summary", cli("audit", "summary", dsn, "--json").stdout, dsn) \
        == _normalise("summary", cli("audit", "summary", lite, "--json").stdout, lite)
    report = tmp_path / "r.html"
    assert cli("audit", "report", dsn, "--out", report).exit_code == 0
    assert "crew saw it" in report.read_text()
    # a measurement review too, and the unknown target: one error line, nothing written
    mid = json.loads(cli("audit", "list", dsn, "--all", "--json").stdout)["measurements"][0]["measurement_id"]
    assert cli("audit", "review", dsn, mid, "--accept", "--kind", "measurement").exit_code == 0
    n = pg_rows(dsn, "SELECT count(*) FROM reviews")[0][0]
    bad = cli("audit", "review", dsn, "R7:T1-T2:tree:1", "--accept")
    assert bad.exit_code == 2 and bad.stderr.count("\n") == 1 and "Traceback" not in bad.output
    assert "'R7:T1-T2:tree:1'" in bad.stderr and "127.0.0.1" in bad.stderr
    assert cli("audit", "review", dsn, track).exit_code == 2          # say --accept or --reject
    assert pg_rows(dsn, "SELECT count(*) FROM reviews")[0][0] == n


def test_rejudge_writes_one_new_set_into_the_postgis_archive(archives):
    lite, dsn = archives
    counts = {t: pg_rows(dsn, f"SELECT count(*) FROM {t}")[0][0]
              for t in ("judgement_sets", "judgements", "tracks", "measurements", "reviews")}
    a = cli("audit", "rejudge", lite, "--rules", "gb50545", "--json")
    b = cli("audit", "rejudge", dsn, "--rules", "gb50545", "--json")
    assert a.exit_code == b.exit_code == 0, b.output
    ja, jb = json.loads(a.stdout), json.loads(b.stdout)
    assert ja == jb and jb["judgement_set"] == 2 and jb["base_set"] == 1
    new = jb["judgement_set"]
    sets = pg_rows(dsn, "SELECT id, source, rules_id, note FROM judgement_sets ORDER BY id")
    assert [s[:2] for s in sets] == [(1, "live"), (2, "rejudge")]
    assert "re-judge of set 1" in sets[1][3] and "sha256" in sets[1][3]       # provenance
    assert pg_rows(dsn, "SELECT count(*) FROM judgements WHERE judgement_set = %s", (new,))[0][0] \
        == counts["measurements"]
    n_tracks = pg_rows(dsn, "SELECT count(*), count(geom) FROM tracks WHERE judgement_set = %s", (new,))[0]
    assert n_tracks[0] == jb["tracks"] + len(json.loads(cli("audit", "export", dsn, "--format", "geojson",
                                                             "--kind", "forecast").stdout)["features"])
    assert n_tracks[0] == n_tracks[1] > 0                   # every new track has its PostGIS point
    assert pg_rows(dsn, "SELECT count(*) FROM measurements")[0][0] == counts["measurements"]
    # the readers now default to the new set, as on SQLite
    assert json.loads(cli("audit", "summary", dsn, "--json").stdout)["judgement_set"] == new
    # re-running adds another set and says so (as on a SQLite store)
    for target in (lite, dsn):
        again = cli("audit", "rejudge", target, "--rules", "gb50545")
        assert again.exit_code == 0
        assert f"note: judgement set {new} already re-judged set {new}" not in again.stderr
        assert again.stdout.startswith(f"judgement set {new + 1}: rules ")
    third = cli("audit", "rejudge", dsn, "--rules", "gb50545", "--base", "1")
    assert f"note: judgement set {new} already re-judged set 1" in third.stderr


def test_rejudge_error_leaves_the_postgis_archive_untouched(archives):
    _, dsn = archives
    before = pg_rows(dsn, "SELECT count(*) FROM judgement_sets")[0][0]
    res = cli("audit", "rejudge", dsn, "--rules", "no-such-table")
    assert res.exit_code == 2 and res.stderr.startswith("error: ") and res.stderr.count("\n") == 1
    res = cli("audit", "rejudge", dsn, "--rules", "gb50545", "--base", "9")
    assert res.exit_code == 2 and "judgement set 9" in res.stderr and "clearance-pg-edit" not in res.stderr
    assert pg_rows(dsn, "SELECT count(*) FROM judgement_sets")[0][0] == before


def _every_command_cases(lite, dsn, tmp_path):
    """{subcommand: [args with DB where the archive goes]}; outputs compared by ``compare``."""
    track = json.loads(cli("audit", "list", lite, "--json").stdout)["tracks"][0]["id"]
    mid = json.loads(cli("audit", "list", lite, "--all", "--json").stdout)["measurements"][5]["measurement_id"]
    return {
        "list": [["DB", "--json"], ["DB", "--all"], ["DB", "--json", "--fail-on", "violation"]],
        "show": [["DB", track, "--json"], ["DB", str(mid), "--kind", "measurement"]],
        "summary": [["DB", "--json"], ["DB"]],
        "export": [["DB", "--format", f, "--kind", "all"] for f in ("geojson", "csv", "kml")]
        + [["DB", "--format", "csv", "--judgement", "1"]],
        "report": [["DB", "--out", str(tmp_path / "OUT.html")]],
        "history": [["DB", "--json", "--not-judged-since", "2026-01-01"], ["DB"]],
        "review": [["DB", track, "--reject", "--note", "second look"]],
        "rejudge": [["DB", "--rules", "gb50545", "--json"], ["DB", "--rules", "gb50545", "--base", "1"]],
        "evidence": [["DB", track, "--json"]],
    }


def _normalise(cmd: str, text: str, target) -> object:
    if cmd == "history" and text.lstrip().startswith("{"):
        h = json.loads(text)
        h.pop("archive")
        return h
    if text.lstrip().startswith("{"):
        d = json.loads(text)
        d.pop("path", None)
        return untimed(d)
    return same_text(text, target)


def test_every_audit_subcommand_gives_the_same_output_on_postgis_and_sqlite(archives, tmp_path):
    lite, dsn = archives
    cases = _every_command_cases(lite, dsn, tmp_path)
    assert set(cases) == set(audit_cli.command.commands), "a new audit subcommand needs its case here"
    order = ["list", "show", "summary", "export", "report", "history", "evidence", "review", "rejudge"]
    for cmd in order + [c for c in cases if c not in order] + ["list"]:
        for args in cases[cmd]:
            out = {}
            for name, target in (("lite", lite), ("pg", dsn)):
                argv = [str(target) if a == "DB" else a.replace("OUT", name) for a in args]
                res = cli("audit", cmd, *argv)
                assert res.exit_code in (0, 1), (cmd, argv, res.output)
                out[name] = (res.exit_code, _normalise(cmd, res.stdout, target))
            assert out["lite"] == out["pg"], (cmd, args)
            assert out["pg"][1] or cmd == "report", (cmd, args)     # the report writes a file
            if cmd == "report":
                html = {n: same_text(_report_body((tmp_path / f"{n}.html").read_text()), t)
                        for n, t in (("lite", lite), ("pg", dsn))}
                assert html["lite"] == html["pg"]
                assert "id='history'" in html["pg"]
    # what the writers added is in PostgreSQL itself, not only in a local copy
    assert pg_rows(dsn, "SELECT count(*) FROM judgement_sets")[0][0] == 3
    assert pg_rows(dsn, "SELECT count(*) FROM reviews WHERE note = 'second look'")[0][0] == 1


def _report_body(html: str) -> str:
    """The report without its embedded figures (matplotlib's SVG ids differ run to run)."""
    html = re.sub(r"<svg.*?</svg>", "SVG", html, flags=re.S)
    return re.sub(r"data:image/[a-z+]+;base64,[A-Za-z0-9+/=]+", "IMG", html)


def test_an_edit_only_adds_rows_and_an_error_inside_writes_nothing(archives):
    import sqlite3

    from clearance_engine.fleet import FleetError
    from clearance_engine.fleet.postgis import edit

    _, dsn = archives
    n = pg_rows(dsn, "SELECT count(*) FROM reviews")[0][0]
    with pytest.raises(FleetError, match="changed"):
        with edit(dsn) as copy:
            lite = sqlite3.connect(copy.path, isolation_level=None)
            lite.execute("INSERT INTO reviews (target_kind, target_id, review, note, reviewed_at) "
                         "VALUES ('measurement', '1', 'accepted', 'kept?', '2026-01-01T00:00:00Z')")
            with pytest.raises(sqlite3.IntegrityError, match="not changed here"):   # rows of the archive
                lite.execute("UPDATE reviews SET note = 'edited' WHERE id = 1")
            with pytest.raises(sqlite3.IntegrityError, match="not changed here"):
                lite.execute("DELETE FROM measurements")
            lite.close()
            raise FleetError("the command changed its mind")
    assert pg_rows(dsn, "SELECT count(*) FROM reviews")[0][0] == n           # nothing written
    with edit(dsn) as copy:
        lite = sqlite3.connect(copy.path, isolation_level=None)
        lite.execute("INSERT INTO reviews (target_kind, target_id, review, note, reviewed_at) "
                     "VALUES ('measurement', '1', 'accepted', 'kept', '2026-01-01T00:00:00Z')")
        lite.close()
    assert pg_rows(dsn, "SELECT review, note FROM reviews ORDER BY id DESC LIMIT 1") == [("accepted", "kept")]
    assert pg_rows(dsn, "SELECT count(*) FROM reviews")[0][0] == n + 1
