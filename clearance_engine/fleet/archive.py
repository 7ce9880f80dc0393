"""A line archive: the findings of many stores (flights, surveys) in one.

The SQLite archive is itself a findings store (``store.FindingsStore`` makes
and migrates its schema), so every ``clearance audit`` command reads it. Two
tables of its own keep provenance:

    archive_sources    one row per archived run: its archive run id, the
                       source store's path and run id and key, the run's
                       identity and content hash, when it was merged
    archive_corridors  the corridor model files the runs' manifests name
                       (text, by sha256), as found when merged
    archive_reviews    which review rows came from a source (the others were
                       recorded in the archive itself and are never dropped)

Ids are remapped: a run gets the next archive run id, its frames and
measurements an offset past the archive's largest id, its tracks the
archive's ``R<run_id>:`` prefix (so track ids stay unique), its reviews the
new ids. Judgement sets are shared: every run's live set maps to archive set
1 (one live rule table per archive, as per store); a re-judge set maps to the
archive's re-judge set of the same rule table, so "the latest set" is the
newest table across the archived stores.

Columns are copied by name (the intersection of both tables' columns, from
PRAGMA table_info), so a newer schema's columns come along, and a newer
table with a run_id, frame_id or measurement_id column is copied with them
remapped. A run's identity is its run key and manifest; merging it again
adds nothing when its content (every row of it) is unchanged, and replaces
it (same archive run id) when it changed (a resumed flight).
"""
from __future__ import annotations

import datetime as _dt
import hashlib
import json
import sqlite3
from pathlib import Path

from ..errors import StoreError
from . import FleetError

RUN_TABLES = ("runs", "frames", "measurements", "judgements", "tracks", "run_state", "reviews")
SHARED_TABLES = ("judgement_sets", "corridor_copies")   # corridor_copies: by sha256, see _copy_corridor_copy
ARCHIVE_TABLES = ("archive_sources", "archive_corridors", "archive_reviews")
LEASE_COLUMNS = ("owner_pid", "owner_host", "owner_start")

ARCHIVE_DDL = """
CREATE TABLE IF NOT EXISTS archive_sources (
    archive_run_id INTEGER PRIMARY KEY REFERENCES runs(id) ON DELETE CASCADE,
    identity TEXT NOT NULL UNIQUE,
    content_sha256 TEXT NOT NULL,
    source_path TEXT NOT NULL,
    source_run_id INTEGER NOT NULL,
    source_run_key TEXT NOT NULL,
    merged_at TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS archive_corridors (
    sha256 TEXT PRIMARY KEY,
    path TEXT NOT NULL,
    text TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS archive_reviews (
    review_id INTEGER PRIMARY KEY,
    archive_run_id INTEGER NOT NULL
);
"""


def _utc_now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="milliseconds")


def is_dsn(target) -> bool:
    return str(target).startswith(("postgresql://", "postgres://"))


# --------------------------------------------------------------------------
# the source side: one run's rows, read from a findings store
# --------------------------------------------------------------------------

