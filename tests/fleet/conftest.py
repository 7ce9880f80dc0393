"""A throwaway PostgreSQL server with PostGIS for the line-archive tests:
initdb in a temp folder, run as the `postgres` user, on a free port, one per
test session; each module makes its own databases (``pg_database``). Skips
with the reason where no server with PostGIS can start (`.ci/run` installs
postgresql and postgresql-15-postgis-3).
"""
from __future__ import annotations

import os
import shutil
import socket
import subprocess
import tempfile
from pathlib import Path

import pytest

PG_BIN = Path("/usr/lib/postgresql/15/bin")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _as_postgres(*cmd, **kw):
    # initdb refuses root: the server runs as the postgres user
    if os.geteuid() == 0:
        cmd = ("runuser", "-u", "postgres", "--", *cmd)
    return subprocess.run(cmd, capture_output=True, text=True, timeout=60, **kw)


@pytest.fixture(scope="session")
def pg_server():
    """The server's maintenance DSN (database postgres, PostGIS created)."""
    psycopg = pytest.importorskip("psycopg", reason="psycopg 3 is the fleet extra (pip install '.[fleet]')")
    initdb = PG_BIN / "initdb"
    if not initdb.is_file():
        pytest.skip("PostgreSQL 15 server not installed (apt-get install postgresql)")
    if not list(Path("/usr/share/postgresql/15/extension").glob("postgis.control")):
        pytest.skip("PostGIS not installed (apt-get install postgresql-15-postgis-3)")
    if os.geteuid() == 0 and not shutil.which("runuser"):
        pytest.skip("running as root without runuser: cannot start PostgreSQL as postgres")
    # its own folder in /tmp (pytest's are root-only), owned by the server's user
    root = Path(tempfile.mkdtemp(prefix="clearance-pg-"))
    data, sock = root / "data", root / "sock"
    sock.mkdir()
    if os.geteuid() == 0:
        import pwd

        uid = pwd.getpwnam("postgres").pw_uid
        for p in (root, sock):
            os.chown(p, uid, -1)
    try:
        yield from _server(psycopg, initdb, root, data, sock)
    finally:
        shutil.rmtree(root, ignore_errors=True)


def _server(psycopg, initdb, root, data, sock):
    res = _as_postgres(str(initdb), "-D", str(data), "-A", "trust", "-U", "postgres", "--no-sync")
    if res.returncode != 0:
        pytest.skip(f"initdb failed: {res.stderr.strip()[:300]}")
    port = _free_port()
    log = root / "pg.log"
    res = _as_postgres(str(PG_BIN / "pg_ctl"), "-D", str(data), "-l", str(log), "-w", "-t", "30",
                       "-o", f"-p {port} -k {sock} -c listen_addresses=127.0.0.1 -c fsync=off", "start")
    if res.returncode != 0:
        tail = log.read_text()[-300:] if log.exists() else ""
        pytest.skip(f"PostgreSQL did not start: {res.stderr.strip()[:300]} {tail}")
    try:
        dsn = f"postgresql://postgres@127.0.0.1:{port}/postgres"
        with psycopg.connect(dsn, autocommit=True) as c:
            try:
                c.execute("CREATE EXTENSION IF NOT EXISTS postgis")
            except psycopg.Error as exc:
                pytest.skip(f"PostGIS extension cannot be created: {exc}")
        yield dsn
    finally:
        _as_postgres(str(PG_BIN / "pg_ctl"), "-D", str(data), "-m", "immediate", "-w", "stop")


@pytest.fixture(scope="module")
def pg_database(pg_server):
    """make(name) -> DSN of a new empty database on the session's server."""
    import psycopg

    made = []

    def make(name: str) -> str:
        with psycopg.connect(pg_server, autocommit=True) as c:
            c.execute(f'DROP DATABASE IF EXISTS "{name}"')
            c.execute(f'CREATE DATABASE "{name}"')
        made.append(name)
        return pg_server.rsplit("/", 1)[0] + f"/{name}"

    yield make
    with psycopg.connect(pg_server, autocommit=True) as c:
        for name in made:
            c.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
