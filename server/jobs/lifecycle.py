"""The life of a ``jobs`` row: queued -> running -> succeeded | failed | cancelled | interrupted.

Every function here is one short write transaction (a single UPDATE), so a worker never holds
SQLite's write lock while it computes. The updates made by a worker are guarded by its pid: once
the web process has declared a job dead or interrupted, a straggling worker cannot overwrite that.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import select, update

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


def claim(database: Database, job_id: int, pid: int) -> bool:
    """Move a queued job to running under ``pid``; False if it is no longer queued (e.g. cancelled)."""
    now = utcnow()
    with database.session() as session:
        result = session.execute(
            update(Job)
            .where(Job.id == job_id, Job.status == QUEUED, Job.cancel_requested.is_(False))
            .values(status=RUNNING, pid=pid, started_at=now, heartbeat_at=now, progress=0.0, error=None)
        )
        return result.rowcount == 1


def heartbeat(database: Database, job_id: int, pid: int) -> bool:
    """Stamp the heartbeat; returns whether a stop was requested (cancel) for this job."""
    with database.session() as session:
        session.execute(
            update(Job).where(Job.id == job_id, Job.pid == pid, Job.status == RUNNING).values(heartbeat_at=utcnow())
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
            update(Job).where(Job.id == job_id, Job.pid == pid, Job.status == RUNNING).values(**values)
        )
        return outcome.rowcount == 1


def end_active(database: Database, job_id: int, status: str, error: str) -> bool:
    """The supervisor's verdict on a worker that exited without finishing its job (failed, or
    interrupted when the server itself stopped it); False if the worker had already finished it."""
    with database.session() as session:
        outcome = session.execute(
            update(Job)
            .where(Job.id == job_id, Job.status.in_(ACTIVE))
            .values(status=status, finished_at=utcnow(), error=error)
        )
        return outcome.rowcount == 1


def mark_interrupted_after_restart(database: Database) -> list[int]:
    """At server start: every job left running by a previous server process becomes interrupted."""
    with database.session() as session:
        ids = list(session.execute(select(Job.id).where(Job.status == RUNNING)).scalars())
        if ids:
            session.execute(
                update(Job)
                .where(Job.id.in_(ids), Job.status == RUNNING)
                .values(
                    status=INTERRUPTED,
                    finished_at=utcnow(),
                    error="the server stopped while this job was running",
                )
            )
    return ids


def request_cancel(database: Database, job_id: int) -> None:
    """Raise the job's cancel flag; the worker's heartbeat sees it within a heartbeat period."""
    with database.session() as session:
        session.execute(update(Job).where(Job.id == job_id).values(cancel_requested=True))


def queued_job_ids(database: Database, limit: int) -> list[int]:
    """The oldest queued jobs, at most ``limit`` of them."""
    with database.session() as session:
        return list(
            session.execute(select(Job.id).where(Job.status == QUEUED).order_by(Job.id).limit(limit)).scalars()
        )
