"""Interceptions of a run: list (filtered by step range, outcome, review), read one with its imagined
rollouts and MPC plan (anyone), and review one (overseer) - a label the next Blocker learns from."""

from typing import Annotated

from fastapi import APIRouter, Path, Query

from server.api.deps import CurrentUser, DatabaseDep, Overseer
from server.run_schemas import ReviewIn
from server.schemas import MAX_ID, InterceptionOut, InterceptionSummary, LabelOut
from server.services import interceptions
from server.services.interceptions import Outcome

router = APIRouter(prefix="/api", tags=["interceptions"])
RunId = Annotated[int, Path(ge=1, le=MAX_ID, description="run id")]
InterceptionId = Annotated[int, Path(ge=1, le=MAX_ID, description="interception id")]
Step = Annotated[int | None, Query(ge=0, le=MAX_ID)]


@router.get("/runs/{run_id}/interceptions", response_model=list[InterceptionSummary])
def list_interceptions(
    run_id: RunId,
    db: DatabaseDep,
    _: CurrentUser,
    step_min: Step = None,
    step_max: Step = None,
    outcome: Annotated[Outcome | None, Query(description="whether a catastrophe followed within C steps")] = None,
    reviewed: bool | None = None,
    after: Annotated[int | None, Query(ge=0, le=MAX_ID, description="ids above this one")] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 1000,
) -> list[InterceptionSummary]:
    """The run's interceptions in step order."""
    with db.session() as session:
        return interceptions.list_interceptions(
            session, run_id, step_min=step_min, step_max=step_max, outcome=outcome, reviewed=reviewed,
            after=after, limit=limit,
        )


@router.get("/interceptions/{interception_id}", response_model=InterceptionOut)
def get_interception(
    interception_id: InterceptionId, db: DatabaseDep, _: CurrentUser
) -> InterceptionOut:
    """One interception: imagined states per transition member and their risk (Eq. 11), the MPC plan
    (Algorithm 1), the executed action and whether a catastrophe followed."""
    with db.session() as session:
        return interceptions.get_interception(session, interception_id)


@router.post("/interceptions/{interception_id}/review", response_model=LabelOut)
def review_interception(
    interception_id: InterceptionId,
    body: ReviewIn,
    db: DatabaseDep,
    user: Overseer,
) -> LabelOut:
    """Confirm the interception (the blocked transition is labelled a catastrophe) or mark it a false
    alarm (labelled safe); the project's next Blocker trains on that label."""
    with db.session() as session:
        return interceptions.review(session, user, interception_id, body.verdict)