class SourceStore:
    """A findings store opened read-only (an older schema is migrated in
    memory by FindingsStore); ``run_rows`` gives every row of one run."""

    def __init__(self, path):
        from ..audit.store import FindingsStore

        self.path = Path(path)
        self.store = FindingsStore(path, readonly=True)
        # The store's own read-only connection (migrated copy for an old schema).
        self.db: sqlite3.Connection = self.store._db
        self.columns = {name: [r[1] for r in self.db.execute(f'PRAGMA table_info("{name}")')]
                        for (name,) in self.db.execute(
                            "SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY name")}

    def close(self):
        self.store.close()

    def runs(self) -> list[dict]:
        return [dict(r) for r in self.db.execute("SELECT * FROM runs ORDER BY id")]

    def corridor_copy(self, sha256: str) -> dict | None:
        """The corridor_copies row of this sha256 (schema >= 7), or None."""
        if "corridor_copies" not in self.columns or not sha256:
            return None
        row = self.db.execute("SELECT * FROM corridor_copies WHERE sha256 = ?", (sha256,)).fetchone()
        return None if row is None else dict(row)

    def _select(self, table: str, where: str, args) -> list[dict]:
        order = "rowid"
        return [dict(r) for r in self.db.execute(f'SELECT * FROM "{table}" WHERE {where} ORDER BY {order}', args)]

    def run_rows(self, run_id: int) -> tuple[dict[str, list[dict]], list[str]]:
        """{table: rows} of one run, and the tables that could not be tied to a run."""
        frames_of = "SELECT id FROM frames WHERE run_id = ?"
        meas_of = ("SELECT m.id FROM measurements m JOIN frames f ON f.id = m.frame_id "
                   "WHERE f.run_id = ?")
        out = {
            "runs": self._select("runs", "id = ?", (run_id,)),
            "frames": self._select("frames", "run_id = ?", (run_id,)),
            "measurements": self._select("measurements", f"frame_id IN ({frames_of})", (run_id,)),
            "judgements": self._select("judgements", f"measurement_id IN ({meas_of})", (run_id,)),
            "tracks": self._select("tracks", "run_id = ?", (run_id,)),
            "run_state": self._select("run_state", "run_id = ?", (run_id,)),
            "reviews": self._select(
                "reviews", "(target_kind = 'violation' AND substr(target_id, 1, ?) = ?) OR "
                f"(target_kind = 'measurement' AND CAST(target_id AS INTEGER) IN ({meas_of}))",
                (len(f"R{run_id}:"), f"R{run_id}:", run_id)),
        }
        skipped = []
        for table, cols in self.columns.items():
            if table in out or table in SHARED_TABLES or table in ARCHIVE_TABLES or table.startswith("sqlite_"):
                continue
            if "run_id" in cols:
                out[table] = self._select(table, "run_id = ?", (run_id,))
            elif "frame_id" in cols:
                out[table] = self._select(table, f"frame_id IN ({frames_of})", (run_id,))
            elif "measurement_id" in cols:
                out[table] = self._select(table, f"measurement_id IN ({meas_of})", (run_id,))
            else:
                skipped.append(table)
        return out, skipped

    def judgement_set(self, set_id: int) -> dict:
        row = self.db.execute("SELECT * FROM judgement_sets WHERE id = ?", (set_id,)).fetchone()
        if row is None:
            raise StoreError(f"{self.path}: judgement set {set_id} is referenced but missing")
        return dict(row)


def run_identity(run: dict) -> str:
    """A run's identity across stores: its key and its manifest (start time included)."""
    return hashlib.sha256(f"{run['run_key']}\n{run['manifest_json']}".encode()).hexdigest()


def content_hash(rows: dict[str, list[dict]], sets: dict[int, dict]) -> str:
    """sha256 of every row of a run (leases left out: they change with no finding)."""
    h = hashlib.sha256()
    for table in sorted(rows):
        h.update(f"\x00{table}\x00".encode())
        for r in rows[table]:
            if table == "runs":
                r = {k: v for k, v in r.items() if k not in LEASE_COLUMNS}
            h.update(json.dumps(r, sort_keys=True, default=_blob_text).encode())
    for sid in sorted(sets):
        s = sets[sid]
        h.update(json.dumps([sid, s["rules_id"], s["source"], s.get("note")]).encode())
    return h.hexdigest()


def _blob_text(value):
    if isinstance(value, (bytes, bytearray, memoryview)):
        return hashlib.sha256(bytes(value)).hexdigest()
    return str(value)


# --------------------------------------------------------------------------
# the target side
# --------------------------------------------------------------------------

class SqliteArchive:
    """The SQLite archive: a findings store plus the archive tables."""

    placeholder = "?"

    def __init__(self, path):
        from ..audit.store import FindingsStore

        self.path = Path(path)
        FindingsStore(self.path).close()      # makes or migrates the findings schema
        self.conn = sqlite3.connect(str(self.path), isolation_level=None, timeout=60.0)
        self.conn.row_factory = sqlite3.Row
        self.conn.execute("PRAGMA foreign_keys = ON")
        self.conn.executescript(ARCHIVE_DDL)
        self.columns = {name: [r[1] for r in self.conn.execute(f'PRAGMA table_info("{name}")')]
                        for (name,) in self.conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}

    def describe(self) -> str:
        return str(self.path)

    def same_file(self, path) -> bool:
        try:
            return Path(path).resolve() == self.path.resolve()
        except OSError:
            return False

    def begin(self):
        self.conn.execute("BEGIN IMMEDIATE")

    def commit(self):
        self.conn.execute("COMMIT")

    def rollback(self):
        if self.conn.in_transaction:
            self.conn.execute("ROLLBACK")

    def query(self, sql: str, args=()) -> list[dict]:
        return [dict(r) for r in self.conn.execute(sql, args)]

    def execute(self, sql: str, args=()) -> None:
        self.conn.execute(sql, args)

    def insert(self, table: str, cols: list[str], rows: list[tuple]) -> None:
        if rows:
            names = ", ".join(f'"{c}"' for c in cols)
            self.conn.executemany(f'INSERT INTO "{table}" ({names}) VALUES ({", ".join("?" * len(cols))})',
                                  rows)

    def insert_one(self, table: str, row: dict) -> int:
        names = ", ".join(f'"{c}"' for c in row)
        cur = self.conn.execute(f'INSERT INTO "{table}" ({names}) VALUES ({", ".join("?" * len(row))})',
                                tuple(row.values()))
        return int(cur.lastrowid)

    def after_run(self, run_id: int) -> None:
        """Hook for derived columns (PostGIS geometries)."""

    def close(self):
        self.conn.close()


