"""The line archive in PostgreSQL/PostGIS (``--into postgresql://...``).

The tables are those of the findings store, made from its current schema
(every table and column of ``store.migrate`` on an empty database, SQLite
types mapped: INTEGER -> bigint, REAL -> double precision, TEXT -> text,
BLOB -> bytea; the same primary keys), so a schema that grew is followed
(missing columns are added to an existing archive). Plus the archive tables
(archive_sources, archive_corridors, archive_reviews) and PostGIS geometry:

    measurements.geom   geometry(PointZ, 4979): lon, lat, ellipsoidal height
    tracks.geom         geometry(PointZ, 4979): the track's lowest-clearance point

each with a GiST index, so QGIS opens the layers directly. Merges take an
exclusive lock on runs: one merge at a time writes the archive.

The audit commands work on it through local SQLite copies: ``snapshot``
for the readers, ``edit`` for the writers (review, rejudge), which runs the
store's own code on a copy taken under the lock and inserts the rows it
added in the same transaction (rows already there are never changed).

Needs psycopg 3 (the fleet extra).
"""
from __future__ import annotations

import sqlite3
from pathlib import Path

from . import FleetError
from .archive import ARCHIVE_DDL

SRID = 4979
GEOMETRY_TABLES = ("measurements", "tracks")
_TYPES = {"INTEGER": "bigint", "REAL": "double precision", "TEXT": "text", "BLOB": "bytea"}


def _psycopg():
    try:
        import psycopg
        from psycopg.rows import dict_row
    except ImportError:
        raise FleetError("a postgresql:// archive needs psycopg 3: pip install 'clearance-engine[fleet]'") from None
    return psycopg, dict_row


def _connect(dsn: str):
    psycopg, dict_row = _psycopg()
    try:
        return psycopg.connect(dsn, row_factory=dict_row, autocommit=True, connect_timeout=10)
    except psycopg.Error as exc:
        raise FleetError(f"cannot connect to the PostgreSQL archive ({_safe(dsn)}): "
                         f"{str(exc).strip().splitlines()[0] if str(exc).strip() else exc}") from None


def _safe(dsn: str) -> str:
    """The DSN without its password, for messages."""
    import urllib.parse

    u = urllib.parse.urlsplit(dsn)
    if u.password:
        netloc = u.netloc.replace(f":{u.password}@", ":***@")
        return urllib.parse.urlunsplit(u._replace(netloc=netloc))
    return dsn


def findings_schema() -> dict[str, list[tuple[str, str, int]]]:
    """{table: [(column, sqlite type, pk position)]} of the current findings schema."""
    from ..audit.store import migrate

    mem = sqlite3.connect(":memory:", isolation_level=None)
    try:
        migrate(mem)
        names = [r[0] for r in mem.execute("SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY name")]
        return {n: [(r[1], (r[2] or "TEXT").upper(), int(r[5])) for r in mem.execute(f'PRAGMA table_info("{n}")')]
                for n in names}
    finally:
        mem.close()


def schema_ddl(schema: dict) -> list[str]:
    out = []
    for table, cols in schema.items():
        defs = [f'"{c}" {_TYPES.get(t, "text")}' for c, t, _ in cols]
        pk = [c for c, _, p in sorted(cols, key=lambda x: x[2]) if p]
        if pk:
            defs.append("PRIMARY KEY (" + ", ".join(f'"{c}"' for c in pk) + ")")
        out.append(f'CREATE TABLE IF NOT EXISTS "{table}" ({", ".join(defs)})')
    return out


