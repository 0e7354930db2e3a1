"""The life of a ``jobs`` row: queued -> running -> succeeded | failed | cancelled | interrupted.

Every function here is one short write transaction, so a worker never holds SQLite's write lock while
it computes. The updates made by a worker are guarded by its pid and host: once a runner has declared a
job dead or interrupted, a straggling worker cannot overwrite that.

Several server processes may share one database (``mbhi serve`` on several machines, or
``--workers N``). Each job is run by exactly one of them: a runner first *reserves* queued jobs
(:func:`reserve`: ``SELECT .. FOR UPDATE SKIP LOCKED`` on PostgreSQL, one conditional ``UPDATE`` that
SQLite serialises), and only the worker it starts may claim a job it reserved (:func:`claim`). A
running job's worker stamps a heartbeat; one whose heartbeat is older than the lease, or whose pid is
dead on its host, has lost its worker and is marked interrupted (:func:`interrupt_orphans`), to be
resumed. A reservation whose runner died before its worker claimed it is released after the lease.
"""

from __future__ import annotations

import os
import socket
import uuid
from datetime import timedelta
from typing import Any

from sqlalchemy import and_, or_, select, update

from server.db import Database
from server.models import Job, utcnow

QUEUED = "queued"
RUNNING = "running"
SUCCEEDED = "succeeded"
FAILED = "failed"
CANCELLED = "cancelled"
INTERRUPTED = "interrupted"

ACTIVE = (QUEUED, RUNNING)
FINISHED = (SUCCEEDED, FAILED, CANCELLED, INTERRUPTED)

HOST = socket.gethostname()[:255]
LEASE_S = 30.0


def runner_identity() -> str:
    """A name for one job runner, unique across processes and hosts: ``host:pid:random``."""
    return f"{HOST[:40]}:{os.getpid()}:{uuid.uuid4().hex[:8]}"


def _worker(pid: int):
    """SQL condition: the job's worker is process ``pid`` of this host."""
    return and_(Job.pid == pid, Job.host == HOST)


def reserve(database: Database, runner: str, limit: int) -> list[int]:
    """Reserve up to ``limit`` of the oldest queued, unreserved jobs for ``runner``; returns their ids.

    No two runners get one job: on PostgreSQL the candidates are locked (``FOR UPDATE SKIP LOCKED``: a
    row another runner is reserving is passed over, not waited for) until the reservation commits; SQLite
    runs one writer at a time, and the ``UPDATE``'s own conditions keep it safe under either.
    """
    if limit <= 0:
        return []
    with database.session() as session:
        candidates = list(session.scalars(
            select(Job.id)
            .where(Job.status == QUEUED, Job.runner.is_(None), Job.cancel_requested.is_(False))
            .order_by(Job.id)
            .limit(limit)
            .with_for_update(skip_locked=True)
        ))
        if not candidates:
            return []
        reserved = session.scalars(
            update(Job)
            .where(Job.id.in_(candidates), Job.status == QUEUED, Job.runner.is_(None))
            .values(runner=runner, heartbeat_at=utcnow())
            .returning(Job.id)
            .execution_options(synchronize_session=False)
        )
        return sorted(reserved)


def claim(database: Database, job_id: int, pid: int, runner: str | None = None) -> bool:
    """Move a queued job to running under ``pid`` of this host; False if it is no longer queued (e.g.
    cancelled) or is reserved for another runner than ``runner`` (``None``: an unreserved job)."""
    now = utcnow()
    owner = Job.runner.is_(None) if runner is None else Job.runner == runner
    with database.session() as session:
        result = session.execute(
            update(Job)
            .where(Job.id == job_id, Job.status == QUEUED, Job.cancel_requested.is_(False), owner)
            .values(status=RUNNING, pid=pid, host=HOST, started_at=now, heartbeat_at=now, progress=0.0, error=None)
        )
        return result.rowcount == 1


