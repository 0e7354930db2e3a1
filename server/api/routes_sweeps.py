"""Sweeps: launch a grid of training runs, cancel and resume it (researcher); its status and its runs'
(anyone). Its runs are the project's runs (``/api/projects/{id}/runs``, ``/api/runs/{id}``)."""

from typing import Annotated

from fastapi import APIRouter, Path, Request, Response, status

from server.api.deps import CurrentUser, DatabaseDep, Researcher
from server.api.error_responses import errors
from server.api.location import located, queued_responses
from server.api.params import ProjectId
from server.run_schemas import SweepDetail, SweepLaunch, SweepOut
from server.schemas import MAX_ID
from server.services import sweeps

router = APIRouter(prefix="/api", tags=["sweeps"])
SweepId = Annotated[int, Path(ge=1, le=MAX_ID, description="sweep id")]


@router.post(
    "/projects/{project_id}/sweeps", status_code=status.HTTP_202_ACCEPTED, response_model=SweepDetail, responses=queued_responses()
)
def launch_sweep(
    project_id: ProjectId,
    body: SweepLaunch,
    request: Request,
    response: Response,
    db: DatabaseDep,
    user: Researcher,
) -> SweepDetail:
    """Queue one run per algo, variant and seed; every run's config is checked first (422 naming the run,
    409 for mbhi or hirl without a Blocker) and nothing is stored for a refused sweep."""
    with db.session() as session:
        sweep = sweeps.launch_sweep(session, user, project_id, body, request.app.state.data_dir)
    return located(response, f"/api/sweeps/{sweep.id}", sweep)


@router.get("/projects/{project_id}/sweeps", response_model=list[SweepOut])
def list_sweeps(
    project_id: ProjectId, db: DatabaseDep, _: CurrentUser
) -> list[SweepOut]:
    """The project's sweeps, newest first, with their runs counted by status."""
    with db.session() as session:
        return sweeps.list_sweeps(session, project_id)


@router.get("/sweeps/{sweep_id}", response_model=SweepDetail)
def get_sweep(
    sweep_id: SweepId, db: DatabaseDep, _: CurrentUser
) -> SweepDetail:
    """A sweep: its request, its status and each run's name, status, progress and summary."""
    with db.session() as session:
        return sweeps.get_sweep(session, sweep_id)


@router.post("/sweeps/{sweep_id}/cancel", response_model=SweepDetail, responses=errors(409))
def cancel_sweep(
    sweep_id: SweepId, db: DatabaseDep, _: Researcher
) -> SweepDetail:
    """Cancel its queued runs and stop its running ones (they checkpoint first); 409 when none is left."""
    with db.session() as session:
        return sweeps.cancel_sweep(session, sweep_id)


@router.post("/sweeps/{sweep_id}/resume", status_code=status.HTTP_202_ACCEPTED, response_model=SweepDetail, responses=queued_responses())
def resume_sweep(
    sweep_id: SweepId, response: Response, db: DatabaseDep, user: Researcher
) -> SweepDetail:
    """Resume its cancelled, interrupted and failed runs from their checkpoints; 409 when none is."""
    with db.session() as session:
        sweep = sweeps.resume_sweep(session, user, sweep_id)
    return located(response, f"/api/sweeps/{sweep.id}", sweep)
