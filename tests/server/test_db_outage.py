"""The database goes away: every route answers 503 with the JSON error body, Retry-After and the cause
(password masked), /api/health says so, and the log says it once as the outage starts and once as it ends.

Real parts: a PostgreSQL server of the test's own, stopped and started (``restartable_postgres``); an
SQLite file locked by another process past the busy timeout; an SQLite file whose folder went away.
"""

from __future__ import annotations

import logging
import time
from datetime import timedelta

import pytest
from fastapi.routing import APIRoute
from fastapi.testclient import TestClient
from sqlalchemy import text
from sqlalchemy.exc import OperationalError

from restartable_postgres import RestartablePostgres
from server.api import routers
from server.app import create_app
from server.db import Database
from server.db_outage import RETRY_AFTER_S, UNAVAILABLE, Fault
from server.jobs import lifecycle
from server.jobs.runner import JobRunner
from server.models import Job
from server.services import users

OUTAGE_LOGGERS = ("server", "uvicorn", "labeling_ui")


@pytest.fixture(scope="module")
def postgres(postgres_programs):
    """A PostgreSQL server of this module's own, which its tests stop and start."""
    server = RestartablePostgres(postgres_programs)
    server.start()
    yield server
    server.destroy()


def _admin_token(database: Database) -> str:
    with database.session() as session:
        return users.create_user(session, "admin", "admin").token


def _log_lines(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name.split(".")[0] in OUTAGE_LOGGERS and r.levelno >= logging.WARNING]


def _call(client: TestClient, route: APIRoute, method: str):
    path = route.path
    for name in route.param_convertors:
        path = path.replace("{" + name + "}", "1")
    body = {} if method in ("POST", "PUT", "PATCH") else None
    return client.request(method, path, json=body)


def test_every_route_answers_503_while_postgres_is_down(postgres, tmp_path, caplog):
    database = Database(postgres.url())
    app = create_app(database, tmp_path / "data")
    token = _admin_token(database)
    caplog.set_level(logging.INFO)
    with TestClient(app, headers={"Authorization": f"Bearer {token}"}) as client:
        assert client.get("/api/health").status_code == 200
        assert client.get("/api/projects").status_code == 200
        postgres.stop("fast")
        try:
            routes = [r for router in routers() for r in router.routes if isinstance(r, APIRoute)]
            answers = {(method, r.path): _call(client, r, method) for r in routes for method in sorted(r.methods)}
            health = client.get("/api/health")
        finally:
            postgres.start()
        back = client.get("/api/projects")
    database.dispose()

    assert len(answers) > 40
    unavailable = {key: a for key, a in answers.items() if a.status_code == 503}
    # a route that takes a body refuses {} before it asks the database (422 naming the fields)
    assert all(a.status_code in (503, 422) for a in answers.values()), {k: a.status_code for k, a in answers.items()}
    assert len(unavailable) >= len(answers) // 2
    for answer in answers.values():
        assert answer.headers["content-type"] == "application/json" and "detail" in answer.json()
    for answer in unavailable.values():
        assert answer.headers["retry-after"] == str(RETRY_AFTER_S)
        detail = answer.json()["detail"]
        assert "unavailable" in detail and "127.0.0.1" in detail and postgres.password not in detail, detail
    assert health.status_code == 503 and health.headers["retry-after"] == str(RETRY_AFTER_S)
    assert health.json()["status"] == "database unavailable" and postgres.password not in health.text
    assert back.status_code == 200

    lines = _log_lines(caplog)
    assert len(lines) == 2, lines
    assert "unavailable" in lines[0] and "is back" in lines[1] and all(postgres.password not in line for line in lines)


def test_a_session_the_shutdown_has_not_reached_yet_does_not_end_an_outage(postgres, caplog):
    """A server shutting down ends its sessions one by one: after one was ended, another that still answers
    is not the database back; a statement on a connection opened since is."""
    database = Database(postgres.url())
    caplog.set_level(logging.INFO)
    ended, still = database.engine.connect(), database.engine.connect()
    with database.engine.connect() as admin:
        backend = ended.execute(text("SELECT pg_backend_pid()")).scalar()
        still.execute(text("SELECT 1"))
        admin.execute(text(f"SELECT pg_terminate_backend({backend})"))
    with pytest.raises(OperationalError, match="terminating connection due to administrator command"):
        ended.execute(text("SELECT 1"))
    assert database.outage.down
    still.execute(text("SELECT 1"))
    assert database.outage.down
    with database.engine.connect() as fresh:
        fresh.execute(text("SELECT 1"))
    assert not database.outage.down
    ended.close()
    still.close()
    database.dispose()
    assert len(_log_lines(caplog)) == 2


