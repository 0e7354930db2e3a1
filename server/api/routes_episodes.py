"""Episodes and transitions, keyset-paginated (anyone with a token)."""

from typing import Annotated

from fastapi import APIRouter, Query

from server.api.deps import CurrentUser, DatabaseDep
from server.api.params import After, EpisodeId, Limit, ProjectId
from server.schemas import MAX_ID, EpisodeOut, EpisodeSummary, Page, TransitionOut
from server.services import episodes

router = APIRouter(prefix="/api", tags=["episodes"])


@router.get("/projects/{project_id}/episodes", response_model=Page[EpisodeSummary])
def list_episodes(
    project_id: ProjectId,
    db: DatabaseDep,
    _: CurrentUser,
    after: After = None,
    limit: Limit = 100,
    run_id: Annotated[int | None, Query(ge=1, le=MAX_ID)] = None,
) -> Page[EpisodeSummary]:
    with db.session() as session:
        return episodes.list_episodes(session, project_id, after=after, limit=limit, run_id=run_id)


@router.get("/projects/{project_id}/transitions", response_model=Page[TransitionOut])
def list_transitions(
    project_id: ProjectId,
    db: DatabaseDep,
    user: CurrentUser,
    after: After = None,
    limit: Limit = 100,
    episode_id: Annotated[int | None, Query(ge=1, le=MAX_ID)] = None,
) -> Page[TransitionOut]:
    """Transitions with the caller's own labels and the latest Blocker's probability."""
    with db.session() as session:
        return episodes.list_transitions(session, project_id, user, after=after, limit=limit, episode_id=episode_id)


@router.get("/episodes/{episode_id}", response_model=EpisodeOut)
def get_episode(
    episode_id: EpisodeId, db: DatabaseDep, user: CurrentUser
) -> EpisodeOut:
    with db.session() as session:
        return episodes.get_episode(session, episode_id, user)