def open_archive(target):
    if is_dsn(target):
        from .postgis import PostgisArchive

        return PostgisArchive(str(target))
    return SqliteArchive(target)


# --------------------------------------------------------------------------
# merge
# --------------------------------------------------------------------------

def merge(stores, into) -> dict:
    """Merge every run of every store into the archive ``into`` (a SQLite
    path or a postgresql:// DSN). Returns {archive, stores: [{path, runs:
    [{source_run_id, run_key, archive_run_id, action}], skipped_tables}]},
    action one of added, unchanged, replaced."""
    paths = [Path(s) for s in stores]
    for p in paths:
        if not p.is_file():
            raise StoreError(f"findings store not found: {p}")
    archive = open_archive(into)
    report = {"archive": archive.describe(), "stores": []}
    try:
        for p in paths:
            if archive.same_file(p):
                raise FleetError(f"{p}: is the archive itself; merge other stores into it")
            src = SourceStore(p)
            try:
                entry = {"path": str(p.resolve()), "runs": [], "skipped_tables": []}
                for run in src.runs():
                    entry["runs"].append(_merge_run(archive, src, run, entry))
                report["stores"].append(entry)
            finally:
                src.close()
    finally:
        archive.close()
    return report


def _merge_run(archive, src: SourceStore, run: dict, entry: dict) -> dict:
    rows, skipped = src.run_rows(int(run["id"]))
    for t in skipped:
        if t not in entry["skipped_tables"]:
            entry["skipped_tables"].append(t)
    used_sets = sorted({int(r["judgement_set"]) for t in rows for r in rows[t]
                        if r.get("judgement_set") is not None} | {int(run["live_judgement_set"])})
    sets = {sid: src.judgement_set(sid) for sid in used_sets}
    identity = run_identity(run)
    digest = content_hash(rows, sets)
    out = {"source_run_id": int(run["id"]), "run_key": run["run_key"]}
    archive.begin()
    try:
        known = archive.query("SELECT archive_run_id, content_sha256 FROM archive_sources WHERE identity = "
                              + archive.placeholder, (identity,))
        if known and known[0]["content_sha256"] == digest:
            archive.rollback()
            return {**out, "archive_run_id": int(known[0]["archive_run_id"]), "action": "unchanged"}
        if known:
            new_run = int(known[0]["archive_run_id"])
            _drop_run(archive, new_run)
            action = "replaced"
        else:
            new_run = int(archive.query("SELECT coalesce(max(id), 0) + 1 AS n FROM runs")[0]["n"])
            action = "added"
        set_map = {sid: _map_set(archive, s, src.path) for sid, s in sets.items()}
        _copy_run(archive, src, run, rows, new_run, set_map)
        ph = archive.placeholder
        archive.execute(
            "INSERT INTO archive_sources (archive_run_id, identity, content_sha256, source_path, "
            f"source_run_id, source_run_key, merged_at) VALUES ({', '.join([ph] * 7)})",
            (new_run, identity, digest, str(src.path.resolve()), int(run["id"]), run["run_key"], _utc_now()))
        _keep_corridor(archive, run)
        _copy_corridor_copy(archive, src, run)
        archive.after_run(new_run)
        archive.commit()
    except BaseException:
        archive.rollback()
        raise
    return {**out, "archive_run_id": new_run, "action": action}