class PostgisArchive:
    """The merge target in PostgreSQL (see the module docstring)."""

    placeholder = "%s"

    def __init__(self, dsn: str):
        psycopg, _ = _psycopg()
        self.dsn = dsn
        self.conn = _connect(dsn)
        try:
            self._setup()
        except psycopg.Error as exc:
            self.conn.close()
            raise FleetError(f"{_safe(dsn)}: cannot set up the archive: {exc}") from None

    def _setup(self) -> None:
        c = self.conn
        try:
            c.execute("CREATE EXTENSION IF NOT EXISTS postgis")
        except Exception as exc:
            raise FleetError(f"{_safe(self.dsn)}: PostGIS is not available in this database "
                             f"(install postgresql-15-postgis-3): {str(exc).strip()}") from None
        schema = findings_schema()
        with c.transaction():
            for ddl in schema_ddl(schema):
                c.execute(ddl)
            for table, cols in schema.items():     # an archive made by an older schema grows
                for col, typ, _ in cols:
                    c.execute(f'ALTER TABLE "{table}" ADD COLUMN IF NOT EXISTS "{col}" {_TYPES.get(typ, "text")}')
            for stmt in ARCHIVE_DDL.replace("INTEGER", "bigint").split(";"):
                if stmt.strip():
                    c.execute(stmt)
            for table in GEOMETRY_TABLES:
                c.execute(f'ALTER TABLE "{table}" ADD COLUMN IF NOT EXISTS geom geometry(PointZ, {SRID})')
                c.execute(f'CREATE INDEX IF NOT EXISTS "{table}_geom_gist" ON "{table}" USING gist (geom)')
            c.execute('CREATE INDEX IF NOT EXISTS measurements_by_frame ON measurements (frame_id)')
            c.execute('CREATE INDEX IF NOT EXISTS frames_by_run ON frames (run_id)')
            c.execute('CREATE INDEX IF NOT EXISTS judgements_by_measurement ON judgements (measurement_id)')
        self.columns = {}
        for r in c.execute("SELECT table_name, column_name FROM information_schema.columns "
                           "WHERE table_schema = current_schema() ORDER BY ordinal_position"):
            self.columns.setdefault(r["table_name"], []).append(r["column_name"])
        # geometry is derived here, never copied from a store
        for table in GEOMETRY_TABLES:
            self.columns[table] = [x for x in self.columns.get(table, []) if x != "geom"]

    def describe(self) -> str:
        return _safe(self.dsn)

    def same_file(self, path) -> bool:
        return False

    def begin(self):
        self.conn.execute("BEGIN")
        self.conn.execute("LOCK TABLE runs IN EXCLUSIVE MODE")

    def commit(self):
        self.conn.execute("COMMIT")

    def rollback(self):
        from psycopg.pq import TransactionStatus

        if self.conn.info.transaction_status != TransactionStatus.IDLE:
            self.conn.execute("ROLLBACK")

    def query(self, sql: str, args=()) -> list[dict]:
        return list(self.conn.execute(sql, args or None).fetchall())

    def execute(self, sql: str, args=()) -> None:
        self.conn.execute(sql, args or None)

    def insert(self, table: str, cols: list[str], rows: list[tuple]) -> None:
        if not rows:
            return
        names = ", ".join(f'"{c}"' for c in cols)
        with self.conn.cursor() as cur:
            with cur.copy(f'COPY "{table}" ({names}) FROM STDIN') as copy:
                for row in rows:
                    copy.write_row(row)

    def insert_one(self, table: str, row: dict) -> int:
        # ids are given, not drawn from a sequence: the merge holds the lock
        new_id = int(self.query(f'SELECT coalesce(max(id), 0) + 1 AS n FROM "{table}"')[0]["n"])
        row = {"id": new_id, **row}
        names = ", ".join(f'"{c}"' for c in row)
        self.conn.execute(f'INSERT INTO "{table}" ({names}) VALUES ({", ".join(["%s"] * len(row))})',
                          tuple(row.values()))
        return new_id

    def after_run(self, run_id: int) -> None:
        self.conn.execute(
            f"UPDATE measurements SET geom = ST_SetSRID(ST_MakePoint(lon, lat, h), {SRID}) "
            "WHERE geom IS NULL AND lon IS NOT NULL AND lat IS NOT NULL AND h IS NOT NULL "
            "AND frame_id IN (SELECT id FROM frames WHERE run_id = %s)", (run_id,))
        self.conn.execute(
            f"UPDATE tracks SET geom = ST_SetSRID(ST_MakePoint(lon, lat, h), {SRID}) "
            "WHERE geom IS NULL AND lon IS NOT NULL AND lat IS NOT NULL AND h IS NOT NULL AND run_id = %s",
            (run_id,))

    def fill_geometry(self) -> None:
        """Geometry of the rows a command added (tracks of a re-judge)."""
        for table in GEOMETRY_TABLES:
            self.conn.execute(
                f'UPDATE "{table}" SET geom = ST_SetSRID(ST_MakePoint(lon, lat, h), {SRID}) '
                "WHERE geom IS NULL AND lon IS NOT NULL AND lat IS NOT NULL AND h IS NOT NULL")

    def close(self):
        self.conn.close()


