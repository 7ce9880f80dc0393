"""Findings store: one SQLite file (WAL, foreign keys on) per flight or corridor.

What was measured is kept apart from how it was judged:

    runs            one row per run (flight), with its RunManifest as JSON
    frames          one row per frame set of a run, unique by frame_ts; a
                    degraded frame (could not be judged) keeps its reason
    measurements    per conductor point: world xyz and lon/lat/h, conductor,
                    span, chainage, ground, clearance, observed depth
    judgement_sets  one rule table applied to the measurements; the live
                    judging of the runs writes set 1, a re-judge adds a set
    judgements      threshold, margin, status per (set, measurement)
    tracks          violation tracks per judgement set (records.Track + status)
    reviews         accepted / rejected per target (kind, id); the latest wins
    run_state       per frame set of a run, the judging state (fusion memory,
                    tracker, guidance smoothing) an exact resume restores
    run_analysis    per run: the design model (survey conductor temperature,
                    or why design clearances are null) and the grading used
    fall_in         trees beside the line tall enough to fall into it, per
                    (set, run, finding id): height, distance, span
    wind_swing      objects inside the wind-swing distance of a swung edge
                    conductor, per (set, run, finding id): clearances, status
    wind_swing_observed  per run, span, side and 1 m of edge conductor: how
                    far beyond the swung conductor its side band was seen
    evidence        JPEG crops of the camera images showing a live track's
                    obstacle (its first sighting, its current minimum)

Tracks carry their ``condition`` (survey, design: found only at the design
condition, forecast: a tree due to break its rule soon), their severity
``grade`` and, for trees, the growth forecast.

Track ids are unique per store: the store keeps ``R<run_id>:<tracker id>``
(e.g. ``R2:T1-T2:tree:1``), so two surveys of one span never share an id.
A run is leased to the live process writing it: a second writer of the same
run is refused (RunInProgressError) instead of judging it twice.

Readers (``readonly=True``) open the file read-only and never write to it;
an older schema is migrated in a private in-memory copy.

Every frame is written in ONE transaction (frame row, its measurements and
judgements, the tracks it touched, their photos), so a crash leaves whole
frames only.
Writing a frame_ts again replaces that frame: replays after a crash are safe.

Floats read back as NaN where missing (SQLite stores NULL; it has no NaN).
"""
from __future__ import annotations

import dataclasses
import datetime as _dt
import functools
import hashlib
import json
import math
import os
import socket
import sqlite3
import urllib.parse
import uuid
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..arrays import check_shape
from ..errors import RunInProgressError, StoreError
from ..geo.crs import LocalFrame
from ..records import (
    CONFIRMED,
    STATUSES,
    SURVEY,
    SUSPECTED,
    FrameJudgement,
    Track,
    split_condition,
    with_condition,
)

REVIEWS = ("accepted", "rejected")
# Review targets use the export's feature kinds.
REVIEW_KINDS = ("measurement", "violation")
TRACK_STATUSES = (CONFIRMED, SUSPECTED)
LIVE_JUDGEMENT_SET = 1


# --------------------------------------------------------------------------
# run manifest
# --------------------------------------------------------------------------

@dataclass(frozen=True)
class RunManifest:
    """What a run was made of, so its findings can be traced and reproduced.

    rules_id:          RuleSet.id (standard, profile, voltage, hash).
    rules_sha256:      full hash of the rule file.
    rules_standard, rules_profile, voltage_kv: the table's description.
    plugins:           (name, version) of every loaded plugin.
    corridor_line_id, corridor_path, corridor_sha256: the corridor model.
    rig_path, rig_sha256: the rig calibration file, None when there is none.
    local_crs:         the world frame's projected CRS (e.g. "EPSG:4547").
    software_version:  clearance-engine version.
    started_at:        ISO 8601 UTC time the run started.
    extra:             free JSON-serialisable details.
    """

    rules_id: str
    rules_sha256: str
    rules_standard: str
    rules_profile: str | None
    voltage_kv: float
    plugins: tuple[tuple[str, str], ...]
    corridor_line_id: str
    corridor_path: str
    corridor_sha256: str
    local_crs: str
    software_version: str
    rig_path: str | None = None
    rig_sha256: str | None = None
    started_at: str = field(default_factory=lambda: _utc_now())
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        # Lists (e.g. from JSON) become tuples so the manifest stays immutable.
        object.__setattr__(self, "plugins", tuple((str(n), str(v)) for n, v in self.plugins))
        object.__setattr__(self, "voltage_kv", float(self.voltage_kv))

    @classmethod
    def for_ruleset(cls, ruleset, **kwargs) -> "RunManifest":
        """A manifest whose rule fields come from a ``rules.RuleSet``."""
        return cls(rules_id=ruleset.id, rules_sha256=ruleset.file_sha256,
                   rules_standard=ruleset.standard, rules_profile=ruleset.profile,
                   voltage_kv=ruleset.voltage_kv, **kwargs)

    def to_dict(self) -> dict[str, Any]:
        """JSON-compatible dict (e.g. for ``clearance_on_run_start``)."""
        return json.loads(self.to_json())

    def to_json(self) -> str:
        try:
            return json.dumps(dataclasses.asdict(self), sort_keys=True, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise StoreError(f"run manifest is not JSON-serialisable: {exc}") from None

    @classmethod
    def from_json(cls, text: str) -> "RunManifest":
        data = json.loads(text)
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})


def _utc_now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="milliseconds")


# --------------------------------------------------------------------------
# schema: migration i brings user_version from i to i + 1
# --------------------------------------------------------------------------

_V1 = """
CREATE TABLE runs (
    id INTEGER PRIMARY KEY,
    run_key TEXT NOT NULL UNIQUE,
    rules_id TEXT NOT NULL,
    local_crs TEXT NOT NULL,
    started_at TEXT NOT NULL,
    live_judgement_set INTEGER NOT NULL REFERENCES judgement_sets(id),
    manifest_json TEXT NOT NULL
);
CREATE TABLE judgement_sets (
    id INTEGER PRIMARY KEY,
    rules_id TEXT NOT NULL,
    source TEXT NOT NULL,
    created_at TEXT NOT NULL,
    note TEXT
);
CREATE TABLE frames (
    id INTEGER PRIMARY KEY,
    run_id INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    frame_ts INTEGER NOT NULL,
    n_points INTEGER NOT NULL,
    degraded_reason TEXT,
    written_at TEXT NOT NULL,
    UNIQUE (run_id, frame_ts)
);
CREATE TABLE measurements (
    id INTEGER PRIMARY KEY,
    frame_id INTEGER NOT NULL REFERENCES frames(id) ON DELETE CASCADE,
    idx INTEGER NOT NULL,
    x REAL, y REAL, z REAL,
    lon REAL, lat REAL, h REAL,
    conductor_id TEXT,
    span_id TEXT,
    chainage_m REAL,
    ground_alt_m REAL,
    ground_class TEXT,
    clearance_m REAL,
    observed_depth_m REAL,
    UNIQUE (frame_id, idx)
);
CREATE TABLE judgements (
    judgement_set INTEGER NOT NULL REFERENCES judgement_sets(id) ON DELETE CASCADE,
    measurement_id INTEGER NOT NULL REFERENCES measurements(id) ON DELETE CASCADE,
    threshold_m REAL,
    margin_m REAL,
    status TEXT NOT NULL,
    PRIMARY KEY (judgement_set, measurement_id)
);
CREATE TABLE tracks (
    judgement_set INTEGER NOT NULL REFERENCES judgement_sets(id) ON DELETE CASCADE,
    run_id INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    track_id TEXT NOT NULL,
    span_id TEXT,
    ground_class TEXT NOT NULL,
    threshold_m REAL,
    min_clearance_m REAL,
    chainage_m REAL,
    x REAL, y REAL, z REAL,
    lon REAL, lat REAL, h REAL,
    chainage_lo_m REAL,
    chainage_hi_m REAL,
    first_ts INTEGER NOT NULL,
    last_ts INTEGER NOT NULL,
    frames INTEGER NOT NULL,
    status TEXT NOT NULL,
    frame_ts_seen TEXT NOT NULL,
    PRIMARY KEY (judgement_set, run_id, track_id)
);
CREATE INDEX judgements_by_measurement ON judgements(measurement_id);
"""

# v2: reviews, the design-condition clearance column, lookup indexes.
_V2 = """
CREATE TABLE reviews (
    id INTEGER PRIMARY KEY,
    target_kind TEXT NOT NULL,
    target_id TEXT NOT NULL,
    review TEXT NOT NULL,
    note TEXT,
    reviewed_at TEXT NOT NULL
);
CREATE INDEX reviews_by_target ON reviews(target_kind, target_id);
ALTER TABLE judgements ADD COLUMN design_clearance_m REAL;
CREATE INDEX judgements_by_status ON judgements(judgement_set, status);
CREATE INDEX measurements_by_span ON measurements(span_id, chainage_m);
"""

# v3: how a run ended (completed, interrupted, error); NULL while running
# or after a crash, so a SIGKILLed run reads as not ended.
_V3 = """
ALTER TABLE runs ADD COLUMN ended_at TEXT;
ALTER TABLE runs ADD COLUMN end_reason TEXT;
"""

# v4: the evidence of a violation track seen only in part (JSON; NULL for a
# measured one): why it is suspected, the seen top, its plan distance.
_V4 = """
ALTER TABLE tracks ADD COLUMN evidence_json TEXT;
"""

# v5: the judging state per frame set (exact resume); the run lease (owner
# pid, host and process start token); track ids unique per store: every
# track id gets its run's prefix ``R<run_id>:``, and each review of an old
# id becomes one review per run that had a track of that id.
_V5 = """
CREATE TABLE run_state (
    run_id INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    frame_ts INTEGER NOT NULL,
    state BLOB NOT NULL,
    PRIMARY KEY (run_id, frame_ts)
);
ALTER TABLE runs ADD COLUMN owner_pid INTEGER;
ALTER TABLE runs ADD COLUMN owner_host TEXT;
ALTER TABLE runs ADD COLUMN owner_start TEXT;
INSERT INTO reviews (target_kind, target_id, review, note, reviewed_at)
    SELECT r.target_kind, 'R' || t.run_id || ':' || r.target_id, r.review, r.note, r.reviewed_at
    FROM reviews r JOIN (SELECT DISTINCT run_id, track_id FROM tracks) t ON t.track_id = r.target_id
    WHERE r.target_kind = 'violation' ORDER BY r.id, t.run_id;
DELETE FROM reviews WHERE target_kind = 'violation' AND target_id IN (SELECT track_id FROM tracks);
UPDATE tracks SET track_id = 'R' || run_id || ':' || track_id;
"""

