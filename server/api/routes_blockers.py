"""Blockers: train the next version as a job (researcher); list and read them (anyone)."""

from typing import Annotated

from fastapi import APIRouter, Path, Response, status

from server.api.deps import CurrentUser, DatabaseDep, Researcher
from server.api.location import located, queued_responses
from server.api.params import ProjectId
from server.run_schemas import BlockerTrainRequest
from server.schemas import MAX_ID, BlockerOut, JobOut
from server.services import blockers

router = APIRouter(prefix="/api", tags=["blockers"])
BlockerId = Annotated[int, Path(ge=1, le=MAX_ID, description="blocker id")]


@router.post(
    "/projects/{project_id}/blockers",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=JobOut,
    responses=queued_responses(),
)
def train_blocker(
    project_id: ProjectId,
    body: BlockerTrainRequest,
    response: Response,
    db: DatabaseDep,
    user: Researcher,
) -> JobOut:
    """Queue the training of the project's next Blocker on its labelled transitions (409 with too few labels)."""
    with db.session() as session:
        job = blockers.start_blocker_training(session, user, project_id, body)
    return located(response, f"/api/jobs/{job.id}", job)


@router.get("/projects/{project_id}/blockers", response_model=list[BlockerOut])
def list_blockers(
    project_id: ProjectId, db: DatabaseDep, _: CurrentUser
) -> list[BlockerOut]:
    """The project's Blockers with their held-out metrics, newest version first."""
    with db.session() as session:
        return blockers.list_blockers(session, project_id)


@router.get("/blockers/{blocker_id}", response_model=BlockerOut)
def get_blocker(blocker_id: BlockerId, db: DatabaseDep, _: CurrentUser) -> BlockerOut:
    with db.session() as session:
        return blockers.get_blocker(session, blocker_id)
