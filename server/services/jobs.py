"""Jobs: background work (episode generation, Blocker training, training runs) as rows of ``jobs``.

This is the one place that starts a job: :func:`enqueue` inserts a ``queued`` row, and the web
process's :class:`server.jobs.runner.JobRunner` starts a worker process for it (whoever enqueued it:
a REST route, the viser view or the demo). A job's own process moves it on (``server.jobs.lifecycle``).
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from server.errors import ConflictError, NotFoundError
from server.jobs import lifecycle
from server.models import Job, utcnow
from server.schemas import JobOut, UserOut

MAX_PAGE = 500


def enqueue(
    session: Session,
    kind: str,
    config: dict[str, Any],
    *,
    project_id: int | None = None,
    seed: int | None = None,
    user: UserOut | None = None,
) -> Job:
    """Insert a queued job (flushed, so it has its id); the runner starts it once this commits."""
    job = Job(
        kind=kind,
        config=config,
        project_id=project_id,
        seed=seed,
        status=lifecycle.QUEUED,
        created_by=user.id if user is not None else None,
    )
    session.add(job)
    session.flush()
    return job


def job_row(session: Session, job_id: int) -> Job:
    """The ``jobs`` row; raises NotFoundError for an unknown id."""
    job = session.get(Job, job_id)
    if job is None:
        raise NotFoundError("job", job_id)
    return job


def get_job(session: Session, job_id: int) -> JobOut:
    """One job: its status, progress, error or result."""
    return JobOut.model_validate(job_row(session, job_id))


def list_jobs(
    session: Session,
    *,
    project_id: int | None = None,
    status: str | None = None,
    kind: str | None = None,
    limit: int = 100,
) -> list[JobOut]:
    """Jobs, newest first, optionally of one project, status or kind (at most 500)."""
    query = select(Job)
    if project_id is not None:
        query = query.where(Job.project_id == project_id)
    if status is not None:
        query = query.where(Job.status == status)
    if kind is not None:
        query = query.where(Job.kind == kind)
    rows = session.scalars(query.order_by(Job.id.desc()).limit(max(1, min(limit, MAX_PAGE))))
    return [JobOut.model_validate(row) for row in rows]


def cancel_job(session: Session, job_id: int) -> JobOut:
    """Cancel a job: a queued job ends at once; a running one is asked to stop (its worker sees the
    flag at its next heartbeat, a training run checkpoints first) and ends ``cancelled``.

    Raises:
        NotFoundError: unknown id.  ConflictError: the job has already finished.
    """
    job = job_row(session, job_id)
    if job.status in lifecycle.FINISHED:
        raise ConflictError(f"job {job_id} has already finished ({job.status}); there is nothing to cancel")
    # The flag first: if the worker claims the job between these two statements, it still sees it.
    session.execute(update(Job).where(Job.id == job_id).values(cancel_requested=True))
    session.execute(
        update(Job)
        .where(Job.id == job_id, Job.status == lifecycle.QUEUED)
        .values(status=lifecycle.CANCELLED, finished_at=utcnow())
    )
    session.flush()
    session.refresh(job)
    return JobOut.model_validate(job)