def _drop_run(archive, run_id: int) -> None:
    """A changed run is replaced: its rows go (cascades), and the reviews that came with it."""
    ph = archive.placeholder
    archive.execute(f"DELETE FROM reviews WHERE id IN (SELECT review_id FROM archive_reviews "
                    f"WHERE archive_run_id = {ph})", (run_id,))
    archive.execute(f"DELETE FROM archive_reviews WHERE archive_run_id = {ph}", (run_id,))
    archive.execute(f"DELETE FROM archive_sources WHERE archive_run_id = {ph}", (run_id,))
    for table in ("judgements",):     # no cascade path from runs in every dialect's order: explicit
        archive.execute(f"DELETE FROM {table} WHERE measurement_id IN (SELECT m.id FROM measurements m "
                        f"JOIN frames f ON f.id = m.frame_id WHERE f.run_id = {ph})", (run_id,))
    archive.execute(f"DELETE FROM measurements WHERE frame_id IN (SELECT id FROM frames WHERE run_id = {ph})",
                    (run_id,))
    linked = [t for t, cols in archive.columns.items()
              if "run_id" in cols and t not in ARCHIVE_TABLES and t != "frames"]
    for table in linked + ["frames"]:
        archive.execute(f'DELETE FROM "{table}" WHERE run_id = {ph}', (run_id,))
    archive.execute(f"DELETE FROM runs WHERE id = {ph}", (run_id,))


def _map_set(archive, s: dict, src_path) -> int:
    """The archive judgement set for a source set: 1 for the live one (same
    rule table, else FleetError), the re-judge set of that table (made when
    missing) for a re-judge."""
    ph = archive.placeholder
    if s["source"] == "live":
        live = archive.query(f"SELECT id, rules_id FROM judgement_sets WHERE id = {ph}", (1,))
        if not live:
            archive.execute("INSERT INTO judgement_sets (id, rules_id, source, created_at, note) "
                            f"VALUES ({ph}, {ph}, 'live', {ph}, {ph})",
                            (1, s["rules_id"], s["created_at"], "live judging of the archived runs"))
            return 1
        if live[0]["rules_id"] != s["rules_id"]:
            raise FleetError(
                f"{src_path}: judged live with rules {s['rules_id']}, the archive with "
                f"{live[0]['rules_id']}: one live rule table per archive (re-judge the store, or "
                "use another archive)")
        return 1
    found = archive.query(f"SELECT id FROM judgement_sets WHERE source = {ph} AND rules_id = {ph} "
                          "ORDER BY id LIMIT 1", (s["source"], s["rules_id"]))
    if found:
        return int(found[0]["id"])
    return archive.insert_one("judgement_sets", {
        "rules_id": s["rules_id"], "source": s["source"], "created_at": s["created_at"],
        "note": f"{s.get('note') or ''} (archived from {Path(src_path).name})".strip()})


def _offset(archive, table: str, rows: list[dict]) -> int:
    if not rows:
        return 0
    top = int(archive.query(f"SELECT coalesce(max(id), 0) AS n FROM {table}")[0]["n"])
    return top + 1 - min(int(r["id"]) for r in rows)