# v6 (issue 23, analysis): the status at the design condition per judgement;
# per track its condition, grade and growth forecast; per run the design
# model and grading; fall-in findings of their own.
_V6 = """
ALTER TABLE judgements ADD COLUMN design_status TEXT;
ALTER TABLE tracks ADD COLUMN condition TEXT NOT NULL DEFAULT 'survey';
ALTER TABLE tracks ADD COLUMN grade TEXT;
ALTER TABLE tracks ADD COLUMN years_to_violation REAL;
ALTER TABLE tracks ADD COLUMN growth_m_per_year REAL;
CREATE TABLE run_analysis (
    run_id INTEGER PRIMARY KEY REFERENCES runs(id) ON DELETE CASCADE,
    design_json TEXT NOT NULL,
    grading_source TEXT
);
CREATE TABLE fall_in (
    judgement_set INTEGER NOT NULL REFERENCES judgement_sets(id) ON DELETE CASCADE,
    run_id INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    finding_id TEXT NOT NULL,
    span_id TEXT,
    chainage_m REAL,
    conductor_id TEXT,
    x REAL, y REAL, z REAL,
    lon REAL, lat REAL, h REAL,
    tree_height_m REAL NOT NULL,
    horizontal_distance_m REAL NOT NULL,
    margin_m REAL NOT NULL,
    excess_m REAL NOT NULL,
    first_ts INTEGER NOT NULL,
    last_ts INTEGER NOT NULL,
    frames INTEGER NOT NULL,
    PRIMARY KEY (judgement_set, run_id, finding_id)
);
"""

# v7: the corridor model travels with the findings: the file each run was
# judged against, whole, by its sha256 (the manifest's corridor_sha256).
_V7 = """
CREATE TABLE corridor_copies (
    sha256 TEXT PRIMARY KEY,
    name TEXT NOT NULL,
    content BLOB NOT NULL,
    stored_at TEXT NOT NULL
);
"""

# v8: the surface the judge used, kept at judging time so a point-cloud
# export needs no re-run: one point per SURFACE_VOXEL_M voxel and run (the
# first seen), with its ground class; bounded by the area flown.
_V8 = """
CREATE TABLE surface_points (
    run_id INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    ix INTEGER NOT NULL, iy INTEGER NOT NULL, iz INTEGER NOT NULL,
    frame_ts INTEGER NOT NULL,
    x REAL NOT NULL, y REAL NOT NULL, z REAL NOT NULL,
    ground_class TEXT,
    PRIMARY KEY (run_id, ix, iy, iz)
);
"""

# v9: wind-swing findings (issue 23). v10: image evidence of tracks (issue 24).
# v9 (issue 23): wind-swing findings (analysis/windswing.py), one row per
# tracked finding like fall_in, and per 1 m of edge conductor how far beyond
# the swung conductor the side band was seen (reach_m) against the distance
# plus margin it had to be seen to (need_m): no finding is never "safe".
_V9 = """
CREATE TABLE wind_swing (
    judgement_set INTEGER NOT NULL REFERENCES judgement_sets(id) ON DELETE CASCADE,
    run_id INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    finding_id TEXT NOT NULL,
    span_id TEXT,
    side INTEGER NOT NULL,
    chainage_m REAL,
    conductor_id TEXT,
    ground_class TEXT NOT NULL,
    x REAL, y REAL, z REAL,
    lon REAL, lat REAL, h REAL,
    horizontal_clearance_m REAL NOT NULL,
    clearance_3d_m REAL NOT NULL,
    required_m REAL NOT NULL,
    margin_m REAL NOT NULL,
    deficit_m REAL NOT NULL,
    blowout_deg REAL NOT NULL,
    design_wind_ms REAL NOT NULL,
    status TEXT NOT NULL,
    grade TEXT,
    first_ts INTEGER NOT NULL,
    last_ts INTEGER NOT NULL,
    frames INTEGER NOT NULL,
    PRIMARY KEY (judgement_set, run_id, finding_id)
);
CREATE TABLE wind_swing_observed (
    run_id INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    span_id TEXT NOT NULL,
    side INTEGER NOT NULL,
    bin INTEGER NOT NULL,
    frame_ts INTEGER NOT NULL,
    reach_m REAL NOT NULL,
    need_m REAL NOT NULL,
    PRIMARY KEY (run_id, span_id, side, bin)
);
"""

# v10 (issue 24): image evidence of the live judging's tracks: JPEG crops of
# the camera images around each track's obstacle, a bounded few per track
# (its first sighting, its current minimum), made onboard (cv2); the store
# only keeps and serves the bytes.
_V10 = """
CREATE TABLE evidence (
    id INTEGER PRIMARY KEY,
    run_id INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    track_id TEXT NOT NULL,
    frame_ts INTEGER NOT NULL,
    camera TEXT NOT NULL,
    subject TEXT NOT NULL,
    width_px INTEGER NOT NULL,
    height_px INTEGER NOT NULL,
    crop_x0_px INTEGER NOT NULL,
    crop_y0_px INTEGER NOT NULL,
    scale REAL NOT NULL,
    marker_x_px REAL, marker_y_px REAL,
    conductor_x_px REAL, conductor_y_px REAL,
    clearance_m REAL,
    is_first INTEGER NOT NULL,
    is_minimum INTEGER NOT NULL,
    jpeg BLOB NOT NULL,
    UNIQUE (run_id, track_id, frame_ts, camera)
);
CREATE INDEX evidence_by_track ON evidence(track_id);
"""

EVIDENCE_SUBJECTS = ("obstacle", "conductor")
EVIDENCE_MAX_BYTES = 512 * 1024      # one photo; the onboard side aims at ~60 kB


@dataclass(frozen=True)
class EvidencePhoto:
    """One JPEG crop of a camera image showing a track's obstacle, made
    onboard (onboard/evidence.py, cv2); the store checks and keeps the bytes.

    track_id: the tracker's id (the store keeps ``R<run_id>:<id>``).
    camera: the rig camera's name. subject: what the crop is centred on,
    "obstacle" (the surface point below the conductor) or "conductor".
    width_px, height_px: the JPEG's size; crop_origin_px: the top-left
    corner (x, y) in the full image of the window it was cut from; scale:
    photo px per image px (<= 1: a wider window scaled down). marker_px /
    conductor_px: (x, y) px in the photo of the surface point and of the
    conductor point above it, None where outside it (image px = (photo px +
    0.5) / scale - 0.5 + crop origin). clearance_m: the track's clearance in this frame
    set (NaN: top unseen). first / minimum: kept as the track's first
    sighting / as its minimum so far.
    """

    track_id: str
    camera: str
    subject: str
    width_px: int
    height_px: int
    crop_origin_px: tuple[int, int]
    marker_px: tuple[float, float] | None
    conductor_px: tuple[float, float] | None
    clearance_m: float
    first: bool
    minimum: bool
    jpeg: bytes
    scale: float = 1.0


# v11 (issue 23 point 7): which growth rate a tree track's forecast used:
# "measured" (its obstacle matched across two surveys of an archive, the
# change per year of fleet.history) or "rule" (the table's class rate).
_V11 = """
ALTER TABLE tracks ADD COLUMN growth_source TEXT;
"""

MIGRATIONS: tuple[str, ...] = (_V1, _V2, _V3, _V4, _V5, _V6, _V7, _V8, _V9, _V10, _V11)
SURFACE_VOXEL_M = 0.25
SURFACE_POINTS_PER_FRAME = 20_000      # more are thinned evenly (bounded store growth per frame set)
SCHEMA_VERSION = len(MIGRATIONS)


def migrate(conn: sqlite3.Connection, target: int = SCHEMA_VERSION) -> int:
    """Apply the migrations from the file's user_version up to ``target``.

    Each migration runs in its own transaction together with its
    user_version bump, so an interrupted migration leaves the old version.
    Returns the version reached.
    """
    version = conn.execute("PRAGMA user_version").fetchone()[0]
    for number in range(version, target):
        script = f"BEGIN IMMEDIATE;\n{MIGRATIONS[number]}\nPRAGMA user_version = {number + 1};\nCOMMIT;"
        try:
            conn.executescript(script)
        except sqlite3.Error:
            if conn.in_transaction:
                conn.rollback()
            raise
    return max(version, target)


# --------------------------------------------------------------------------
# the store
# --------------------------------------------------------------------------

_MEASUREMENT_COLS = """
    m.id AS measurement_id, f.run_id AS run_id, f.frame_ts AS frame_ts, m.idx AS idx,
    m.x, m.y, m.z, m.lon, m.lat, m.h, m.conductor_id, m.span_id, m.chainage_m,
    m.ground_alt_m, m.ground_class, m.clearance_m, m.observed_depth_m,
    j.judgement_set AS judgement_set, j.threshold_m, j.margin_m, j.status,
    j.design_clearance_m, j.design_status, s.rules_id AS rules_id
"""
_FLOAT_KEYS = {"x", "y", "z", "lon", "lat", "h", "chainage_m", "ground_alt_m", "clearance_m",
               "observed_depth_m", "threshold_m", "margin_m", "design_clearance_m",
               "min_clearance_m", "chainage_lo_m", "chainage_hi_m", "years_to_violation",
               "growth_m_per_year", "tree_height_m", "horizontal_distance_m", "excess_m",
               "horizontal_clearance_m", "clearance_3d_m", "required_m", "deficit_m", "blowout_deg",
               "design_wind_ms"}


# Seconds a writer waits for another writer's transaction (BEGIN IMMEDIATE
# retries through SQLite's busy handler): frames are short transactions, so
# two runs writing one store are serialised, not refused.
BUSY_TIMEOUT_S = 60.0


