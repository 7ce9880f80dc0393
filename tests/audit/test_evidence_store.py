"""Image evidence in the findings store (issue 24): the evidence table (schema
v10), written with the frame set, a bounded few photos per track (first
sighting, current minimum), read back without the bytes unless asked, in
read-only opens and older stores; the archive carries them; `clearance
audit evidence` writes and lists them."""
from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from test_store import make_judgement, make_manifest, make_track

from clearance_engine.audit.store import EvidencePhoto, FindingsStore, migrate
from clearance_engine.cli import main
from clearance_engine.errors import StoreError


def jpeg(tag: int) -> bytes:
    """Bytes with the JPEG markers (the store checks markers, not pixels)."""
    return b"\xff\xd8\xff\xe0" + bytes([tag]) * 40 + b"\xff\xd9"


def photo(tid="T1", camera="cam2", *, first=False, minimum=True, tag=1, clearance=5.0, subject="obstacle"):
    return EvidencePhoto(track_id=tid, camera=camera, subject=subject, width_px=320, height_px=240,
                         crop_origin_px=(10, 20), marker_px=(160.5, 120.25), conductor_px=None,
                         clearance_m=clearance, first=first, minimum=minimum, jpeg=jpeg(tag))


def frame(store, run, ts, photos, track):
    store.write_frame(run, make_judgement(ts), [track], evidence=photos)


@pytest.fixture
def filled(tmp_path):
    """Track T1 first seen at 1000 (ground and line camera), a lower minimum at
    2000 (ground camera), a frame at 3000 that kept nothing."""
    db = tmp_path / "f.sqlite"
    with FindingsStore(db) as s:
        run = s.open_run(make_manifest())
        frame(s, run, 1000, [photo(first=True, tag=1), photo(camera="cam0", first=True, tag=2,
                                                             subject="conductor")],
              make_track(ts=(1000,), min_clearance=5.0))
        frame(s, run, 2000, [photo(tag=3, clearance=4.0)], make_track(ts=(1000, 2000), min_clearance=4.0))
        frame(s, run, 3000, [], make_track(ts=(1000, 2000, 3000), min_clearance=4.0))
    return db


def test_first_sighting_stays_and_a_lower_minimum_replaces_the_old(filled):
    with FindingsStore(filled, readonly=True) as s:
        rows = s.evidence()
        got = [(r["frame_ts"], r["camera"], r["kept"], r["clearance_m"]) for r in rows]
        assert got == [(1000, "cam0", "first", 5.0), (1000, "cam2", "first", 5.0), (2000, "cam2", "minimum", 4.0)]
        assert all(r["track_id"] == "R1:T1" and r["tracker_id"] == "T1" for r in rows)
        assert "jpeg" not in rows[0] and rows[0]["jpeg_bytes"] == len(jpeg(2))
        assert rows[1]["marker_x_px"] == 160.5 and np.isnan(rows[1]["conductor_x_px"])
        assert (rows[1]["crop_x0_px"], rows[1]["crop_y0_px"], rows[1]["width_px"]) == (10, 20, 320)
        assert s.evidence_jpeg(rows[2]["id"]) == jpeg(3)
        assert [r["jpeg"] for r in s.evidence(track_id="T1", jpeg=True)] == [jpeg(2), jpeg(1), jpeg(3)]
        assert s.evidence(run_id=2) == []


def test_a_minimum_without_a_first_sighting_is_dropped_when_replaced(filled):
    with FindingsStore(filled) as s:
        frame(s, 1, 4000, [photo(tag=4, clearance=3.0)], make_track(ts=(1000, 4000), min_clearance=3.0))
        got = [(r["frame_ts"], r["camera"], r["kept"]) for r in s.evidence()]
    # the 2000 minimum is gone; the first sighting (both cameras) stays, no longer the minimum
    assert got == [(1000, "cam0", "first"), (1000, "cam2", "first"), (4000, "cam2", "minimum")]