def _copy_run(archive, src: SourceStore, run: dict, rows: dict, new_run: int, set_map: dict) -> None:
    old = int(run["id"])
    f_off = _offset(archive, "frames", rows["frames"])
    m_off = _offset(archive, "measurements", rows["measurements"])
    e_off = _offset(archive, "evidence", rows.get("evidence", []))
    old_prefix, new_prefix = f"R{old}:", f"R{new_run}:"

    def track(tid):
        tid = str(tid)
        return new_prefix + tid[len(old_prefix):] if tid.startswith(old_prefix) else new_prefix + tid

    taken = archive.query(f"SELECT 1 AS x FROM runs WHERE run_key = {archive.placeholder}", (run["run_key"],))
    remap = {
        "runs": {"id": lambda v: new_run, "live_judgement_set": lambda v: set_map[int(v)],
                 "run_key": (lambda v: f"{v}@{run_identity(run)[:12]}") if taken else None,
                 **{c: (lambda v: None) for c in LEASE_COLUMNS}},
        "frames": {"id": lambda v: int(v) + f_off, "run_id": lambda v: new_run},
        "measurements": {"id": lambda v: int(v) + m_off, "frame_id": lambda v: int(v) + f_off},
        "judgements": {"judgement_set": lambda v: set_map[int(v)], "measurement_id": lambda v: int(v) + m_off},
        "tracks": {"judgement_set": lambda v: set_map[int(v)], "run_id": lambda v: new_run, "track_id": track},
        "run_state": {"run_id": lambda v: new_run},
        # findings of their own kind: ids carry the run prefix like track ids (unique per archive)
        "fall_in": {"judgement_set": lambda v: set_map[int(v)], "run_id": lambda v: new_run, "finding_id": track},
        "wind_swing": {"judgement_set": lambda v: set_map[int(v)], "run_id": lambda v: new_run,
                       "finding_id": track},
        # photos: ids past the archive's (PostGIS draws none), their track's new id
        "evidence": {"id": lambda v: int(v) + e_off, "run_id": lambda v: new_run, "track_id": track},
    }
    order = ["runs", "frames", "measurements", "judgements", "tracks", "run_state"]
    order += [t for t in rows if t not in order and t != "reviews"]
    for table in order:
        if table not in archive.columns:
            continue                     # a table this archive's schema does not have
        data = rows[table]
        if not data:
            continue
        cols = [c for c in src.columns[table] if c in archive.columns[table]]
        fns = dict(remap.get(table, {}))
        if table not in remap:           # a newer table: its links follow the run
            fns.update({"run_id": lambda v: new_run, "frame_id": lambda v: int(v) + f_off,
                        "measurement_id": lambda v: int(v) + m_off,
                        "judgement_set": lambda v: set_map[int(v)]})
            cols = [c for c in cols if c != "id"]
        fns = {k: f for k, f in fns.items() if f is not None and k in cols}
        archive.insert(table, cols, [tuple(fns[c](r[c]) if c in fns and r[c] is not None else r[c]
                                           for c in cols) for r in data])
    # reviews: new ids, targets remapped, marked as merged
    for r in rows["reviews"]:
        target = (track(r["target_id"]) if r["target_kind"] == "violation"
                  else str(int(r["target_id"]) + m_off))
        row = {c: r[c] for c in src.columns["reviews"] if c in archive.columns["reviews"] and c != "id"}
        row["target_id"] = target
        rid = archive.insert_one("reviews", row)
        archive.insert("archive_reviews", ["review_id", "archive_run_id"], [(rid, new_run)])


def _copy_corridor_copy(archive, src: SourceStore, run: dict) -> None:
    """The corridor model the run kept in its store (audit.corridors) goes
    into the archive's own corridor_copies, once per sha256."""
    try:
        sha = json.loads(run["manifest_json"]).get("corridor_sha256") or ""
    except (TypeError, ValueError):
        return
    row = src.corridor_copy(sha)
    if row is None or "corridor_copies" not in archive.columns:
        return
    ph = archive.placeholder
    if not archive.query(f"SELECT 1 AS x FROM corridor_copies WHERE sha256 = {ph}", (sha,)):
        archive.execute(f"INSERT INTO corridor_copies (sha256, name, content, stored_at) VALUES ({ph}, {ph}, {ph}, {ph})",
                        (row["sha256"], row["name"], row["content"], row["stored_at"]))


def _keep_corridor(archive, run: dict) -> None:
    try:
        path = json.loads(run["manifest_json"]).get("corridor_path") or ""
    except (TypeError, ValueError):
        return
    p = Path(path)
    if not path or not p.is_file():
        return
    data = p.read_bytes()
    sha = hashlib.sha256(data).hexdigest()
    ph = archive.placeholder
    if not archive.query(f"SELECT 1 AS x FROM archive_corridors WHERE sha256 = {ph}", (sha,)):
        archive.execute(f"INSERT INTO archive_corridors (sha256, path, text) VALUES ({ph}, {ph}, {ph})",
                        (sha, str(p.resolve()), data.decode("utf-8", errors="replace")))


def format_merge(report: dict) -> str:
    lines = []
    totals: dict[str, int] = {}
    for s in report["stores"]:
        acts = [r["action"] for r in s["runs"]]
        for a in acts:
            totals[a] = totals.get(a, 0) + 1
        what = ", ".join(f"{acts.count(a)} {a}" for a in ("added", "replaced", "unchanged") if a in acts)
        lines.append(f"{s['path']}: {len(acts)} run(s)" + (f": {what}" if what else ""))
        if s["skipped_tables"]:
            lines.append(f"  not copied (no link to a run): {', '.join(s['skipped_tables'])}")
    lines.append(f"archive {report['archive']}: "
                 + (", ".join(f"{n} {a}" for a, n in totals.items()) or "nothing to merge"))
    return "\n".join(lines)


__all__ = ["merge", "format_merge", "open_archive", "SqliteArchive", "SourceStore", "run_identity",
           "content_hash", "is_dsn", "ARCHIVE_DDL"]