class PostgisReader:
    """Read-only queries on a PostgreSQL archive (``audit history``)."""

    placeholder = "%s"

    def __init__(self, dsn: str):
        self.dsn = dsn
        self.conn = _connect(dsn)
        if not self.has_table("runs") or not self.has_table("archive_sources"):
            self.conn.close()
            raise FleetError(f"{_safe(dsn)}: not a line archive (no runs / archive_sources table)")

    def has_table(self, name: str) -> bool:
        return self.conn.execute("SELECT to_regclass(%s) AS t", (name,)).fetchone()["t"] is not None

    def query(self, sql: str, args=()) -> list[dict]:
        return list(self.conn.execute(sql, list(args) or None).fetchall())

    def close(self):
        self.conn.close()


__all__ = ["PostgisArchive", "PostgisReader", "findings_schema", "schema_ddl", "snapshot", "edit", "SRID"]


def _fill_sqlite(lite: sqlite3.Connection, query) -> None:
    """Copy into the SQLite findings store ``lite`` every table and column it
    shares with the PostgreSQL archive that ``query(sql, args)`` reads
    (geometry left out), in one transaction."""
    lite.executescript(ARCHIVE_DDL)
    have: dict[str, list[str]] = {}
    for r in query("SELECT table_name, column_name FROM information_schema.columns "
                   "WHERE table_schema = current_schema() ORDER BY ordinal_position", ()):
        have.setdefault(r["table_name"], []).append(r["column_name"])
    tables = [r[0] for r in lite.execute("SELECT name FROM sqlite_master WHERE type = 'table'")]
    lite.execute("BEGIN")
    for table in tables:
        if table not in have:
            continue
        mine = [r[1] for r in lite.execute(f'PRAGMA table_info("{table}")')]
        cols = [c for c in mine if c in have[table]]
        names = ", ".join(f'"{c}"' for c in cols)
        rows = query(f'SELECT {names} FROM "{table}"', ())
        lite.executemany(f'INSERT INTO "{table}" ({names}) VALUES ({", ".join("?" * len(cols))})',
                         [tuple(r[c] for c in cols) for r in rows])
    lite.execute("COMMIT")


def copy_name(dsn: str) -> str:
    """The local copy's file name: the database's (what a reader names the store by)."""
    import re
    import urllib.parse

    db = urllib.parse.urlsplit(dsn).path.strip("/") or "archive"
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", db) + ".db"


def _local_copy(query, folder, name: str) -> Path:
    from ..audit.store import FindingsStore

    path = Path(folder) / name
    FindingsStore(path).close()
    lite = sqlite3.connect(str(path), isolation_level=None)
    try:
        _fill_sqlite(lite, query)
    finally:
        lite.close()
    return path


def snapshot(dsn: str) -> Path:
    """A local SQLite copy of a PostgreSQL archive (a findings store, removed
    at exit), for the audit commands that read a store: every table and
    column the findings schema and the archive share, geometry left out."""
    import atexit
    import shutil
    import tempfile

    reader = PostgisReader(dsn)
    folder = tempfile.mkdtemp(prefix="clearance-pg-snapshot-")
    atexit.register(shutil.rmtree, folder, True)
    try:
        return _local_copy(reader.query, folder, copy_name(dsn))
    finally:
        reader.close()


