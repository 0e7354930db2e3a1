"""Fixtures of the server tests: a real database (an SQLite file under tmp_path, or a fresh database on a
real PostgreSQL server), the real app, users with tokens.

``database`` (and everything built on it, ``api`` included) runs each test once per backend:
``[sqlite]`` and ``[postgresql]``. PostgreSQL is the server ``$MBHI_TEST_POSTGRES_URL`` names (CI starts
one), else a throwaway one this session starts itself where PostgreSQL's server programs are installed;
with neither, or without psycopg, the ``[postgresql]`` tests are skipped, saying why. A test that
concerns one backend only narrows it: ``@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)``.
A test's database starts at the newest schema as a copy of one migrated once a session (an SQLite
file, a PostgreSQL template database); ``empty_database_url`` gives an empty one, for migrations.

The ``[postgresql]`` variants run by default in the modules where the backend changes what the code
does: migrations and start-up checks, labels, the queue's locks, jobs and their runners, the durability
and concurrency tests, streamed exports, the run sink, the end-to-end test (issue 19's list) and the
upserts of many rows (one statement per dialect). The other modules' routes are the same SQLAlchemy
code on both backends; their ``[postgresql]`` variants run with ``-m slow``
(:func:`pytest_collection_modifyitems`), which keeps the default suite inside its ten minutes.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy.engine import make_url

from benchmarks.throwaway_postgres import SERVER_URL_ENV, ThrowawayPostgres, create_database, driver_missing, drop_database, find_program
from data_support import Api
from server.app import create_app
from server.db import Database
from server.services import users

BACKENDS = ("sqlite", "postgresql")
BOTH_BACKENDS_BY_DEFAULT = {
    "test_db", "test_db_start", "test_db_sink", "test_labels", "test_queue", "test_queue_choosing", "test_jobs",
    "test_durability", "test_http_concurrency", "test_several_servers", "test_io", "test_minari_export", "test_e2e",
    "test_upsert_many",
}


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Mark slow the ``[postgresql]`` variants of the modules outside ``BOTH_BACKENDS_BY_DEFAULT``
    (module docstring)."""
    for item in items:
        callspec = getattr(item, "callspec", None)
        if callspec is not None and callspec.params.get("backend") == "postgresql":
            if item.module.__name__.rsplit(".", 1)[-1] not in BOTH_BACKENDS_BY_DEFAULT:
                item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="session")
def postgres_server_url() -> str:
    """The URL of a PostgreSQL server the tests may create databases on (skips when there is none)."""
    missing = driver_missing()
    if missing:
        pytest.skip(f"PostgreSQL tests skipped: {missing}")
    given = os.environ.get(SERVER_URL_ENV)
    if given:
        yield given
        return
    if find_program("initdb") is None:
        pytest.skip(
            f"PostgreSQL tests skipped: set {SERVER_URL_ENV} to a server's URL "
            "(postgresql+psycopg://user:pass@host:5432/postgres) or install PostgreSQL's server (initdb)"
        )
    with ThrowawayPostgres() as server:
        yield server.url


@pytest.fixture(scope="session")
def postgres_programs() -> tuple[str, str]:
    """PostgreSQL's ``initdb`` and ``pg_ctl``, for a test that runs a server of its own and restarts it
    (``restartable_postgres``); skips when they are not installed."""
    initdb, pg_ctl = find_program("initdb"), find_program("pg_ctl")
    if initdb is None or pg_ctl is None:
        pytest.skip("PostgreSQL's server programs (initdb, pg_ctl) are not installed")
    return initdb, pg_ctl


@pytest.fixture(params=BACKENDS)
def backend(request) -> str:
    """The database backend of this test: ``sqlite`` or ``postgresql``."""
    return request.param


@pytest.fixture
def empty_database_url(backend, tmp_path, request) -> str:
    """The URL of a new, empty database of ``backend`` (a PostgreSQL one is dropped afterwards)."""
    if backend == "sqlite":
        yield f"sqlite:///{tmp_path / 'mbhi.db'}"
        return
    server = request.getfixturevalue("postgres_server_url")
    url = create_database(server)
    yield url
    drop_database(server, url)


@pytest.fixture(scope="session")
def sqlite_template(tmp_path_factory) -> Path:
    """An SQLite file migrated to the newest schema once a session (Alembic's migrations cost a test
    0.1 to 0.5 s; copying the file, milliseconds)."""
    path = tmp_path_factory.mktemp("template") / "mbhi.db"
    template = Database(f"sqlite:///{path}")
    template.upgrade()
    template.dispose()  # the last connection's close folds the WAL into the file
    return path


@pytest.fixture(scope="session")
def postgres_template(postgres_server_url) -> str:
    """The name of a PostgreSQL database migrated to the newest schema once a session, for
    ``CREATE DATABASE .. TEMPLATE`` (0.07 s a test against 0.26 for creating and migrating)."""
    url = create_database(postgres_server_url, prefix="mbhi_template")
    template = Database(url)
    template.upgrade()
    template.dispose()
    yield make_url(url).database
    drop_database(postgres_server_url, url)


@pytest.fixture
def database_url(backend, tmp_path, request) -> str:
    """The URL of a new database of ``backend`` at the newest schema, a copy of the session's migrated
    template (a PostgreSQL one is dropped afterwards)."""
    if backend == "sqlite":
        path = tmp_path / "mbhi.db"
        shutil.copyfile(request.getfixturevalue("sqlite_template"), path)
        yield f"sqlite:///{path}"
        return
    server = request.getfixturevalue("postgres_server_url")
    url = create_database(server, template=request.getfixturevalue("postgres_template"))
    yield url
    drop_database(server, url)


@pytest.fixture
def database(database_url) -> Database:
    db = Database(database_url)
    yield db
    db.dispose()


@pytest.fixture
def api(database, tmp_path) -> Api:
    app = create_app(database, tmp_path / "data")
    tokens, ids = {}, {}
    with database.session() as session:
        for name, role in [("admin", "admin"), ("researcher", "researcher"), ("overseer", "overseer"),
                           ("overseer2", "overseer")]:
            created = users.create_user(session, name, role)
            tokens[name], ids[name] = created.token, created.user.id
    with TestClient(app) as client:
        yield Api(client, database, tokens, ids)
