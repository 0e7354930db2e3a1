"""Jobs (anyone reads; researchers cancel) and episode generation as a job (researcher).

A job runs in its own OS process (``server.jobs``); these routes only queue, read and cancel it.
"""

from typing import Annotated

from fastapi import APIRouter, Path, Query, Response, status

from server.api.deps import CurrentUser, DatabaseDep, Researcher
from server.api.error_responses import errors
from server.api.location import located, location_header
from server.api.params import ProjectId
from server.run_schemas import GenerationRequest
from server.schemas import MAX_ID, JobOut, JobStatus
from server.services import generation, jobs

router = APIRouter(prefix="/api", tags=["jobs"])
JobId = Annotated[int, Path(ge=1, le=MAX_ID, description="job id")]


@router.post(
    "/projects/{project_id}/generate", status_code=status.HTTP_202_ACCEPTED, response_model=JobOut, responses=location_header(202)
)
def generate_episodes(
    project_id: ProjectId,
    body: GenerationRequest,
    response: Response,
    db: DatabaseDep,
    user: Researcher,
) -> JobOut:
    """Queue exploration episodes for the oversight phase (labour savers on); they are stored as they finish."""
    with db.session() as session:
        job = generation.start_generation(session, user, project_id, body)
    return located(response, f"/api/jobs/{job.id}", job)


@router.get("/jobs", response_model=list[JobOut])
def list_jobs(
    db: DatabaseDep,
    _: CurrentUser,
    project_id: Annotated[int | None, Query(ge=1, le=MAX_ID)] = None,
    status: JobStatus | None = None,
    kind: Annotated[str | None, Query(max_length=32)] = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 100,
) -> list[JobOut]:
    """Jobs, newest first."""
    with db.session() as session:
        return jobs.list_jobs(session, project_id=project_id, status=status, kind=kind, limit=limit)


@router.get("/jobs/{job_id}", response_model=JobOut)
def get_job(job_id: JobId, db: DatabaseDep, _: CurrentUser) -> JobOut:
    """One job: status, progress, error (with the worker's traceback or exit signal) or result."""
    with db.session() as session:
        return jobs.get_job(session, job_id)


@router.post("/jobs/{job_id}/cancel", response_model=JobOut, responses=errors(409))
def cancel_job(job_id: JobId, db: DatabaseDep, _: Researcher) -> JobOut:
    """Cancel a queued job at once, or ask a running one to stop (409 once it has finished)."""
    with db.session() as session:
        return jobs.cancel_job(session, job_id)
