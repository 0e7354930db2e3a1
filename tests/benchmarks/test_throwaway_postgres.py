"""benchmarks/throwaway_postgres.py: a throwaway server stops with its owner, also when the owner is killed."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest
from sqlalchemy import create_engine, text

from tests.support.waiting import wait_until
from benchmarks.throwaway_postgres import ThrowawayPostgres, driver_missing, find_program

pytestmark = pytest.mark.skipif(
    find_program("initdb") is None or driver_missing() is not None, reason="needs PostgreSQL's programs and psycopg"
)

OWNER = """
import sys, time
from benchmarks.throwaway_postgres import ThrowawayPostgres
server = ThrowawayPostgres().start()
print(server.url, server.folder, flush=True)
time.sleep(600)
"""


def _answers(url: str) -> bool:
    engine = create_engine(url, connect_args={"connect_timeout": 2})
    try:
        with engine.connect() as connection:
            return connection.execute(text("select 1")).scalar() == 1
    except Exception:
        return False
    finally:
        engine.dispose()


def test_a_killed_owner_s_server_is_stopped_and_its_folder_deleted():
    owner = subprocess.Popen([sys.executable, "-c", OWNER], stdout=subprocess.PIPE, text=True)
    try:
        url, folder = owner.stdout.readline().split()
        assert _answers(url)
    finally:
        owner.send_signal(signal.SIGKILL)  # no `with` exit, no atexit: only the watchdog is left to stop it
        owner.wait()
    wait_until(lambda: not _answers(url) and not Path(folder).exists(), 30, f"the server at {url} to stop and {folder} to go")


def test_a_stopped_server_stops_its_watchdog():
    server = ThrowawayPostgres().start()
    watchdog, folder = server._watchdog, server.folder
    assert watchdog.poll() is None and _answers(server.url)
    server.stop()
    assert watchdog.poll() is not None and not folder.exists()
