"""A PostgreSQL server of the test's own that the test may stop and start: the ground moving under the service.

``initdb`` (found by the ``postgres_programs`` fixture of ``tests/server/conftest.py``) into a temporary folder, ``pg_ctl start`` on a free loopback port (as the ``postgres`` user when
the tests run as root: PostgreSQL refuses root), trusting local connections. :meth:`RestartablePostgres.stop`
takes PostgreSQL's shutdown modes: ``fast`` (sessions are ended, the server says it is shutting down)
and ``immediate`` (it quits at once, as a crash would; the next start recovers from the WAL). The shared
test server (``$MBHI_TEST_POSTGRES_URL``) is never touched.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import tempfile
import time
from pathlib import Path

from sqlalchemy.engine import URL

SUPERUSER = "mbhi"
TIMEOUT_S = 60


def _as_server_user(command: list[str]) -> list[str]:
    return ["runuser", "-u", "postgres", "--", *command] if os.geteuid() == 0 else command


class RestartablePostgres:
    """A throwaway PostgreSQL server that can be stopped and started again on the same port and data.

    Args:
        programs: the paths of PostgreSQL's ``initdb`` and ``pg_ctl`` (the ``postgres_programs`` fixture).
        password: put in :meth:`url` (trust authentication ignores it): what a test checks is masked.
    """

    def __init__(self, programs: tuple[str, str], password: str = "s3cret-pw") -> None:
        self.initdb, self.pg_ctl = programs
        self.password = password
        self.folder = Path(tempfile.mkdtemp(prefix="mbhi-restartable-pg-"))
        if os.geteuid() == 0:
            shutil.chown(self.folder, "postgres", "postgres")
        self.data = self.folder / "data"
        with socket.socket() as probe:
            probe.bind(("127.0.0.1", 0))
            self.port = probe.getsockname()[1]
        self._run(self.initdb, "-D", str(self.data), "-U", SUPERUSER, "--auth=trust", "--encoding=UTF8", "--no-locale")

    def url(self, database: str = "postgres") -> str:
        """The URL of ``database`` on this server, with the (ignored) password in it."""
        return URL.create("postgresql+psycopg", username=SUPERUSER, password=self.password, host="127.0.0.1",
                          port=self.port, database=database).render_as_string(hide_password=False)

    def _run(self, *args: str) -> None:
        done = subprocess.run(_as_server_user(list(args)), capture_output=True, text=True, timeout=TIMEOUT_S)
        if done.returncode != 0:
            log = self.folder / "server.log"
            detail = log.read_text(errors="replace")[-2000:] if log.exists() else ""
            raise RuntimeError(f"{Path(args[0]).name} {' '.join(args[1:3])} failed: {done.stdout}{done.stderr}{detail}")

    def start(self) -> None:
        """Start the server; returns once it accepts connections."""
        options = f"-c listen_addresses=127.0.0.1 -p {self.port} -k {self.folder} -c max_connections=200"
        self._run(self.pg_ctl, "-D", str(self.data), "-l", str(self.folder / "server.log"), "-o", options, "-w",
                  "-t", str(TIMEOUT_S), "start")

    def stop(self, mode: str = "fast") -> None:
        """Stop the server: ``fast`` (a clean shutdown) or ``immediate`` (a crash)."""
        self._run(self.pg_ctl, "-D", str(self.data), "-m", mode, "-w", "stop")

    def restart(self, mode: str, down_s: float = 0.0) -> float:
        """Stop (``mode``), wait ``down_s`` seconds, start again; returns how long it was down."""
        began = time.monotonic()
        self.stop(mode)
        time.sleep(down_s)
        self.start()
        return time.monotonic() - began

    def destroy(self) -> None:
        """Stop the server if it runs and delete its folder."""
        subprocess.run(_as_server_user([self.pg_ctl, "-D", str(self.data), "-m", "immediate", "-w", "stop"]),
                       capture_output=True, timeout=TIMEOUT_S)
        shutil.rmtree(self.folder, ignore_errors=True)