def test_a_first_sighting_that_is_the_minimum_keeps_both_flags_until_a_lower_one(tmp_path):
    with FindingsStore(tmp_path / "f.sqlite") as s:
        run = s.open_run(make_manifest())
        frame(s, run, 1000, [photo(first=True, minimum=True)], make_track(ts=(1000,)))
        assert [r["kept"] for r in s.evidence()] == ["first,minimum"]
        frame(s, run, 2000, [photo(clearance=4.0)], make_track(ts=(1000, 2000), min_clearance=4.0))
        assert [(r["frame_ts"], r["kept"]) for r in s.evidence()] == [(1000, "first"), (2000, "minimum")]


def test_a_rewritten_frame_drops_its_photos(filled):
    with FindingsStore(filled) as s:
        s.write_frame(1, None, degraded_reason="corridor mismatch: test", frame_ts=2000)
        assert [r["frame_ts"] for r in s.evidence()] == [1000, 1000]


@pytest.mark.parametrize("bad, match", [
    (dict(jpeg=b"\x89PNG\r\n\x1a\n"), "not JPEG bytes"),
    (dict(jpeg=b"\xff\xd8" + b"\0" * (600 * 1024) + b"\xff\xd9"), "more than"),
    (dict(subject="sky"), "subject 'sky'"),
    (dict(width_px=0), "positive size"),
    (dict(first=False, minimum=False), "neither"),
    (dict(scale=1.5), "scale 1.5"),
])
def test_bad_photos_are_refused_naming_the_track_and_nothing_is_written(tmp_path, bad, match):
    with FindingsStore(tmp_path / "f.sqlite") as s:
        run = s.open_run(make_manifest())
        p = EvidencePhoto(**{**photo("T9").__dict__, **bad})
        with pytest.raises(StoreError, match=match) as err:
            s.write_frame(run, make_judgement(1000), [make_track("T9")], evidence=[p])
        assert "track T9" in str(err.value)
        assert s.frames(run) == [] and s.evidence() == []


def test_a_photo_of_a_track_the_frame_did_not_touch_is_refused(tmp_path):
    with FindingsStore(tmp_path / "f.sqlite") as s:
        run = s.open_run(make_manifest())
        with pytest.raises(StoreError, match="track T2: not a track this frame set touched"):
            s.write_frame(run, make_judgement(1000), [make_track("T1")], evidence=[photo("T2", first=True)])
        assert s.frames(run) == []


def test_unknown_track_or_photo_is_a_store_error(filled):
    with FindingsStore(filled, readonly=True) as s:
        with pytest.raises(StoreError, match="no violation track 'nope'"):
            s.evidence(track_id="nope")
        for bad in (999, "x", 2 ** 70):
            with pytest.raises(StoreError, match="no evidence photo"):
                s.evidence_jpeg(bad)


def test_a_v9_store_reads_with_no_photos_and_migrates_on_a_writable_open(tmp_path):
    db = tmp_path / "old.sqlite"
    conn = sqlite3.connect(db, isolation_level=None)
    migrate(conn, 9)
    conn.close()
    with FindingsStore(db, readonly=True) as s:
        assert s.evidence() == []
    assert sqlite3.connect(db).execute("PRAGMA user_version").fetchone()[0] == 9   # read-only: untouched
    with FindingsStore(db) as s:
        run = s.open_run(make_manifest())
        frame(s, run, 1000, [photo(first=True)], make_track())
        assert len(s.evidence()) == 1


def test_the_archive_carries_the_photos_with_the_tracks_new_ids(filled, tmp_path):
    from clearance_engine.fleet.archive import merge

    second = tmp_path / "g.sqlite"
    with FindingsStore(second) as s:
        run = s.open_run(make_manifest(started_at="2026-12-13T07:00:00.000+00:00"))
        frame(s, run, 1000, [photo(first=True, tag=9)], make_track())
    arch = tmp_path / "line.sqlite"
    merge([filled, second], arch)
    merge([filled, second], arch)                     # again: nothing added
    with FindingsStore(arch, readonly=True) as a:
        rows = a.evidence(jpeg=True)
        tracks = {t["id"] for t in a.tracks()}
    assert [(r["track_id"], r["frame_ts"], r["camera"]) for r in rows] == [
        ("R1:T1", 1000, "cam0"), ("R1:T1", 1000, "cam2"), ("R1:T1", 2000, "cam2"), ("R2:T1", 1000, "cam2")]
    assert {r["track_id"] for r in rows} == tracks
    assert [r["jpeg"] for r in rows] == [jpeg(2), jpeg(1), jpeg(3), jpeg(9)]
    assert len({r["id"] for r in rows}) == 4


