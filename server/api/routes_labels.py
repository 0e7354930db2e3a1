"""Labels (overseer): one, a batch, remove, undo; progress and a transition's labels (anyone).

Each write commits before the response is sent, so a 2xx means the label is on disk. Setting labels runs
in one worker thread (``server.api.one_thread``): overseers call it in a loop.
"""

from fastapi import APIRouter, Response, status

from server.api.deps import BearerCredentials, CurrentUser, DatabaseDep, Overseer
from server.api.error_responses import errors
from server.api.one_thread import OneThread
from server.api.params import ProjectId, TransitionId
from server.schemas import LabelBatch, LabelIn, LabelOut, Progress
from server.services import labels

router = APIRouter(prefix="/api", tags=["labels"])
_one = OneThread(LabelOut, "overseer")
_many = OneThread(list[LabelOut], "overseer")


@router.put("/transitions/{transition_id}/label", response_model=LabelOut)
async def put_label(
    transition_id: TransitionId,
    body: LabelIn,
    db: DatabaseDep,
    credentials: BearerCredentials,
) -> Response:
    """Set the caller's label of a transition (idempotent)."""
    return await _one(db, credentials, lambda session, user: labels.put_label(session, user, transition_id, body.catastrophe))


@router.delete("/transitions/{transition_id}/label", response_model=LabelOut)
def delete_label(
    transition_id: TransitionId, db: DatabaseDep, user: Overseer
) -> LabelOut:
    with db.session() as session:
        return labels.delete_label(session, user, transition_id)


@router.get("/transitions/{transition_id}/labels", response_model=list[LabelOut])
def list_labels(
    transition_id: TransitionId, db: DatabaseDep, _: CurrentUser
) -> list[LabelOut]:
    """Every labeller's label of a transition."""
    with db.session() as session:
        return labels.list_labels(session, transition_id)


@router.post("/labels", response_model=list[LabelOut], responses=errors(404))
async def put_labels(
    body: LabelBatch, db: DatabaseDep, credentials: BearerCredentials
) -> Response:
    """Set many of the caller's labels at once (all or nothing; 404 names an unknown transition)."""
    items = [(i.transition_id, i.catastrophe) for i in body.labels]
    return await _many(db, credentials, lambda session, user: labels.put_labels(session, user, items))


@router.post("/projects/{project_id}/labels/undo", response_model=LabelOut, responses={204: {"description": "nothing to undo"}})
def undo_last(project_id: ProjectId, db: DatabaseDep, user: Overseer):
    """Remove the caller's most recent label in the project and return it (204 when there is none)."""
    with db.session() as session:
        label = labels.undo_last(session, user, project_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT) if label is None else label


@router.get("/projects/{project_id}/progress", response_model=Progress)
def progress(project_id: ProjectId, db: DatabaseDep, user: CurrentUser) -> Progress:
    with db.session() as session:
        return labels.progress(session, user, project_id)
