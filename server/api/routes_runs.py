"""Training runs: launch, cancel, resume, give a running mbhi or hirl run a new Blocker (researcher); status,
metrics, live episode, the Blockers a run checked with and a server-sent event stream of progress (anyone).
Each run trains in its own job process (``server.jobs``)."""

from collections.abc import AsyncIterator
from typing import Annotated

import anyio
from fastapi import APIRouter, Depends, Path, Query, Request, Response, status
from fastapi.sse import EventSourceResponse, ServerSentEvent

from server.api.deps import CurrentUser, DatabaseDep, Researcher
from server.api.error_responses import errors
from server.api.location import located, queued_responses
from server.api.params import ProjectId
from server.db_outage import is_outage
from server.jobs import lifecycle
from server.run_schemas import BlockerSwap, BlockerTrainRequest, RunBlockerOut, RunDetail, RunEvent, RunLaunch
from server.schemas import MAX_ID, EpisodeOut, JobOut, RunMetricOut, RunOut
from server.services import run_blockers, runs

router = APIRouter(prefix="/api", tags=["runs"])
RunId = Annotated[int, Path(ge=1, le=MAX_ID, description="run id")]
EVENT_POLL_S = 0.5


@router.post("/projects/{project_id}/runs", status_code=status.HTTP_202_ACCEPTED, response_model=RunDetail, responses=queued_responses())
def launch_run(
    project_id: ProjectId,
    body: RunLaunch,
    request: Request,
    response: Response,
    db: DatabaseDep,
    user: Researcher,
) -> RunDetail:
    """Queue a training run (mbhi and hirl use the project's latest Blocker; 409 without one)."""
    with db.session() as session:
        run = runs.launch_run(session, user, project_id, body, request.app.state.data_dir)
    return located(response, f"/api/runs/{run.id}", run)


@router.get("/projects/{project_id}/runs", response_model=list[RunOut])
def list_runs(project_id: ProjectId, db: DatabaseDep, _: CurrentUser) -> list[RunOut]:
    with db.session() as session:
        return runs.list_runs(session, project_id)


@router.get("/runs/{run_id}", response_model=RunDetail)
def get_run(run_id: RunId, db: DatabaseDep, _: CurrentUser) -> RunDetail:
    """A run: its config, status, progress, error, last checkpoint and summary."""
    with db.session() as session:
        return runs.get_run(session, run_id)


@router.post("/runs/{run_id}/cancel", response_model=RunDetail, responses=errors(409))
def cancel_run(run_id: RunId, db: DatabaseDep, _: Researcher) -> RunDetail:
    """Ask the run to stop; it checkpoints and ends cancelled (resumable). 409 once it has ended."""
    with db.session() as session:
        return runs.cancel_run(session, run_id)


@router.post("/runs/{run_id}/resume", status_code=status.HTTP_202_ACCEPTED, response_model=RunDetail, responses=queued_responses())
def resume_run(
    run_id: RunId, response: Response, db: DatabaseDep, user: Researcher
) -> RunDetail:
    """Continue a cancelled, interrupted or failed run from its last checkpoint (409 otherwise)."""
    with db.session() as session:
        run = runs.resume_run(session, user, run_id)
    return located(response, f"/api/runs/{run.id}", run)


@router.post("/runs/{run_id}/blocker", response_model=RunDetail, responses=errors(409))
def swap_blocker(
    run_id: RunId, body: BlockerSwap, db: DatabaseDep, _: Researcher
) -> RunDetail:
    """Give an mbhi or hirl run another Blocker of its environment: its job checks with it from its next
    step on, without restarting (409 for another algorithm or a finished run; 422 for a Blocker of another
    environment or other widths)."""
    with db.session() as session:
        run_blockers.swap_blocker(session, run_id, body.blocker_id)
        return runs.get_run(session, run_id)


@router.post(
    "/runs/{run_id}/blocker/retrain", status_code=status.HTTP_202_ACCEPTED, response_model=JobOut,
    responses=queued_responses(),
)
def retrain_blocker(
    run_id: RunId,
    body: BlockerTrainRequest,
    response: Response,
    db: DatabaseDep,
    user: Researcher,
) -> JobOut:
    """Train a new Blocker on the project's labels as a job (as the run's current one was trained, but for
    the fields given); the run takes it up at its next check once the job succeeds (409 as for a swap,
    while another retraining of the run is under way, or with too few labels)."""
    with db.session() as session:
        job = run_blockers.retrain_blocker(session, user, run_id, body)
    return located(response, f"/api/jobs/{job.id}", job)


@router.get("/runs/{run_id}/blockers", response_model=list[RunBlockerOut])
def run_blockers_in_use(
    run_id: RunId, db: DatabaseDep, _: CurrentUser
) -> list[RunBlockerOut]:
    """The Blockers the run checked with, from which env step (its first at step 0, then each it took up)."""
    with db.session() as session:
        return run_blockers.blockers_in_use(session, run_id)


@router.get("/runs/{run_id}/metrics", response_model=list[RunMetricOut])
def run_metrics(
    run_id: RunId,
    db: DatabaseDep,
    _: CurrentUser,
    after_step: Annotated[int | None, Query(ge=0, le=MAX_ID, description="only rows after this env step")] = None,
    limit: Annotated[int, Query(ge=1, le=runs.MAX_METRICS_PAGE)] = 1000,
) -> list[RunMetricOut]:
    """The run's metrics rows (one per episode: return, success, catastrophes, interceptions, lambda)."""
    with db.session() as session:
        return runs.run_metrics(session, run_id, after_step=after_step, limit=limit)


@router.get(
    "/runs/{run_id}/latest-episode",
    response_model=EpisodeOut,
    responses={204: {"description": "no episode has finished yet"}},
)
def latest_episode(run_id: RunId, db: DatabaseDep, _: CurrentUser):
    """The run's latest finished training episode (the live watch)."""
    with db.session() as session:
        episode = runs.latest_episode(session, run_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT) if episode is None else episode


def first_event(run_id: RunId, db: DatabaseDep) -> RunEvent:
    """The run's progress now; as a dependency, an unknown run is a 404 before the stream starts."""
    with db.session() as session:
        return runs.run_event(session, run_id)


@router.get("/runs/{run_id}/events", response_class=EventSourceResponse)
async def run_events(
    run_id: RunId,
    event: Annotated[RunEvent, Depends(first_event)],
    db: DatabaseDep,
    _: CurrentUser,
) -> AsyncIterator[ServerSentEvent]:
    """Server-sent events of the run's progress: a ``progress`` event whenever it changes, then one
    ``end`` event when the run's job has finished (succeeded, failed, cancelled or interrupted)."""

    def read() -> RunEvent:
        with db.session() as session:
            return runs.run_event(session, run_id)

    last = None
    while True:
        if event != last:
            finished = event.status in lifecycle.FINISHED
            yield ServerSentEvent(data=event, event="end" if finished else "progress", id=str(event.step))
            if finished:
                return
            last = event
        await anyio.sleep(EVENT_POLL_S)
        try:
            event = await anyio.to_thread.run_sync(read)
        except Exception as error:  # the database away: the stream waits for it (logged once, by its tracker)
            if not is_outage(error):
                raise
