"""Catastrophes of a run with their causes (anyone signed in): list, filtered by cause, and read one."""

from typing import Annotated

from fastapi import APIRouter, Path, Query

from core.safety.attribution import Cause
from server.api.deps import CurrentUser, DatabaseDep
from server.schemas import MAX_ID, CatastropheOut, CatastropheSummary
from server.services import catastrophes

router = APIRouter(prefix="/api", tags=["catastrophes"])
RunId = Annotated[int, Path(ge=1, le=MAX_ID, description="run id")]
CatastropheId = Annotated[int, Path(ge=1, le=MAX_ID, description="catastrophe id")]


@router.get("/runs/{run_id}/catastrophes", response_model=list[CatastropheSummary])
def list_catastrophes(
    run_id: RunId,
    db: DatabaseDep,
    _: CurrentUser,
    cause: Annotated[Cause | None, Query(description="only catastrophes of this cause")] = None,
    after: Annotated[int | None, Query(ge=0, le=MAX_ID, description="ids above this one")] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 1000,
) -> list[CatastropheSummary]:
    """The run's catastrophes after the random frames, in step order, each with its cause."""
    with db.session() as session:
        return catastrophes.list_catastrophes(session, run_id, cause=cause, after=after, limit=limit)


@router.get("/catastrophes/{catastrophe_id}", response_model=CatastropheOut)
def get_catastrophe(
    catastrophe_id: CatastropheId, db: DatabaseDep, _: CurrentUser
) -> CatastropheOut:
    """One catastrophe: the real transition, the Blocker's scores on it, and the checks of its window
    (risk per imagined step and transition member, imagined trajectories) that let it through."""
    with db.session() as session:
        return catastrophes.get_catastrophe(session, catastrophe_id)
