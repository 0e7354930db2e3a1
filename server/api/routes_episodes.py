"""Episodes and transitions, keyset-paginated (anyone with a token)."""

from typing import Annotated

from fastapi import APIRouter, Depends, Query

from server.api.params import After, EpisodeId, Limit, ProjectId
from server.auth import current_user, get_database
from server.db import Database
from server.schemas import MAX_ID, EpisodeOut, EpisodeSummary, Page, TransitionOut, UserOut
from server.services import episodes

router = APIRouter(prefix="/api", tags=["episodes"])


@router.get("/projects/{project_id}/episodes", response_model=Page[EpisodeSummary])
def list_episodes(
    project_id: ProjectId,
    after: After = None,
    limit: Limit = 100,
    run_id: Annotated[int | None, Query(ge=1, le=MAX_ID)] = None,
    db: Database = Depends(get_database),
    _: UserOut = Depends(current_user),
) -> Page[EpisodeSummary]:
    with db.session() as session:
        return episodes.list_episodes(session, project_id, after=after, limit=limit, run_id=run_id)


@router.get("/projects/{project_id}/transitions", response_model=Page[TransitionOut])
def list_transitions(
    project_id: ProjectId,
    after: After = None,
    limit: Limit = 100,
    episode_id: Annotated[int | None, Query(ge=1, le=MAX_ID)] = None,
    db: Database = Depends(get_database),
    user: UserOut = Depends(current_user),
) -> Page[TransitionOut]:
    """Transitions with the caller's own labels and the latest Blocker's probability."""
    with db.session() as session:
        return episodes.list_transitions(session, project_id, user, after=after, limit=limit, episode_id=episode_id)


@router.get("/episodes/{episode_id}", response_model=EpisodeOut)
def get_episode(
    episode_id: EpisodeId, db: Database = Depends(get_database), user: UserOut = Depends(current_user)
) -> EpisodeOut:
    with db.session() as session:
        return episodes.get_episode(session, episode_id, user)
