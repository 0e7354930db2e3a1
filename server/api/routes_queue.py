"""The labelling queue (overseer): next transitions or next episode, each soft-locked for the caller.

Taking queue items runs in one worker thread (``server.api.one_thread``): overseers call it in a loop."""

from typing import Annotated

from fastapi import APIRouter, Query, Response, status

from server.api.deps import BearerCredentials, DatabaseDep, Overseer
from server.api.one_thread import OneThread
from server.api.params import ProjectId
from server.schemas import EpisodeOut, QueueItem
from server.services import queue

router = APIRouter(prefix="/api/projects/{project_id}/queue", tags=["queue"])
_items = OneThread(list[QueueItem], "overseer")  # the labelling loop's route: one worker thread
LockSeconds = Annotated[float, Query(gt=0, le=86_400, description="how long the items stay held for the caller")]


@router.post("", response_model=list[QueueItem])
async def next_items(
    project_id: ProjectId,
    db: DatabaseDep,
    credentials: BearerCredentials,
    n: Annotated[int, Query(ge=1, le=queue.MAX_ITEMS)] = 10,
    lock_seconds: LockSeconds = queue.LOCK_SECONDS,
) -> Response:
    """The next transitions to label: by Blocker disagreement once a Blocker exists, else episode order."""
    return await _items(db, credentials, lambda session, user: queue.next_items(session, user, project_id, n, lock_seconds))


@router.post("/episode", response_model=EpisodeOut, responses={204: {"description": "nothing left to label"}})
def next_episode(
    project_id: ProjectId,
    db: DatabaseDep,
    user: Overseer,
    lock_seconds: LockSeconds = queue.LOCK_SECONDS,
):
    """The next episode with transitions the caller has not labelled (204 when there is none)."""
    with db.session() as session:
        episode = queue.next_episode(session, user, project_id, lock_seconds)
    return Response(status_code=status.HTTP_204_NO_CONTENT) if episode is None else episode