def _sqlite_app(tmp_path, busy_timeout_ms: int = 200):
    path = tmp_path / "mbhi.db"
    database = Database(f"sqlite:///{path}", busy_timeout_ms=busy_timeout_ms)
    app = create_app(database, tmp_path / "data")
    with database.session() as session:
        researcher = users.create_user(session, "researcher", "researcher").token
    return path, database, app, researcher


def test_sqlite_locked_by_another_process_answers_503_and_resumes(tmp_path, caplog, sqlite_write_lock):
    path, database, app, researcher = _sqlite_app(tmp_path)
    caplog.set_level(logging.INFO)
    with TestClient(app, headers={"Authorization": f"Bearer {researcher}"}) as client:
        with sqlite_write_lock(path):
            refused = [client.post("/api/projects", json={"name": f"p{i}", "env_id": "mbhi/PuckWorld-L-v0"}) for i in range(3)]
            read = client.get("/api/projects")  # WAL: readers are not blocked by a writer
        created = client.post("/api/projects", json={"name": "after", "env_id": "mbhi/PuckWorld-L-v0"})
        listed = client.get("/api/projects").json()
    database.dispose()

    for answer in refused:
        assert answer.status_code == 503 and answer.headers["retry-after"] == str(RETRY_AFTER_S)
        assert "database is locked" in answer.json()["detail"]
    assert read.status_code == 200
    assert created.status_code == 201 and [p["name"] for p in listed] == ["after"]  # nothing half-written
    lines = _log_lines(caplog)
    assert len(lines) == 2 and "database is locked" in lines[0] and "is back" in lines[1], lines


def test_sqlite_file_unreadable_health_says_down(tmp_path, caplog):
    folder = tmp_path / "db"
    folder.mkdir()
    database = Database(f"sqlite:///{folder / 'mbhi.db'}", busy_timeout_ms=200)
    app = create_app(database, tmp_path / "data")
    caplog.set_level(logging.INFO)
    with TestClient(app) as client:
        assert client.get("/api/health").status_code == 200
        folder.rename(tmp_path / "moved")  # the volume went away: connections opened now cannot open the file
        database.engine.dispose()
        down = client.get("/api/health")
        (tmp_path / "moved").rename(folder)
        up = client.get("/api/health")
    database.dispose()
    assert down.status_code == 503 and down.json()["status"] == "database unavailable"
    assert "unable to open database file" in down.json()["detail"]
    assert up.status_code == 200 and up.json()["status"] == "ok"
    assert len(_log_lines(caplog)) == 2


def test_runner_keeps_a_live_job_through_an_outage(tmp_path):
    """A heartbeat older than the lease because the database was away does not interrupt the job, for a
    lease after the database is back; a worker silent for a lease after that has lost its job."""
    database = Database(f"sqlite:///{tmp_path / 'mbhi.db'}")
    database.upgrade()
    with database.session() as session:
        job = Job(kind="generate_episodes", config={}, status=lifecycle.RUNNING, pid=1, host="elsewhere",
                  heartbeat_at=lifecycle.utcnow() - timedelta(seconds=60))
        session.add(job)
        session.flush()
        job_id = job.id
    runner = JobRunner(database, tmp_path / "data", lease_s=3.0)
    database.outage.failed(Fault(UNAVAILABLE, "connection refused"))
    runner._recover_orphans()
    database.outage.succeeded()
    runner._next_recovery = 0.0
    runner._recover_orphans()
    with database.session() as session:
        assert session.get(Job, job_id).status == lifecycle.RUNNING
    database.outage.recovered_at = time.monotonic() - 3.5  # a whole lease since the database came back
    runner._next_recovery = 0.0
    runner._recover_orphans()
    with database.session() as session:
        assert session.get(Job, job_id).status == lifecycle.INTERRUPTED
    database.dispose()