# ------------------------------------------------------------------ the CLI

def cli(*args):
    return CliRunner().invoke(main, ["audit", "evidence", *map(str, args)])


def test_cli_writes_the_tracks_photos_named_by_track_time_and_camera(filled, tmp_path):
    out = tmp_path / "photos"
    out.mkdir()
    res = cli(filled, "T1", "--out", out, "--json")
    assert res.exit_code == 0, res.output
    rows = json.loads(res.stdout)
    names = sorted(p.name for p in out.iterdir())
    assert [r["kept"] for r in rows] == ["first", "first", "minimum"]
    assert sorted(r["file"].rsplit("/", 1)[1] for r in rows) == names == [
        "R1_T1_19700101T000000.000001000Z_cam0.jpg", "R1_T1_19700101T000000.000001000Z_cam2.jpg",
        "R1_T1_19700101T000000.000002000Z_cam2.jpg"]
    assert (out / names[-1]).read_bytes() == jpeg(3) and rows[0]["time"] == "1970-01-01T00:00:00.000Z"
    assert rows[1]["conductor_x_px"] is None and rows[1]["marker_y_px"] == 120.25
    res = cli(filled, "R1:T1")                              # lines, nothing written
    assert res.exit_code == 0 and len(res.stdout.splitlines()) == 3 and "minimum" in res.stdout


def test_cli_errors_name_the_track_or_the_folder(filled, tmp_path):
    res = cli(filled, "T7")
    assert res.exit_code == 2 and res.stderr.startswith("error: ") and "'T7'" in res.stderr
    assert len(res.stderr.splitlines()) == 1 and "Traceback" not in res.output
    res = cli(filled, "T1", "--out", tmp_path / "missing")
    assert res.exit_code == 2 and "track T1" in res.stderr and "does not exist" in res.stderr
    assert not (tmp_path / "missing").exists()
    res = cli(tmp_path / "none.sqlite", "T1")
    assert res.exit_code == 2 and "not found" in res.stderr


# ------------------------------------------------------------------ PostGIS line archive

def _fleet_server_fixtures():
    """The throwaway PostGIS server fixtures of tests/fleet/conftest.py."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "fleet" / "conftest.py"
    spec = importlib.util.spec_from_file_location("fleet_pg_server", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.pg_server, module.pg_database


pg_server, pg_database = _fleet_server_fixtures()


def test_a_postgis_archive_carries_the_photos_and_audit_evidence_reads_them(filled, tmp_path, pg_database):
    from clearance_engine.fleet.archive import merge

    dsn = pg_database("evidence")
    assert [r["action"] for s in merge([filled], dsn)["stores"] for r in s["runs"]] == ["added"]
    assert [r["action"] for s in merge([filled], dsn)["stores"] for r in s["runs"]] == ["unchanged"]
    out = tmp_path / "photos"
    out.mkdir()
    res = cli(dsn, "T1", "--out", out, "--json")
    assert res.exit_code == 0, res.output
    rows = json.loads(res.stdout)
    assert [(r["track_id"], r["frame_ts"], r["camera"], r["kept"]) for r in rows] == [
        ("R1:T1", 1000, "cam0", "first"), ("R1:T1", 1000, "cam2", "first"), ("R1:T1", 2000, "cam2", "minimum")]
    assert [Path(r["file"]).read_bytes() for r in rows] == [jpeg(2), jpeg(1), jpeg(3)]