class FindingsStore:
    """The findings of one or more runs in one SQLite file.

    The live judgement set (1) holds one rule table for the whole store:
    every run in a store is judged live with the same RuleSet.id.

    ``create=False`` refuses a missing file, and a file without our schema
    (a zero-byte file included) without writing to it. ``readonly=True``
    (implies create=False) opens the file read-only: nothing is written to
    it, and an older schema is migrated in an in-memory copy. A writable
    open migrates an older schema in place. A newer schema, a file that is
    not SQLite or a SQLite file of another application raise StoreError.
    """

    def __init__(self, path: str | Path, *, create: bool = True, readonly: bool = False):
        self.path = Path(path)
        self.readonly = bool(readonly)
        if (readonly or not create) and not self.path.is_file():
            raise StoreError(f"findings store not found: {self.path}")
        self._conn = None
        self._frames: dict[int, LocalFrame] = {}
        self._leases: set[int] = set()
        try:
            self._conn = self._connect()
            self._conn.row_factory = sqlite3.Row
            self._setup(create and not readonly)
        except sqlite3.DatabaseError as exc:
            self.close()
            # OperationalError (locked, read-only, I/O) is a DatabaseError too.
            if "malformed" in str(exc):
                what = "findings store is damaged"
            elif "not a database" in str(exc) or not isinstance(exc, sqlite3.OperationalError):
                what = "not a findings store"
            else:
                what = "cannot open findings store"
            raise StoreError(f"{self.path}: {what} ({exc})") from None
        except StoreError:
            self.close()
            raise

    def _connect(self) -> sqlite3.Connection:
        # Autocommit mode: transactions are explicit (BEGIN IMMEDIATE) below.
        if not self.readonly:
            return sqlite3.connect(str(self.path), isolation_level=None, timeout=BUSY_TIMEOUT_S)
        base = "file:" + urllib.parse.quote(str(self.path.resolve()))
        conn = sqlite3.connect(base + "?mode=ro", uri=True, isolation_level=None,
                               timeout=BUSY_TIMEOUT_S)
        try:
            conn.execute("PRAGMA user_version").fetchone()
            return conn
        except sqlite3.OperationalError:
            # A WAL store in a read-only folder without its -shm cannot be
            # opened mode=ro. With no -wal there is nothing uncommitted and
            # no writer (one would need the folder), so read it as immutable.
            conn.close()
            if Path(str(self.path) + "-wal").exists():
                raise
        return sqlite3.connect(base + "?mode=ro&immutable=1", uri=True, isolation_level=None,
                               timeout=BUSY_TIMEOUT_S)

    def _setup(self, create: bool) -> None:
        conn = self._conn
        version = conn.execute("PRAGMA user_version").fetchone()[0]  # fails on non-SQLite
        if version > SCHEMA_VERSION:
            raise StoreError(f"{self.path}: findings store schema v{version} is newer than this "
                             f"software supports (v{SCHEMA_VERSION}); upgrade clearance-engine")
        tables = conn.execute("SELECT count(*) FROM sqlite_master WHERE type = 'table'").fetchone()[0]
        if version == 0 and (tables or not create):
            raise StoreError(f"{self.path}: not a findings store")
        if version:
            _check_schema(conn, version, self.path)
        if self.readonly:
            # An audit reads every row: check the pages first, so a damaged
            # page is one error up front, not a half-written export.
            problems = [r[0] for r in conn.execute("PRAGMA quick_check(3)").fetchall()]
            if problems != ["ok"]:
                raise StoreError(f"{self.path}: findings store is damaged ({'; '.join(problems)})")
            if version < SCHEMA_VERSION:
                self._conn = _migrated_copy(conn)
                conn.close()
            self._conn.execute("PRAGMA query_only = ON")
            return
        mode = conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
        if mode.lower() != "wal":
            raise StoreError(f"{self.path}: cannot switch to WAL journal mode (got {mode})")
        # FULL: a committed frame survives power loss too, not only a crash.
        conn.execute("PRAGMA synchronous = FULL")
        conn.execute("PRAGMA foreign_keys = ON")
        migrate(conn)

    # context manager -------------------------------------------------------

    def close(self) -> None:
        """Release this process's run leases and close the file."""
        if self._conn is None:
            return
        for run_id in sorted(self._leases):
            try:
                self._release(self._conn, run_id)
            except sqlite3.Error:
                pass            # closing must not fail; a dead owner's lease is stale anyway
        self._leases.clear()
        self._conn.close()
        self._conn = None

    def __enter__(self) -> "FindingsStore":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def schema_version(self) -> int:
        return self._db.execute("PRAGMA user_version").fetchone()[0]

    @property
    def _db(self) -> sqlite3.Connection:
        if self._conn is None:
            raise StoreError(f"{self.path}: findings store is closed")
        return self._conn

    def _write(self):
        return _Transaction(self._db, self.path)

    # runs ------------------------------------------------------------------

    def open_run(self, manifest: RunManifest, *, run_key: str | None = None) -> int:
        """Start a run, or resume the run named ``run_key``; returns its run_id.

        Without ``run_key`` every call starts a new run. A resumed run must
        have the same rule table and local CRS (else StoreError). The live
        judgement set (1) holds one rule table: a run with another table
        needs another store, or a re-judge.
        """
        LocalFrame(manifest.local_crs)  # a bad CRS fails here, not on the first frame
        text = manifest.to_json()
        with self._write() as db:
            if run_key is not None:
                row = db.execute("SELECT id, rules_id, local_crs FROM runs WHERE run_key = ?",
                                 (run_key,)).fetchone()
                if row is not None:
                    if (row["rules_id"], row["local_crs"]) != (manifest.rules_id, manifest.local_crs):
                        raise StoreError(
                            f"{self.path}: run '{run_key}' was opened with rules {row['rules_id']} "
                            f"in {row['local_crs']}; cannot resume it with rules {manifest.rules_id} "
                            f"in {manifest.local_crs}")
                    self._take_lease(db, int(row["id"]), run_key)
                    # running again: not ended until it says so
                    db.execute("UPDATE runs SET ended_at = NULL, end_reason = NULL WHERE id = ?",
                               (row["id"],))
                    return int(row["id"])
            live = db.execute("SELECT id, rules_id FROM judgement_sets WHERE id = ?",
                              (LIVE_JUDGEMENT_SET,)).fetchone()
            if live is None:
                db.execute("INSERT INTO judgement_sets (id, rules_id, source, created_at) "
                           "VALUES (?, ?, 'live', ?)", (LIVE_JUDGEMENT_SET, manifest.rules_id, _utc_now()))
            elif live["rules_id"] != manifest.rules_id:
                raise StoreError(
                    f"{self.path}: this store was judged live with rules {live['rules_id']}; "
                    f"a run with rules {manifest.rules_id} needs another store file")
            cur = db.execute(
                "INSERT INTO runs (run_key, rules_id, local_crs, started_at, live_judgement_set, "
                "manifest_json) VALUES (?, ?, ?, ?, ?, ?)",
                (run_key or f"run-{uuid.uuid4().hex}", manifest.rules_id,
                 manifest.local_crs, manifest.started_at, LIVE_JUDGEMENT_SET, text))
            run_id = int(cur.lastrowid)
            if run_key is None:
                db.execute("UPDATE runs SET run_key = ? WHERE id = ?", (f"run-{run_id}", run_id))
            self._take_lease(db, run_id, run_key or f"run-{run_id}")
            return run_id

    def _take_lease(self, db, run_id: int, run_key: str) -> None:
        """Make this process the run's writer, or raise RunInProgressError
        when another live process is (inside open_run's transaction)."""
        row = db.execute("SELECT owner_pid, owner_host, owner_start FROM runs WHERE id = ?",
                         (run_id,)).fetchone()
        if row["owner_pid"] is not None and _owner_alive(row["owner_pid"], row["owner_host"],
                                                          row["owner_start"]):
            raise RunInProgressError(
                f"{self.path}: run in progress: run '{run_key}' is being written by process "
                f"{row['owner_pid']} on {row['owner_host']}; wait for it to end (or stop it)")
        pid = os.getpid()
        db.execute("UPDATE runs SET owner_pid = ?, owner_host = ?, owner_start = ? WHERE id = ?",
                   (pid, socket.gethostname(), _process_token(pid), run_id))
        self._leases.add(run_id)

    def _release(self, db, run_id: int) -> None:
        db.execute("UPDATE runs SET owner_pid = NULL, owner_host = NULL, owner_start = NULL "
                   "WHERE id = ? AND owner_pid = ? AND owner_host = ?",
                   (run_id, os.getpid(), socket.gethostname()))

    def runs(self) -> list[dict]:
        """Every run: id, run_key, rules_id, local_crs, started_at, ended_at and
        end_reason (both None while running, or when the process died)."""
        rows = self._db.execute("SELECT id, run_key, rules_id, local_crs, started_at, ended_at, "
                                "end_reason FROM runs ORDER BY id").fetchall()
        return [dict(r) for r in rows]

    def end_run(self, run_id: int, reason: str) -> None:
        """Mark a run ended (``completed``, ``interrupted: ...``, ``error: ...``)."""
        with self._write() as db:
            cur = db.execute("UPDATE runs SET ended_at = ?, end_reason = ? WHERE id = ?",
                             (_utc_now(), str(reason), int(run_id)))
            if cur.rowcount == 0:
                raise StoreError(f"{self.path}: no run {run_id}")
            self._release(db, int(run_id))
        self._leases.discard(int(run_id))

    def run_owner(self, run_id: int) -> dict | None:
        """The live process writing a run (pid, host), None when none is."""
        row = self._db.execute("SELECT owner_pid, owner_host, owner_start FROM runs WHERE id = ?",
                               (int(run_id),)).fetchone()
        if row is None:
            raise StoreError(f"{self.path}: no run {run_id}")
        if row["owner_pid"] is None or not _owner_alive(row["owner_pid"], row["owner_host"],
                                                        row["owner_start"], own_is_alive=True):
            return None
        return {"pid": row["owner_pid"], "host": row["owner_host"]}

    def manifest(self, run_id: int) -> RunManifest:
        row = self._db.execute("SELECT manifest_json FROM runs WHERE id = ?", (run_id,)).fetchone()
        if row is None:
            raise StoreError(f"{self.path}: no run {run_id}")
        try:
            return RunManifest.from_json(row["manifest_json"])
        except (TypeError, ValueError, AttributeError) as exc:
            raise StoreError(f"{self.path}: run {run_id}: manifest is damaged ({exc})") from None

    def run_health(self) -> list[dict]:
        """Per run, what it judged: id, run_key, frames, judged_frames (not
        degraded), degraded_frames, measurements (live set),
        corridor_mismatch_frames (degraded with a reason starting
        "corridor mismatch"). A run with judged_frames or measurements 0
        judged nothing: "nothing found" there is not "nothing there"."""
        rows = self._db.execute(
            "SELECT r.id, r.run_key, "
            "(SELECT count(*) FROM frames f WHERE f.run_id = r.id) AS frames, "
            "(SELECT count(*) FROM frames f WHERE f.run_id = r.id AND f.degraded_reason IS NULL) "
            "AS judged_frames, "
            "(SELECT count(*) FROM frames f WHERE f.run_id = r.id AND f.degraded_reason LIKE "
            "'corridor mismatch%') AS corridor_mismatch_frames, "
            "(SELECT count(*) FROM measurements m JOIN frames f ON f.id = m.frame_id "
            "JOIN judgements j ON j.measurement_id = m.id AND j.judgement_set = r.live_judgement_set "
            "WHERE f.run_id = r.id) AS measurements "
            "FROM runs r ORDER BY r.id").fetchall()
        out = []
        for r in rows:
            d = dict(r)
            d["degraded_frames"] = d["frames"] - d["judged_frames"]
            out.append(d)
        return out

    def _run(self, db, run_id: int) -> sqlite3.Row:
        row = db.execute("SELECT id, rules_id, local_crs, live_judgement_set FROM runs WHERE id = ?",
                         (run_id,)).fetchone()
        if row is None:
            raise StoreError(f"{self.path}: no run {run_id}")
        return row

    def _local_frame(self, run: sqlite3.Row) -> LocalFrame:
        frame = self._frames.get(run["id"])
        if frame is None:
            frame = self._frames[run["id"]] = LocalFrame(run["local_crs"])
        return frame

    # frames ----------------------------------------------------------------

    def write_frame(self, run_id: int, judgement: FrameJudgement | None,
                    tracks: Sequence[Track] = (), *, degraded_reason: str | None = None,
                    frame_ts: int | None = None, state: bytes | None = None,
                    fall_in: Sequence = (), surface: tuple | None = None,
                    wind_swing: Sequence = (), wind_observed: Sequence = (),
                    evidence: Sequence[EvidencePhoto] = ()) -> int:
        """Write one frame in one transaction; returns the frame row id.

        judgement: the judged frame, or None for a degraded frame (then
        ``degraded_reason`` and ``frame_ts`` are required). Its arrays are
        checked against ``len(judgement.points_world)`` ((N, 3) float64,
        world frame). tracks: the tracks this frame touched (upserted into
        the run's live judgement set). Writing a frame_ts already stored for
        the run replaces that frame. state: the judging state after this
        frame set (opaque bytes, see ``last_state``), written in the same
        transaction; a rewritten frame without state drops its old state.
        fall_in: the fall-in findings this frame touched
        (analysis.fallin.FallInFinding), upserted like tracks; wind_swing
        likewise (analysis.windswing.WindSwingFinding), wind_observed the
        frame's observed side bands ((span_id, side, bin, reach_m, need_m),
        the farthest reach of a bin kept). surface:
        ``(points_world (M, 3), ground_class (M,) names)``, the surface
        cells the judge used, kept one per SURFACE_VOXEL_M voxel (the first
        seen) for the point-cloud export. evidence: EvidencePhoto of tracks
        of this frame set; a photo kept as a minimum replaces the track's
        earlier minimum (its first sighting stays). A rewritten frame drops
        the photos it had.
        """
        if state is not None and not isinstance(state, (bytes, bytearray, memoryview)):
            raise StoreError(f"write_frame: state must be bytes, got {type(state).__name__}")
        if judgement is None:
            if not degraded_reason:
                raise StoreError("write_frame: a frame without judgement needs a degraded_reason")
            if frame_ts is None:
                raise StoreError("write_frame: a degraded frame without judgement needs frame_ts")
            ts, cols = int(frame_ts), None
        else:
            ts = int(judgement.frame_ts)
            if frame_ts is not None and int(frame_ts) != ts:
                raise StoreError(f"write_frame: frame_ts {frame_ts} != judgement.frame_ts {ts}")
            cols = _judgement_columns(judgement)
        photos = [_evidence_row(p) for p in evidence]
        stray = sorted({p[0] for p in photos} - {str(t.id) for t in tracks})
        if stray:
            raise StoreError(f"evidence of track {stray[0]}: not a track this frame set touched")
        with self._write() as db:
            run = self._run(db, run_id)
            jset = int(run["live_judgement_set"])
            if judgement is not None and judgement.rules_id != run["rules_id"]:
                raise StoreError(f"{self.path}: frame {ts} was judged with rules {judgement.rules_id}, "
                                 f"run {run_id} uses {run['rules_id']}")
            frame = self._local_frame(run)
            # Replace, not duplicate: cascades to measurements and judgements.
            db.execute("DELETE FROM frames WHERE run_id = ? AND frame_ts = ?", (run_id, ts))
            n = 0 if cols is None else len(cols["points_world"])
            cur = db.execute("INSERT INTO frames (run_id, frame_ts, n_points, degraded_reason, "
                             "written_at) VALUES (?, ?, ?, ?, ?)",
                             (run_id, ts, n, degraded_reason, _utc_now()))
            frame_id = int(cur.lastrowid)
            if n:
                self._insert_measurements(db, frame_id, jset, cols, frame)
            if tracks:
                self._upsert_tracks(db, jset, run_id, tracks, frame)
            if fall_in:
                self._upsert_fall_in(db, jset, run_id, fall_in, frame)
            if wind_swing:
                self._upsert_wind_swing(db, jset, run_id, wind_swing, frame)
            if wind_observed:
                self._upsert_wind_observed(db, run_id, ts, wind_observed)
            if surface is not None:
                self._insert_surface(db, run_id, ts, *surface)
            db.execute("DELETE FROM evidence WHERE run_id = ? AND frame_ts = ?", (run_id, ts))
            if photos:
                self._insert_evidence(db, run_id, ts, photos)
            db.execute("DELETE FROM run_state WHERE run_id = ? AND frame_ts = ?", (run_id, ts))
            if state is not None:
                db.execute("INSERT INTO run_state (run_id, frame_ts, state) VALUES (?, ?, ?)",
                           (run_id, ts, bytes(state)))
            return frame_id

    def _insert_surface(self, db, run_id: int, ts: int, points_world, ground_class) -> None:
        pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        cls = np.asarray(ground_class, dtype=object).reshape(-1)
        if len(cls) != len(pts):
            raise StoreError(f"write_frame: surface has {len(pts)} points and {len(cls)} classes")
        ok = np.isfinite(pts).all(axis=1)
        pts, cls = pts[ok], cls[ok]
        if len(pts) > SURFACE_POINTS_PER_FRAME:
            keep = np.linspace(0, len(pts) - 1, SURFACE_POINTS_PER_FRAME).astype(np.int64)
            pts, cls = pts[keep], cls[keep]
        vox = np.floor(pts / SURFACE_VOXEL_M).astype(np.int64)
        # whole columns to Python at once (a frame set holds thousands of points)
        names = {c: _str(c) for c in set(cls.tolist())}
        n = len(pts)
        db.executemany(
            "INSERT OR IGNORE INTO surface_points (run_id, ix, iy, iz, frame_ts, x, y, z, ground_class) "
            "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
            zip([int(run_id)] * n, *vox.T.tolist(), [int(ts)] * n, *pts.T.tolist(),
                [names[c] for c in cls.tolist()]))

    def _insert_evidence(self, db, run_id: int, ts: int, photos: list[tuple]) -> None:
        rows = [(int(run_id), track_key(run_id, p[0]), ts, *p[1:]) for p in photos]
        for key in sorted({r[1] for r, p in zip(rows, photos) if p[-2]}):
            # a new minimum: the old one goes, unless it is also the first sighting
            db.execute("DELETE FROM evidence WHERE run_id = ? AND track_id = ? AND is_minimum = 1 "
                       "AND is_first = 0", (int(run_id), key))
            db.execute("UPDATE evidence SET is_minimum = 0 WHERE run_id = ? AND track_id = ?", (int(run_id), key))
        db.executemany(
            "INSERT OR REPLACE INTO evidence (run_id, track_id, frame_ts, camera, subject, width_px, height_px, "
            "crop_x0_px, crop_y0_px, scale, marker_x_px, marker_y_px, conductor_x_px, conductor_y_px, "
            "clearance_m, is_first, is_minimum, jpeg) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            rows)

    def evidence(self, track_id=None, run_id: int | None = None, *, jpeg: bool = False) -> list[dict]:
        """The kept photos of the live tracks (of one track, named as
        ``track_key_of`` takes it, and / or one run), by run, track, frame
        and camera. Each dict: id, run_id, track_id (store id), tracker_id,
        frame_ts, camera, subject, width_px, height_px, crop_x0_px,
        crop_y0_px, scale (see EvidencePhoto), marker_x_px, marker_y_px, conductor_x_px,
        conductor_y_px (NaN where outside the crop), clearance_m, first,
        minimum (bool), kept ("first", "minimum" or "first,minimum"),
        jpeg_bytes (size); with ``jpeg`` also the bytes. StoreError for a
        track the store does not hold."""
        where, args = [], []
        if track_id is not None:
            key = self.track_key_of(track_id)
            if not self.has_track(key):
                raise StoreError(f"{self.path}: no violation track '{track_id}'")
            where.append("track_id = ?")
            args.append(key)
        if run_id is not None:
            where.append("run_id = ?")
            args.append(int(run_id))
        cols = ("id, run_id, track_id, frame_ts, camera, subject, width_px, height_px, crop_x0_px, crop_y0_px, "
                "scale, marker_x_px, marker_y_px, conductor_x_px, conductor_y_px, clearance_m, is_first, is_minimum, "
                "length(jpeg) AS jpeg_bytes" + (", jpeg" if jpeg else ""))
        sql = f"SELECT {cols} FROM evidence" + (" WHERE " + " AND ".join(where) if where else "")
        out = []
        for r in self._db.execute(sql + " ORDER BY run_id, track_id, frame_ts, camera", args).fetchall():
            d = dict(r)
            for k in ("marker_x_px", "marker_y_px", "conductor_x_px", "conductor_y_px", "clearance_m"):
                d[k] = math.nan if d[k] is None else float(d[k])
            d["first"], d["minimum"] = bool(d.pop("is_first")), bool(d.pop("is_minimum"))
            d["kept"] = ",".join(k for k in ("first", "minimum") if d[k])
            d["tracker_id"] = tracker_id(d["run_id"], d["track_id"])
            if jpeg:
                d["jpeg"] = bytes(d["jpeg"])
            out.append(d)
        return out

    def evidence_jpeg(self, evidence_id) -> bytes:
        """The JPEG bytes of one kept photo (``evidence()``'s id)."""
        row = (self._db.execute("SELECT jpeg FROM evidence WHERE id = ?", (int(evidence_id),)).fetchone()
               if _is_int64(evidence_id) else None)
        if row is None:
            raise StoreError(f"{self.path}: no evidence photo {evidence_id}")
        return bytes(row[0])

    def surface_points(self, run_id: int | None = None) -> dict[str, np.ndarray]:
        """The kept surface: run_id (K,), frame_ts (K,), points_world (K, 3), ground_class (K,) object."""
        where, args = ("WHERE run_id = ?", (int(run_id),)) if run_id is not None else ("", ())
        rows = self._db.execute(f"SELECT run_id, frame_ts, x, y, z, ground_class FROM surface_points {where} "
                                "ORDER BY run_id, frame_ts, ix, iy, iz", args).fetchall()
        return {"run_id": np.array([r[0] for r in rows], dtype=np.int64),
                "frame_ts": np.array([r[1] for r in rows], dtype=np.int64),
                "points_world": np.array([(r[2], r[3], r[4]) for r in rows], dtype=np.float64).reshape(-1, 3),
                "ground_class": np.array([r[5] for r in rows], dtype=object)}

    def last_state(self, run_id: int) -> tuple[int, bytes] | None:
        """(frame_ts, state) of the run's newest frame set with a judging
        state (written by ``write_frame(..., state=...)``), None when none."""
        row = self._db.execute("SELECT frame_ts, state FROM run_state WHERE run_id = ? "
                               "ORDER BY frame_ts DESC LIMIT 1", (int(run_id),)).fetchone()
        return None if row is None else (int(row["frame_ts"]), bytes(row["state"]))

    def _insert_measurements(self, db, frame_id: int, jset: int, cols: dict, frame: LocalFrame):
        pts = cols["points_world"]
        geo = frame.to_wgs84(pts)
        rows = []
        for i in range(len(pts)):
            rows.append((frame_id, i, *_reals(pts[i]), *_reals(geo[i]),
                         cols["conductor_id"][i], cols["span_id"][i], _real(cols["chainage_m"][i]),
                         _real(cols["ground_alt_m"][i]), cols["ground_class"][i],
                         _real(cols["clearance_m"][i]), _real(cols["observed_depth_m"][i])))
        db.executemany(
            "INSERT INTO measurements (frame_id, idx, x, y, z, lon, lat, h, conductor_id, span_id, "
            "chainage_m, ground_alt_m, ground_class, clearance_m, observed_depth_m) "
            "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)", rows)
        ids = [r[0] for r in db.execute("SELECT id FROM measurements WHERE frame_id = ? ORDER BY idx",
                                        (frame_id,))]
        db.executemany(
            "INSERT INTO judgements (judgement_set, measurement_id, threshold_m, margin_m, status, "
            "design_clearance_m, design_status) VALUES (?, ?, ?, ?, ?, ?, ?)",
            [(jset, mid, _real(cols["threshold_m"][i]), _real(cols["margin_m"][i]), cols["status"][i],
              _real(cols["design_clearance_m"][i]), cols["design_status"][i])
             for i, mid in enumerate(ids)])

    def _upsert_tracks(self, db, jset: int, run_id: int, tracks: Iterable[Track], frame: LocalFrame):
        rows = []
        for t in tracks:
            if t.status not in TRACK_STATUSES:
                raise StoreError(f"track {t.id}: status '{t.status}' is not one of {TRACK_STATUSES}")
            p = check_shape(t.point_world, [3], f"track {t.id} point_world")
            g = frame.to_wgs84(p[None, :])[0]
            cls, condition = split_condition(t.ground_class)
            rows.append((jset, run_id, track_key(run_id, t.id), _str(t.span_id), cls,
                         _real(t.threshold_m), _real(t.min_clearance_m), _real(t.chainage_m),
                         *_reals(p), *_reals(g), _real(t.chainage_lo_m), _real(t.chainage_hi_m),
                         int(t.first_ts), int(t.last_ts), int(t.frames), t.status,
                         json.dumps([int(x) for x in t.frame_ts_seen]),
                         _evidence_json(getattr(t, "evidence", None), t.id), condition,
                         _str(getattr(t, "grade", None)), _real(getattr(t, "years_to_violation", math.nan)),
                         _real(getattr(t, "growth_m_per_year", math.nan)), _str(getattr(t, "growth_source", None))))
        db.executemany(
            "INSERT INTO tracks (judgement_set, run_id, track_id, span_id, ground_class, threshold_m, "
            "min_clearance_m, chainage_m, x, y, z, lon, lat, h, chainage_lo_m, chainage_hi_m, "
            "first_ts, last_ts, frames, status, frame_ts_seen, evidence_json, condition, grade, "
            "years_to_violation, growth_m_per_year, growth_source) "
            "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?) "
            "ON CONFLICT (judgement_set, run_id, track_id) DO UPDATE SET "
            "span_id = excluded.span_id, ground_class = excluded.ground_class, "
            "threshold_m = excluded.threshold_m, min_clearance_m = excluded.min_clearance_m, "
            "chainage_m = excluded.chainage_m, x = excluded.x, y = excluded.y, z = excluded.z, "
            "lon = excluded.lon, lat = excluded.lat, h = excluded.h, "
            "chainage_lo_m = excluded.chainage_lo_m, chainage_hi_m = excluded.chainage_hi_m, "
            "first_ts = excluded.first_ts, last_ts = excluded.last_ts, frames = excluded.frames, "
            "status = excluded.status, frame_ts_seen = excluded.frame_ts_seen, "
            "evidence_json = excluded.evidence_json, condition = excluded.condition, "
            "grade = excluded.grade, years_to_violation = excluded.years_to_violation, "
            "growth_m_per_year = excluded.growth_m_per_year, growth_source = excluded.growth_source", rows)

    def _upsert_fall_in(self, db, jset: int, run_id: int, findings, frame: LocalFrame):
        rows = []
        for f in findings:
            p = check_shape(f.point_world, [3], f"fall-in {f.id} point_world")
            g = frame.to_wgs84(p[None, :])[0]
            rows.append((jset, run_id, track_key(run_id, f.id), _str(f.span_id), _real(f.chainage_m),
                         _str(f.conductor_id), *_reals(p), *_reals(g), float(f.tree_height_m),
                         float(f.horizontal_distance_m), float(f.margin_m), float(f.excess_m),
                         int(f.first_ts), int(f.last_ts), int(f.frames)))
        db.executemany(
            "INSERT OR REPLACE INTO fall_in (judgement_set, run_id, finding_id, span_id, chainage_m, "
            "conductor_id, x, y, z, lon, lat, h, tree_height_m, horizontal_distance_m, margin_m, excess_m, "
            "first_ts, last_ts, frames) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)", rows)

    def set_run_analysis(self, run_id: int, *, design: dict, grading_source: str | None = None) -> None:
        """What the run's analysis was made of: the design model
        (analysis.design.DesignModel.describe: survey temperature, how it
        was found, or why design clearances are null) and the grading."""
        try:
            text = json.dumps(design, sort_keys=True, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise StoreError(f"run analysis is not JSON-serialisable: {exc}") from None
        with self._write() as db:
            self._run(db, run_id)
            db.execute("INSERT OR REPLACE INTO run_analysis (run_id, design_json, grading_source) "
                       "VALUES (?, ?, ?)", (int(run_id), text, grading_source))

    def keep_corridor(self, name: str, content: bytes) -> str:
        """Keep a corridor model file whole (``name``: its file name, whose
        suffix tells YAML from GeoJSON); returns its sha256. Idempotent."""
        data = bytes(content)
        sha = hashlib.sha256(data).hexdigest()
        with self._write() as db:
            db.execute("INSERT OR IGNORE INTO corridor_copies (sha256, name, content, stored_at) "
                       "VALUES (?, ?, ?, ?)", (sha, str(name), data, _utc_now()))
        return sha

    def corridor_copy(self, sha256: str) -> tuple[str, bytes] | None:
        """(file name, bytes) of the kept corridor model with this sha256, or None."""
        row = self._db.execute("SELECT name, content FROM corridor_copies WHERE sha256 = ?",
                               (str(sha256),)).fetchone()
        return None if row is None else (row["name"], bytes(row["content"]))

    def run_analysis(self) -> list[dict]:
        """Per run with an analysis record: run_id, design (dict), grading_source."""
        rows = self._db.execute("SELECT run_id, design_json, grading_source FROM run_analysis "
                                "ORDER BY run_id").fetchall()
        return [{"run_id": r["run_id"], "design": json.loads(r["design_json"]),
                 "grading_source": r["grading_source"]} for r in rows]

    def fall_in(self, judgement_set: int | None = None, run_id: int | None = None) -> list[dict]:
        """Fall-in findings of one set (default: the latest): id, tracker_id,
        run_id, span_id, chainage_m, conductor_id, point_world (3,), lon, lat,
        h (tree top), tree_height_m, horizontal_distance_m, margin_m, excess_m,
        first_ts, last_ts, frames, judgement_set, rules_id."""
        return self._findings("fall_in", judgement_set, run_id)

    def _findings(self, table: str, judgement_set: int | None, run_id: int | None) -> list[dict]:
        """Rows of a finding table (fall_in, wind_swing) of one set (default:
        the latest; with only ``run_id``, that run's live set), as dicts with
        id, tracker_id and point_world (3,)."""
        if judgement_set is None and run_id is not None:      # a run's own live findings
            row = self._db.execute("SELECT live_judgement_set FROM runs WHERE id = ?", (int(run_id),)).fetchone()
            jset = None if row is None else int(row[0])
        else:
            jset = self._resolve_set(judgement_set)
        if jset is None:
            return []
        where, args = ["f.judgement_set = ?"], [jset]
        if run_id is not None:
            where.append("f.run_id = ?")
            args.append(int(run_id))
        rows = self._db.execute(
            f"SELECT f.*, s.rules_id AS rules_id FROM {table} f JOIN judgement_sets s ON s.id = f.judgement_set "
            f"WHERE {' AND '.join(where)} ORDER BY f.run_id, f.span_id, f.chainage_m, f.finding_id",
            args).fetchall()
        out = []
        for r in rows:
            d = _floats(dict(r))
            d["id"] = d.pop("finding_id")
            d["tracker_id"] = tracker_id(d["run_id"], d["id"])
            d["point_world"] = np.array([d.pop("x"), d.pop("y"), d.pop("z")], dtype=np.float64)
            out.append(d)
        return out

    def write_fall_in(self, judgement_set: int, run_id: int, findings) -> None:
        """Upsert fall-in findings into a judgement set (for a re-judge)."""
        self._write_findings(self._upsert_fall_in, judgement_set, run_id, findings)

    def _upsert_wind_swing(self, db, jset: int, run_id: int, findings, frame: LocalFrame):
        rows = []
        for f in findings:
            p = check_shape(f.point_world, [3], f"wind-swing {f.id} point_world")
            g = frame.to_wgs84(p[None, :])[0]
            rows.append((jset, run_id, track_key(run_id, f.id), _str(f.span_id), int(f.side), _real(f.chainage_m),
                         _str(f.conductor_id), str(f.ground_class), *_reals(p), *_reals(g),
                         float(f.horizontal_clearance_m), float(f.clearance_3d_m), float(f.required_m),
                         float(f.margin_m), float(f.deficit_m), float(f.blowout_deg), float(f.design_wind_ms),
                         str(f.status), _str(f.grade), int(f.first_ts), int(f.last_ts), int(f.frames)))
        db.executemany(
            "INSERT OR REPLACE INTO wind_swing (judgement_set, run_id, finding_id, span_id, side, chainage_m, "
            "conductor_id, ground_class, x, y, z, lon, lat, h, horizontal_clearance_m, clearance_3d_m, "
            "required_m, margin_m, deficit_m, blowout_deg, design_wind_ms, status, grade, first_ts, last_ts, "
            "frames) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)", rows)

    def _upsert_wind_observed(self, db, run_id: int, ts: int, bins) -> None:
        db.executemany(
            "INSERT INTO wind_swing_observed (run_id, span_id, side, bin, frame_ts, reach_m, need_m) "
            "VALUES (?, ?, ?, ?, ?, ?, ?) ON CONFLICT (run_id, span_id, side, bin) DO UPDATE SET "
            "frame_ts = excluded.frame_ts, reach_m = excluded.reach_m, need_m = excluded.need_m "
            "WHERE excluded.reach_m > wind_swing_observed.reach_m",
            [(int(run_id), str(sp), int(side), int(b), int(ts), float(reach), float(need))
             for sp, side, b, reach, need in bins])

    def wind_swing(self, judgement_set: int | None = None, run_id: int | None = None) -> list[dict]:
        """Wind-swing findings of one set (default: the latest; with only
        ``run_id``, that run's live set): id, tracker_id, run_id, span_id,
        side, chainage_m, conductor_id, ground_class, point_world (3,) and
        lon, lat, h (the swung conductor point), horizontal_clearance_m,
        clearance_3d_m, required_m, margin_m, deficit_m, blowout_deg,
        design_wind_ms, status, grade, first_ts, last_ts, frames,
        judgement_set, rules_id."""
        return self._findings("wind_swing", judgement_set, run_id)

    def write_wind_swing(self, judgement_set: int, run_id: int, findings) -> None:
        """Upsert wind-swing findings into a judgement set (for a re-judge)."""
        self._write_findings(self._upsert_wind_swing, judgement_set, run_id, findings)

    def _write_findings(self, upsert, judgement_set: int, run_id: int, findings) -> None:
        self.judgement_set_rules(judgement_set)
        with self._write() as db:
            upsert(db, judgement_set, run_id, findings, self._local_frame(self._run(db, run_id)))

    def wind_swing_observed(self, run_id: int | None = None) -> dict:
        """Edge conductor whose side band was seen: metres (1 m bins) seen out
        to the swung conductor plus the table's distance and margin
        (``observed_m``), metres with any band at all (``swung_m``), per run
        and in all."""
        where, args = ("WHERE run_id = ?", (int(run_id),)) if run_id is not None else ("", ())
        rows = self._db.execute(
            "SELECT run_id, count(*) AS n, sum(reach_m >= need_m) AS seen FROM wind_swing_observed "
            f"{where} GROUP BY run_id ORDER BY run_id", args).fetchall()
        per_run = {int(r["run_id"]): {"observed_m": float(r["seen"] or 0), "swung_m": float(r["n"])} for r in rows}
        return {"observed_m": sum(v["observed_m"] for v in per_run.values()),
                "swung_m": sum(v["swung_m"] for v in per_run.values()), "per_run": per_run}

    def frames(self, run_id: int) -> list[dict]:
        """Frames of a run by frame_ts: frame_ts, n_points, degraded_reason, written_at."""
        rows = self._db.execute("SELECT frame_ts, n_points, degraded_reason, written_at FROM frames "
                                "WHERE run_id = ? ORDER BY frame_ts", (run_id,)).fetchall()
        return [dict(r) for r in rows]

    # judgement sets ----------------------------------------------------------

    def judgement_sets(self) -> list[dict]:
        """Every judgement set: id, rules_id, source ('live' | 'rejudge'), created_at, note,
        measurements (count)."""
        rows = self._db.execute(
            "SELECT s.id, s.rules_id, s.source, s.created_at, s.note, "
            "(SELECT count(*) FROM judgements j WHERE j.judgement_set = s.id) AS measurements "
            "FROM judgement_sets s ORDER BY s.id").fetchall()
        return [dict(r) for r in rows]

    def latest_judgement_set(self) -> int | None:
        """Id of the newest judgement set, None for a store with no run yet."""
        return self._db.execute("SELECT max(id) FROM judgement_sets").fetchone()[0]

    def judgement_set_rules(self, judgement_set: int) -> str:
        if not _is_int64(judgement_set):
            raise StoreError(f"{self.path}: no judgement set {judgement_set}")
        row = self._db.execute("SELECT rules_id FROM judgement_sets WHERE id = ?",
                               (int(judgement_set),)).fetchone()
        if row is None:
            raise StoreError(f"{self.path}: no judgement set {judgement_set}")
        return row["rules_id"]

    def _resolve_set(self, judgement_set: int | None) -> int | None:
        if judgement_set is None:
            return self.latest_judgement_set()
        self.judgement_set_rules(judgement_set)  # raises for an unknown id
        return int(judgement_set)

    def new_judgement_set(self, rules_id: str, *, note: str | None = None) -> int:
        """Add an (empty) judgement set for a re-judge; returns its id."""
        with self._write() as db:
            cur = db.execute("INSERT INTO judgement_sets (rules_id, source, created_at, note) "
                             "VALUES (?, 'rejudge', ?, ?)", (rules_id, _utc_now(), note))
            return int(cur.lastrowid)

    def write_judgements(self, judgement_set: int, measurement_ids, threshold_m, margin_m,
                         status, design_clearance_m=None, design_status=None) -> None:
        """Judge stored measurements in a (re-judge) set, in one transaction.

        measurement_ids: (M,) int; threshold_m, margin_m, design_clearance_m:
        (M,) float64 m, NaN where none; status: (M,) str of STATUSES.
        """
        ids = check_shape(measurement_ids, ["M"], "measurement_ids", dtype=np.int64)
        thr = check_shape(threshold_m, [len(ids)], "threshold_m")
        mar = check_shape(margin_m, [len(ids)], "margin_m")
        des = (np.full(len(ids), np.nan) if design_clearance_m is None
               else check_shape(design_clearance_m, [len(ids)], "design_clearance_m"))
        st = check_shape(status, [len(ids)], "status", dtype=None)
        _check_statuses(st)
        dst = ([None] * len(ids) if design_status is None
               else [_str(v) for v in check_shape(design_status, [len(ids)], "design_status", dtype=None)])
        _check_statuses([v for v in dst if v is not None])
        self.judgement_set_rules(judgement_set)
        with self._write() as db:
            db.executemany(
                "INSERT OR REPLACE INTO judgements (judgement_set, measurement_id, threshold_m, "
                "margin_m, status, design_clearance_m, design_status) VALUES (?, ?, ?, ?, ?, ?, ?)",
                [(judgement_set, int(ids[i]), _real(thr[i]), _real(mar[i]), str(st[i]), _real(des[i]), dst[i])
                 for i in range(len(ids))])

    def write_tracks(self, judgement_set: int, run_id: int, tracks: Sequence[Track]) -> None:
        """Upsert tracks into a judgement set (for a re-judge)."""
        self.judgement_set_rules(judgement_set)
        with self._write() as db:
            self._upsert_tracks(db, judgement_set, run_id, tracks, self._local_frame(self._run(db, run_id)))

    # reads -----------------------------------------------------------------

    def measurements(self, judgement_set: int | None = None, status=None, span=None,
                     ground_class=None, measurement_id=None, frame_ts=None) -> list[dict]:
        """Measurements with their judgement in one set (default: the latest).

        status, span, ground_class, measurement_id, frame_ts: a value or a
        sequence of values to keep.
        Each dict: measurement_id, run_id, frame_ts, idx, x, y, z (world, m),
        lon, lat (deg), h (ellipsoidal, m), conductor_id, span_id, chainage_m,
        ground_alt_m, ground_class, clearance_m, observed_depth_m,
        judgement_set, threshold_m, margin_m, status, design_clearance_m,
        rules_id, review, review_note. Missing floats are NaN.
        """
        jset = self._resolve_set(judgement_set)
        if jset is None:
            return []
        where, args = ["j.judgement_set = ?"], [jset]
        for col, value in (("j.status", status), ("m.span_id", span), ("m.ground_class", ground_class),
                           ("m.id", _ints(measurement_id)), ("f.frame_ts", _ints(frame_ts))):
            _filter(where, args, col, value)
        rows = self._db.execute(
            f"SELECT {_MEASUREMENT_COLS} FROM measurements m "
            "JOIN frames f ON f.id = m.frame_id "
            "JOIN judgements j ON j.measurement_id = m.id "
            "JOIN judgement_sets s ON s.id = j.judgement_set "
            f"WHERE {' AND '.join(where)} ORDER BY f.run_id, f.frame_ts, m.idx", args).fetchall()
        reviews = self._reviews("measurement")
        return [_with_review(_floats(dict(r)), reviews.get(str(r["measurement_id"]))) for r in rows]

    def tracks(self, judgement_set: int | None = None, status=None, condition=("survey", "design")) -> list[dict]:
        """Tracks of one judgement set (default: the latest), by run and first_ts.

        Each dict has the records.Track fields (id, span_id, ground_class,
        threshold_m, min_clearance_m, chainage_m, point_world (3,) float64
        world m, chainage_lo_m, chainage_hi_m, first_ts, last_ts, frames,
        status, frame_ts_seen, evidence: dict or None, see records.Track)
        plus run_id, lon, lat, h, judgement_set,
        rules_id, review, review_note, condition, grade, years_to_violation,
        growth_m_per_year, growth_source ("measured" | "rule"). Missing floats are NaN.

        condition: the violation tracks (survey and design) by default;
        ``"forecast"`` gives the growth forecast's trees due soon (not
        violations), None every track.
        """
        jset = self._resolve_set(judgement_set)
        if jset is None:
            return []
        where, args = ["t.judgement_set = ?"], [jset]
        _filter(where, args, "t.status", status)
        _filter(where, args, "t.condition", condition)
        rows = self._db.execute(
            "SELECT t.*, s.rules_id AS rules_id FROM tracks t "
            "JOIN judgement_sets s ON s.id = t.judgement_set "
            f"WHERE {' AND '.join(where)} ORDER BY t.run_id, t.first_ts, t.track_id", args).fetchall()
        reviews = self._reviews("violation")
        out = []
        for r in rows:
            d = _floats(dict(r))
            d["id"] = d.pop("track_id")
            d["tracker_id"] = tracker_id(d["run_id"], d["id"])
            d["point_world"] = np.array([d.pop("x"), d.pop("y"), d.pop("z")], dtype=np.float64)
            d["frame_ts_seen"] = json.loads(d["frame_ts_seen"])
            d["condition"] = d.get("condition") or SURVEY
            ev = d.pop("evidence_json", None)
            d["evidence"] = None if ev is None else json.loads(ev)
            out.append(_with_review(d, reviews.get(d["id"])))
        return out

    def load_tracks(self, run_id: int, judgement_set: int | None = None,
                    condition=("survey", "design")) -> list[Track]:
        """A run's tracks as records.Track (to resume a tracker after a
        restart), with the tracker's own ids (the store's without ``R<run_id>:``)."""
        names = {f.name for f in dataclasses.fields(Track)}
        # the tracker keeps the condition on the class (records.with_condition)
        return [Track(**{**{k: v for k, v in d.items() if k in names}, "id": d["tracker_id"],
                         "ground_class": with_condition(d["ground_class"], d["condition"])})
                for d in self.tracks(judgement_set, condition=condition) if d["run_id"] == run_id]

    # reviews ---------------------------------------------------------------

    def set_review(self, kind: str, target_id, review: str, note: str | None = None) -> None:
        """Record a review of a measurement (id = measurement_id) or a
        violation track (id = track id). The latest review of a target wins.

        A track review follows the track id into every judgement set (and
        every run using that id). A measurement id is its row id: a frame
        rewritten with write_frame gets new ids, so review after the flight.
        """
        if kind not in REVIEW_KINDS:
            raise StoreError(f"review kind '{kind}' is not one of {REVIEW_KINDS}")
        if review not in REVIEWS:
            raise StoreError(f"review '{review}' is not one of {REVIEWS}")
        if kind == "measurement":
            try:
                key, sql = int(target_id), "SELECT 1 FROM measurements WHERE id = ?"
            except (TypeError, ValueError):
                raise StoreError(f"measurement id must be an integer, got '{target_id}'") from None
        else:
            key, sql = self.track_key_of(target_id), "SELECT 1 FROM tracks WHERE track_id = ? LIMIT 1"
        if self._db.execute(sql, (key,)).fetchone() is None:
            raise StoreError(f"{self.path}: no {kind} '{target_id}' to review")
        with self._write() as db:
            db.execute("INSERT INTO reviews (target_kind, target_id, review, note, reviewed_at) "
                       "VALUES (?, ?, ?, ?, ?)", (kind, str(key), review, note, _utc_now()))

    def review_history(self, kind: str | None = None, target_id=None) -> list[dict]:
        """Every review recorded (oldest first): id, target_kind, target_id (str),
        review, note, reviewed_at; optionally of one kind and target."""
        where, args = [], []
        if kind is not None:
            where.append("target_kind = ?")
            args.append(kind)
        if target_id is not None:
            where.append("target_id = ?")
            args.append(self.track_key_of(target_id) if kind == "violation" else str(target_id))
        sql = "SELECT id, target_kind, target_id, review, note, reviewed_at FROM reviews"
        if where:
            sql += " WHERE " + " AND ".join(where)
        return [dict(r) for r in self._db.execute(sql + " ORDER BY id", args).fetchall()]

    def judgement_history(self, measurement_id: int) -> list[dict]:
        """How one measurement was judged in every set (by set id): judgement_set,
        rules_id, source, created_at, threshold_m, margin_m, status, design_clearance_m."""
        rows = self._db.execute(
            "SELECT j.judgement_set, s.rules_id, s.source, s.created_at, j.threshold_m, "
            "j.margin_m, j.status, j.design_clearance_m FROM judgements j "
            "JOIN judgement_sets s ON s.id = j.judgement_set WHERE j.measurement_id = ? "
            "ORDER BY j.judgement_set", (int(measurement_id),)).fetchall()
        return [_floats(dict(r)) for r in rows]

    def has_measurement(self, measurement_id) -> bool:
        try:
            key = int(measurement_id)
        except (TypeError, ValueError):
            return False
        if not _is_int64(key):
            return False
        return self._db.execute("SELECT 1 FROM measurements WHERE id = ?", (key,)).fetchone() is not None

    def has_track(self, track_id) -> bool:
        return self._db.execute("SELECT 1 FROM tracks WHERE track_id = ? LIMIT 1",
                                (self.track_key_of(track_id),)).fetchone() is not None

    def track_key_of(self, track_id) -> str:
        """The store id of a track named by its store id (``R2:T1-T2:tree:1``)
        or, when one run only has it, by its tracker id (``T1-T2:tree:1``);
        StoreError when several runs have that tracker id."""
        key = str(track_id)
        if self._db.execute("SELECT 1 FROM tracks WHERE track_id = ? LIMIT 1", (key,)).fetchone():
            return key
        found = [r[0] for r in self._db.execute(
            "SELECT DISTINCT track_id FROM tracks WHERE track_id = 'R' || run_id || ':' || ? "
            "ORDER BY run_id", (key,))]
        if len(found) > 1:
            raise StoreError(f"{self.path}: track '{key}' is in several runs; name one of "
                             + ", ".join(found))
        return found[0] if found else key

    def target_kind(self, target_id, kind: str | None = None) -> str:
        """Which review kind an id names: "violation" (a track id) or
        "measurement" (a measurement id); StoreError when it names none, or
        both (then pass ``kind``)."""
        if kind is not None:
            if kind not in REVIEW_KINDS:
                raise StoreError(f"kind '{kind}' is not one of {REVIEW_KINDS}")
            found = self.has_track(target_id) if kind == "violation" else self.has_measurement(target_id)
            if not found:
                raise StoreError(f"{self.path}: no {kind} '{target_id}'")
            return kind
        track, meas = self.has_track(target_id), self.has_measurement(target_id)
        if track and meas:
            raise StoreError(f"{self.path}: '{target_id}' is both a track id and a measurement id; "
                             "say which (kind violation or measurement)")
        if not (track or meas):
            raise StoreError(f"{self.path}: no violation track or measurement '{target_id}'")
        return "violation" if track else "measurement"

    def _reviews(self, kind: str) -> dict[str, tuple[str, str | None]]:
        rows = self._db.execute("SELECT target_id, review, note FROM reviews WHERE target_kind = ? "
                                "ORDER BY id", (kind,)).fetchall()
        return {r["target_id"]: (r["review"], r["note"]) for r in rows}  # later rows win

    def status_counts(self, judgement_set: int | None = None) -> tuple[dict, dict]:
        """(measurements per status, tracks per status) of a set (default latest);
        every status is a key."""
        jset = self._resolve_set(judgement_set)
        per_status = dict.fromkeys(STATUSES, 0)
        per_track = dict.fromkeys(TRACK_STATUSES, 0)
        if jset is not None:
            for r in self._db.execute("SELECT status, count(*) AS n FROM judgements "
                                      "WHERE judgement_set = ? GROUP BY status", (jset,)):
                per_status[r["status"]] = r["n"]
            for r in self._db.execute("SELECT status, count(*) AS n FROM tracks WHERE judgement_set = ? "
                                      "AND condition != 'forecast' GROUP BY status", (jset,)):
                per_track[r["status"]] = r["n"]
        return per_status, per_track

    # summary -----------------------------------------------------------------

    def summary(self) -> dict:
        """Counts for the store: schema_version, runs, frames, degraded_frames,
        judgement_set (latest), rules_id, measurements per status, tracks per status."""
        db = self._db
        jset = self.latest_judgement_set()
        per_status, per_track = self.status_counts(jset)
        return {
            "path": str(self.path),
            "schema_version": self.schema_version,
            "runs": db.execute("SELECT count(*) FROM runs").fetchone()[0],
            "frames": db.execute("SELECT count(*) FROM frames").fetchone()[0],
            "degraded_frames": db.execute(
                "SELECT count(*) FROM frames WHERE degraded_reason IS NOT NULL").fetchone()[0],
            "judgement_set": jset,
            "rules_id": None if jset is None else self.judgement_set_rules(jset),
            "measurements": per_status,
            "tracks": per_track,
            **self.analysis_summary(jset),
        }

    def analysis_summary(self, judgement_set: int | None = None) -> dict:
        """Issue 23's counts of a set (default latest): tracks per grade and
        per condition, fall-in findings, wind-swing findings (per status)
        and the metres of edge conductor whose swing band was seen out to
        the distance plus margin (of how many swung), measurements with a
        design clearance, and per run the design model (or why it is null)."""
        jset = self._resolve_set(judgement_set)
        grades: dict = {}
        conditions = dict.fromkeys(("survey", "design", "forecast"), 0)
        fall_in = with_design = 0
        wind: dict = {}
        if jset is not None:
            for r in self._db.execute("SELECT grade, count(*) AS n FROM tracks WHERE judgement_set = ? "
                                      "AND grade IS NOT NULL GROUP BY grade", (jset,)):
                grades[r["grade"]] = r["n"]
            for r in self._db.execute("SELECT condition, count(*) AS n FROM tracks WHERE judgement_set = ? "
                                      "GROUP BY condition", (jset,)):
                conditions[r["condition"] or SURVEY] = r["n"]
            fall_in = self._db.execute("SELECT count(*) FROM fall_in WHERE judgement_set = ?",
                                       (jset,)).fetchone()[0]
            for r in self._db.execute("SELECT status, count(*) AS n FROM wind_swing WHERE judgement_set = ? "
                                      "GROUP BY status", (jset,)):
                wind[r["status"]] = r["n"]
            with_design = self._db.execute("SELECT count(*) FROM judgements WHERE judgement_set = ? AND "
                                           "design_clearance_m IS NOT NULL", (jset,)).fetchone()[0]
        seen = self.wind_swing_observed()
        return {"grades": grades, "tracks_by_condition": conditions, "fall_in": fall_in,
                "wind_swing": sum(wind.values()), "wind_swing_by_status": wind,
                "wind_swing_observed_m": seen["observed_m"], "wind_swing_swung_m": seen["swung_m"],
                "design_measurements": with_design, "design": self.run_analysis()}


def _guarded(fn):
    """sqlite and decoding errors escaping a store method (a damaged page,
    a locked or vanished file) become one StoreError naming the file."""
    @functools.wraps(fn)
    def wrapper(self, *args, **kwargs):
        try:
            return fn(self, *args, **kwargs)
        except sqlite3.Error as exc:
            raise StoreError(f"{self.path}: {_what_failed(exc)} ({exc})") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise StoreError(f"{self.path}: findings store is damaged ({exc})") from None
        except OverflowError as exc:
            # e.g. an id beyond SQLite's 64-bit INTEGER: it names nothing stored
            raise StoreError(f"{self.path}: a number is out of range ({exc})") from None
    return wrapper


def _what_failed(exc: sqlite3.Error) -> str:
    text = str(exc)
    if "malformed" in text or "not a database" in text or not isinstance(exc, sqlite3.OperationalError):
        return "findings store is damaged"
    return "cannot read findings store"


for _name, _member in list(vars(FindingsStore).items()):
    if _name.startswith("_") or _name == "close":
        continue
    if isinstance(_member, property):
        setattr(FindingsStore, _name, property(_guarded(_member.fget)))
    elif callable(_member):
        setattr(FindingsStore, _name, _guarded(_member))
del _name, _member


class _Transaction:
    """BEGIN IMMEDIATE ... COMMIT, rolled back on any error; sqlite errors
    become StoreError naming the file."""

    def __init__(self, conn: sqlite3.Connection, path: Path):
        self.conn, self.path = conn, path

    def __enter__(self) -> sqlite3.Connection:
        try:
            self.conn.execute("BEGIN IMMEDIATE")
        except sqlite3.Error as exc:
            raise StoreError(f"{self.path}: cannot write: {exc}") from None
        return self.conn

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            try:
                self.conn.execute("COMMIT")
                return False
            except sqlite3.Error as err:
                exc_type, exc = type(err), err
        if self.conn.in_transaction:
            self.conn.execute("ROLLBACK")
        if isinstance(exc, sqlite3.Error):
            raise StoreError(f"{self.path}: write failed: {exc}") from None
        return False


# --------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------

def track_key(run_id: int, tracker_track_id) -> str:
    """The store-wide id of a tracker's track in a run: ``R<run_id>:<id>``."""
    return f"R{int(run_id)}:{tracker_track_id}"


def tracker_id(run_id: int, key: str) -> str:
    """The tracker's own id of a stored track id (inverse of ``track_key``)."""
    prefix = f"R{int(run_id)}:"
    return key[len(prefix):] if key.startswith(prefix) else key


def _process_token(pid: int) -> str | None:
    """Boot id and start time of a process: a pid reused after a reboot or
    by a later process gives another token. None where /proc is missing."""
    try:
        with open("/proc/sys/kernel/random/boot_id", encoding="ascii") as fh:
            boot = fh.read().strip()
        with open(f"/proc/{int(pid)}/stat", encoding="ascii", errors="replace") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return f"{boot}:{fields[19]}" if len(fields) > 19 else None


def _owner_alive(pid: int, host: str | None, token: str | None, own_is_alive: bool = False) -> bool:
    """Whether the process holding a run lease still runs. Another host's
    owner cannot be checked and counts as alive; this process is never
    "another writer" (a resume inside one process is allowed)."""
    if host != socket.gethostname():
        return True
    if int(pid) == os.getpid():
        return own_is_alive
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass                     # alive, another user's
    except (OverflowError, ValueError):
        return False
    try:
        with open(f"/proc/{int(pid)}/stat", encoding="ascii", errors="replace") as fh:
            if fh.read().rsplit(")", 1)[1].split()[0] in ("Z", "X"):
                return False     # killed, not yet reaped
    except (OSError, IndexError):
        pass
    now = _process_token(pid)
    return token is None or now is None or now == token


_SCHEMAS: dict[int, dict[str, set[str]]] = {}


def _schema_at(version: int) -> dict[str, set[str]]:
    """Tables and their columns of our schema at ``version``."""
    if version not in _SCHEMAS:
        mem = sqlite3.connect(":memory:", isolation_level=None)
        migrate(mem, version)
        _SCHEMAS[version] = _tables(mem)
        mem.close()
    return _SCHEMAS[version]


def _tables(conn: sqlite3.Connection) -> dict[str, set[str]]:
    names = [r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")]
    return {n: {r[1] for r in conn.execute(f"PRAGMA table_info(\"{n}\")")} for n in names}


def _check_schema(conn: sqlite3.Connection, version: int, path: Path) -> None:
    """StoreError unless every table and column of schema ``version`` exists."""
    have = _tables(conn)
    for table, cols in _schema_at(version).items():
        missing = cols - have.get(table, set())
        if table not in have or missing:
            what = f"table {table}" if table not in have else f"column {table}.{sorted(missing)[0]}"
            raise StoreError(f"{path}: not a findings store (schema v{version} without {what})")


def _migrated_copy(conn: sqlite3.Connection) -> sqlite3.Connection:
    """An in-memory copy of a read-only store, migrated to SCHEMA_VERSION."""
    mem = sqlite3.connect(":memory:", isolation_level=None)
    conn.backup(mem)
    migrate(mem)
    mem.row_factory = sqlite3.Row
    return mem


def _judgement_columns(j: FrameJudgement) -> dict:
    """The judgement's arrays, shape-checked against its N points."""
    pts = check_shape(j.points_world, ["N", 3], "points_world")
    n = len(pts)
    cols = {"points_world": pts}
    for name in ("chainage_m", "ground_alt_m", "clearance_m", "threshold_m", "margin_m",
                 "observed_depth_m"):
        cols[name] = check_shape(getattr(j, name), [n], name)
    for name in ("conductor_id", "span_id", "ground_class", "status"):
        cols[name] = [_str(v) for v in check_shape(getattr(j, name), [n], name, dtype=None)]
    _check_statuses(cols["status"])
    dc = getattr(j, "design_clearance_m", None)
    cols["design_clearance_m"] = np.full(n, np.nan) if dc is None else check_shape(dc, [n], "design_clearance_m")
    ds = getattr(j, "design_status", None)
    cols["design_status"] = [None] * n if ds is None else [_str(v) for v in check_shape(ds, [n], "design_status",
                                                                                      dtype=None)]
    _check_statuses([v for v in cols["design_status"] if v is not None])
    return cols


def _evidence_row(p: EvidencePhoto) -> tuple:
    """An EvidencePhoto as the evidence table's columns after run, track
    and frame (track_id first), checked; StoreError naming the track."""
    where = f"evidence of track {getattr(p, 'track_id', '?')}"
    if not isinstance(p, EvidencePhoto):
        raise StoreError(f"write_frame: evidence must be EvidencePhoto, got {type(p).__name__}")
    data = bytes(p.jpeg) if isinstance(p.jpeg, (bytes, bytearray, memoryview)) else b""
    if not (data.startswith(b"\xff\xd8") and data.rstrip(b"\x00").endswith(b"\xff\xd9")):
        raise StoreError(f"{where}: not JPEG bytes")
    if len(data) > EVIDENCE_MAX_BYTES:
        raise StoreError(f"{where}: {len(data)} bytes, more than {EVIDENCE_MAX_BYTES}")
    if p.subject not in EVIDENCE_SUBJECTS:
        raise StoreError(f"{where}: subject '{p.subject}' is not one of {EVIDENCE_SUBJECTS}")
    if not (str(p.camera) and int(p.width_px) > 0 and int(p.height_px) > 0):
        raise StoreError(f"{where}: needs a camera name and a positive size")
    if not (p.first or p.minimum):
        raise StoreError(f"{where}: kept neither as first sighting nor as minimum")
    if not 0.0 < float(p.scale) <= 1.0:
        raise StoreError(f"{where}: scale {p.scale} is not in (0, 1]")

    def xy(v):
        return (None, None) if v is None else (_real(v[0]), _real(v[1]))

    return (str(p.track_id), str(p.camera), p.subject, int(p.width_px), int(p.height_px),
            int(p.crop_origin_px[0]), int(p.crop_origin_px[1]), float(p.scale), *xy(p.marker_px),
            *xy(p.conductor_px),
            _real(p.clearance_m), int(bool(p.first)), int(bool(p.minimum)), data)


def _check_statuses(statuses) -> None:
    bad = sorted({str(s) for s in statuses} - set(STATUSES))
    if bad:
        raise StoreError(f"status {bad} not one of {STATUSES}")


def _is_int64(value) -> bool:
    """Whether an id fits SQLite's INTEGER (a larger one names nothing stored)."""
    try:
        return -(2 ** 63) <= int(value) < 2 ** 63
    except (TypeError, ValueError, OverflowError):
        return False


def _str(value) -> str | None:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return None
    return str(value)


def _real(value) -> float | None:
    v = float(value)
    return None if math.isnan(v) else v


def _reals(values) -> list[float | None]:
    return [_real(v) for v in values]


def _evidence_json(evidence, track_id) -> str | None:
    """A track's partial evidence as JSON text (None for a measured track)."""
    if evidence is None:
        return None
    try:
        return json.dumps(evidence, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise StoreError(f"track {track_id}: evidence is not JSON-serialisable: {exc}") from None


def _floats(row: dict) -> dict:
    for key in _FLOAT_KEYS & row.keys():
        if row[key] is None:
            row[key] = math.nan
    return row


def _with_review(row: dict, review) -> dict:
    row["review"], row["review_note"] = review if review else (None, None)
    return row


def _ints(value):
    if value is None:
        return None
    if isinstance(value, (int, np.integer)):
        return [int(value)]
    return [int(v) for v in value]


def _filter(where: list, args: list, column: str, value) -> None:
    if value is None:
        return
    values = [value] if isinstance(value, str) else list(value)
    where.append(f"{column} IN ({', '.join('?' * len(values))})")
    args.extend(values)


__all__ = ["FindingsStore", "RunManifest", "EvidencePhoto", "MIGRATIONS", "SCHEMA_VERSION", "migrate", "track_key",
           "tracker_id", "BUSY_TIMEOUT_S",
           "REVIEWS", "REVIEW_KINDS", "LIVE_JUDGEMENT_SET"]