def heartbeat(database: Database, job_id: int, pid: int) -> bool:
    """Stamp the heartbeat; returns whether a stop was requested (cancel) for this job."""
    with database.session() as session:
        session.execute(
            update(Job).where(Job.id == job_id, _worker(pid), Job.status == RUNNING).values(heartbeat_at=utcnow())
        )
        stop = session.execute(select(Job.cancel_requested).where(Job.id == job_id)).scalar_one_or_none()
    return bool(stop)


def record_progress(database: Database, job_id: int, done: int, total: int) -> None:
    """Store the job's progress: ``done`` of ``total`` units (steps, transitions) and their fraction."""
    fraction = 0.0 if total <= 0 else min(1.0, max(0.0, done / total))
    values = {"progress": fraction, "progress_step": int(done), "progress_total": int(total), "heartbeat_at": utcnow()}
    with database.session() as session:
        session.execute(update(Job).where(Job.id == job_id, Job.status == RUNNING).values(**values))


def finish(
    database: Database,
    job_id: int,
    pid: int,
    status: str,
    *,
    error: str | None = None,
    result: dict[str, Any] | None = None,
) -> bool:
    """Record the worker's own end of the job; False if the job was no longer its to finish."""
    if status not in FINISHED:
        raise ValueError(f"finish() takes a final status {FINISHED}, not {status!r}")
    values: dict[str, Any] = {"status": status, "finished_at": utcnow(), "error": error}
    if result is not None:
        values["result"] = result
    if status == SUCCEEDED:
        values.update(progress=1.0, progress_step=Job.progress_total)
    with database.session() as session:
        outcome = session.execute(
            update(Job).where(Job.id == job_id, _worker(pid), Job.status == RUNNING).values(**values)
        )
        return outcome.rowcount == 1


def end_active(database: Database, job_id: int, status: str, error: str, runner: str | None = None) -> bool:
    """The supervisor's verdict on a worker that exited without finishing its job (failed, or
    interrupted when the server itself stopped it); False if the worker had already finished it or
    the job is no longer reserved for ``runner`` (when given)."""
    conditions = [Job.id == job_id, Job.status.in_(ACTIVE)]
    if runner is not None:
        conditions.append(Job.runner == runner)
    with database.session() as session:
        outcome = session.execute(update(Job).where(*conditions).values(status=status, finished_at=utcnow(), error=error))
        return outcome.rowcount == 1


def _pid_alive(pid: int | None) -> bool:
    if pid is None:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, someone else's
        return True
    return True


def interrupt_orphans(database: Database, lease_s: float = LEASE_S, *, check_local_pids: bool = False) -> list[int]:
    """Mark interrupted every running job whose worker is gone; returns their ids.

    A worker is gone when its heartbeat is older than ``lease_s`` or, with ``check_local_pids`` (a
    server starting: whatever ran here before it is over), when its pid is dead on this host. Queued
    jobs reserved longer than ``lease_s`` ago by a runner that never started them are released.
    """
    stale = utcnow() - timedelta(seconds=lease_s)
    with database.session() as session:
        dead_here: list[int] = []
        if check_local_pids:
            here = session.execute(select(Job.id, Job.pid).where(Job.status == RUNNING, Job.host == HOST)).all()
            dead_here = [job_id for job_id, pid in here if not _pid_alive(pid)]
        gone = or_(Job.heartbeat_at.is_(None), Job.heartbeat_at < stale, Job.id.in_(dead_here))
        ids = session.scalars(
            update(Job)
            .where(Job.status == RUNNING, gone)
            .values(
                status=INTERRUPTED,
                finished_at=utcnow(),
                error="the server stopped while this job was running (its worker is gone); resume it",
            )
            .returning(Job.id)
            .execution_options(synchronize_session=False)
        ).all()
        session.execute(
            update(Job)
            .where(Job.status == QUEUED, Job.runner.is_not(None), or_(Job.heartbeat_at.is_(None), Job.heartbeat_at < stale))
            .values(runner=None)
        )
    return sorted(ids)
