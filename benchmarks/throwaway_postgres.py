"""A throwaway PostgreSQL server, and databases made and dropped on any PostgreSQL server.

The tests and ``mbhi bench`` run the service against PostgreSQL as well as SQLite. Given a server's URL
(``$MBHI_TEST_POSTGRES_URL`` in CI) they use it; otherwise, where PostgreSQL's server programs are
installed (``initdb`` on ``PATH`` or in Debian's ``/usr/lib/postgresql/<version>/bin``), they start a
:class:`ThrowawayPostgres`: ``initdb`` into a temporary folder and ``pg_ctl start`` on a free loopback
port, trusting local connections only, with fsync off (nothing of it outlives the process: should the
process die without stopping it, ``benchmarks.postgres_watchdog`` does). As root the programs run as the
``postgres`` user, since PostgreSQL refuses to run as root.

:func:`create_database` and :func:`drop_database` give each test (or bench) a fresh, uniquely named
database on whichever server it is.
"""

from __future__ import annotations

import glob
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import uuid
from pathlib import Path

from sqlalchemy import create_engine, text
from sqlalchemy.engine import URL, make_url

from benchmarks.postgres_watchdog import as_server_user

SERVER_URL_ENV = "MBHI_TEST_POSTGRES_URL"
SUPERUSER = "mbhi"
START_TIMEOUT_S = 60


def find_program(name: str) -> str | None:
    """The path of PostgreSQL's server program ``name`` (``initdb``, ``pg_ctl``), or ``None``."""
    found = shutil.which(name)
    if found:
        return found
    candidates = sorted(glob.glob(f"/usr/lib/postgresql/*/bin/{name}"), key=_version_key)
    return candidates[-1] if candidates else None


def _version_key(path: str) -> int:
    version = Path(path).parent.parent.name
    return int(version) if version.isdigit() else 0


def driver_missing() -> str | None:
    """Why psycopg 3 cannot be used here, or ``None`` when it can."""
    try:
        import psycopg  # noqa: F401
    except ImportError:
        return 'psycopg 3 is not installed (pip install -e ".[postgres]")'
    return None


def free_port() -> int:
    """A loopback TCP port free at the time of asking (the caller binds it soon after)."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


class ThrowawayPostgres:
    """A PostgreSQL server of its own in a temporary folder, on a free loopback port.

    Use it as a context manager: ``with ThrowawayPostgres() as pg: pg.url`` (a server URL whose
    database is ``postgres``; see :func:`create_database`). The folder goes when it stops.

    Raises:
        RuntimeError: PostgreSQL's programs are missing, or the server did not start (with its log).
    """

    def __init__(self, max_connections: int = 300) -> None:
        self.initdb, self.pg_ctl = find_program("initdb"), find_program("pg_ctl")
        if self.initdb is None or self.pg_ctl is None:
            raise RuntimeError("PostgreSQL's server programs (initdb, pg_ctl) are not installed")
        self.max_connections = max_connections
        self.folder: Path | None = None
        self.port: int | None = None
        self._watchdog: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        """``postgresql+psycopg://mbhi@127.0.0.1:PORT/postgres``."""
        return URL.create("postgresql+psycopg", username=SUPERUSER, host="127.0.0.1", port=self.port,
                          database="postgres").render_as_string(hide_password=False)

    def _run(self, *args: str) -> None:
        done = subprocess.run(as_server_user(list(args)), capture_output=True, text=True, timeout=START_TIMEOUT_S)
        if done.returncode != 0:
            log = self.folder / "server.log" if self.folder else None
            detail = log.read_text(errors="replace")[-2000:] if log and log.exists() else ""
            raise RuntimeError(f"{' '.join(args[:2])} failed: {done.stdout}{done.stderr}{detail}")

    def start(self) -> ThrowawayPostgres:
        """``initdb`` and ``pg_ctl start``; returns once the server accepts connections."""
        self.folder = Path(tempfile.mkdtemp(prefix="mbhi-postgres-"))
        if os.geteuid() == 0:
            shutil.chown(self.folder, "postgres", "postgres")
        data = str(self.folder / "data")
        self._run(self.initdb, "-D", data, "-U", SUPERUSER, "--auth=trust", "--encoding=UTF8", "--no-locale")
        self.port = free_port()
        options = (f"-c listen_addresses=127.0.0.1 -p {self.port} -k {self.folder} -c fsync=off "
                   f"-c synchronous_commit=off -c full_page_writes=off -c max_connections={self.max_connections}")
        self._run(self.pg_ctl, "-D", data, "-l", str(self.folder / "server.log"), "-o", options, "-w",
                  "-t", str(START_TIMEOUT_S), "start")
        self._watchdog = subprocess.Popen(
            [sys.executable, "-m", "benchmarks.postgres_watchdog", str(os.getpid()), self.pg_ctl, data, str(self.folder)],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
        )
        return self

    def stop(self) -> None:
        """Stop the server at once (``-m immediate``) and delete its folder."""
        if self.folder is None:
            return
        if self._watchdog is not None:
            self._watchdog.terminate()
            self._watchdog.wait()
            self._watchdog = None
        try:
            self._run(self.pg_ctl, "-D", str(self.folder / "data"), "-m", "immediate", "-w", "stop")
        finally:
            shutil.rmtree(self.folder, ignore_errors=True)
            self.folder = None

    def __enter__(self) -> ThrowawayPostgres:
        return self.start()

    def __exit__(self, *exc_info) -> None:
        self.stop()


def _administer(server_url: str, statement: str) -> None:
    """Run one statement outside a transaction (``CREATE``/``DROP DATABASE`` need that) on the server."""
    engine = create_engine(server_url, isolation_level="AUTOCOMMIT")
    try:
        with engine.connect() as connection:
            connection.execute(text(statement))
    finally:
        engine.dispose()


def create_database(server_url: str, prefix: str = "mbhi_test", template: str | None = None) -> str:
    """Create a new, uniquely named database on the server at ``server_url``, empty or a copy of the
    database named ``template`` (which no one may be connected to); returns its URL."""
    name = f"{prefix}_{uuid.uuid4().hex[:12]}"
    copy = f' TEMPLATE "{template}"' if template else ""
    _administer(server_url, f'CREATE DATABASE "{name}"{copy}')
    return make_url(server_url).set(database=name).render_as_string(hide_password=False)


def drop_database(server_url: str, database_url: str) -> None:
    """Drop the database ``database_url`` names from the server at ``server_url``, closing whatever
    connections still use it."""
    _administer(server_url, f'DROP DATABASE IF EXISTS "{make_url(database_url).database}" WITH (FORCE)')