# --------------------------------------------------------------------------
# writing commands (audit review, audit rejudge) on a PostgreSQL archive
# --------------------------------------------------------------------------

class EditedArchive:
    """What ``edit`` hands out: ``path``, the local SQLite copy to run the
    store's own code on, and ``name``, the archive as messages name it."""

    def __init__(self, path, name: str):
        self.path, self.name = path, name


def _guard(lite: sqlite3.Connection) -> dict[str, int]:
    """Each table's largest rowid, and triggers that refuse to change or
    delete those rows: an edit may only add rows (what is copied back)."""
    marks = {}
    for (table,) in list(lite.execute("SELECT name FROM sqlite_master WHERE type = 'table' "
                                      "AND name NOT LIKE 'sqlite_%'")):
        top = lite.execute(f'SELECT coalesce(max(rowid), 0) FROM "{table}"').fetchone()[0]
        marks[table] = int(top)
        for op in ("UPDATE", "DELETE"):
            lite.execute(f'CREATE TRIGGER "pg_keep_{table}_{op.lower()}" BEFORE {op} ON "{table}" '
                         f"WHEN old.rowid <= {int(top)} BEGIN SELECT RAISE(ABORT, "
                         f"'rows of the PostgreSQL archive are not changed here ({table})'); END")
    return marks


def _write_back(archive: "PostgisArchive", path, marks: dict[str, int]) -> dict[str, int]:
    """Insert the rows the edit added to the local copy into the archive
    (inside the archive's open transaction); {table: rows added}."""
    lite = sqlite3.connect(str(path), isolation_level=None)
    added = {}
    try:
        for table, top in marks.items():
            if table not in archive.columns:
                continue
            cols = [r[1] for r in lite.execute(f'PRAGMA table_info("{table}")') if r[1] in archive.columns[table]]
            names = ", ".join(f'"{c}"' for c in cols)
            rows = lite.execute(f'SELECT {names} FROM "{table}" WHERE rowid > ? ORDER BY rowid', (top,)).fetchall()
            if rows:
                archive.insert(table, cols, rows)
                added[table] = len(rows)
    finally:
        lite.close()
    archive.fill_geometry()
    return added


def edit(dsn: str):
    """A context manager for a command that writes a PostgreSQL archive:
    the archive is locked (one writer, as a merge), copied into a local
    SQLite findings store, the command runs the store's own code on that
    copy (so it validates and writes as on SQLite), and the rows it added go
    into the archive in the same transaction as the lock; on an error
    nothing is written. Rows already in the archive are never changed."""
    import contextlib
    import shutil
    import tempfile

    from ..errors import ClearanceError

    @contextlib.contextmanager
    def cm():
        archive = PostgisArchive(dsn)
        folder = tempfile.mkdtemp(prefix="clearance-pg-edit-")
        name = archive.describe()
        try:
            archive.begin()
            path = _local_copy(archive.query, folder, copy_name(dsn))
            lite = sqlite3.connect(str(path), isolation_level=None)
            try:
                marks = _guard(lite)
            finally:
                lite.close()
            try:
                yield EditedArchive(path, name)
            except ClearanceError as exc:      # name the archive, not the local copy
                exc.args = tuple(a.replace(str(path), name) if isinstance(a, str) else a for a in exc.args)
                raise
            psycopg, _ = _psycopg()
            try:
                _write_back(archive, path, marks)
                archive.commit()
            except psycopg.Error as exc:
                raise FleetError(f"{name}: cannot write the archive, nothing written: "
                                 f"{str(exc).strip().splitlines()[0] if str(exc).strip() else exc}") from None
        except BaseException:
            archive.rollback()
            raise
        finally:
            archive.close()
            shutil.rmtree(folder, ignore_errors=True)

    return cm()
