"""Episodes and their transitions: validated storage of ``(s, a, s', r, d)`` and paginated reads."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from sqlalchemy import insert, select
from sqlalchemy.orm import Session

from server.db import chunks
from server.errors import InvalidInputError, NotFoundError
from server.models import BlockerScore, Episode, Label, Project, Transition
from server.schemas import EpisodeOut, EpisodeSummary, Page, TransitionOut, UserOut
from server.services import scores
from server.services.labels import put_labels
from server.services.paging import keyset_page
from server.services.projects import project_row

ARRAY_KEYS = ("s", "a", "s_next", "r", "d")
MAX_PAGE = 1000


def validate_arrays(
    project: Project,
    data: Mapping[str, np.ndarray],
    loc: tuple[str | int, ...] = ("body",),
    one_episode: bool = True,
) -> dict[str, np.ndarray]:
    """Check one batch of transitions against the project's env and return it as typed arrays.

    ``data`` holds ``s (N, obs)``, ``a (N, act)``, ``s_next (N, obs)``, ``r (N,)``, ``d (N,)`` and
    optionally ``c (N,)``, ``t (N,)`` (docs/interfaces.md). Shapes must match the env's spaces and every
    number must be finite; within ``one_episode`` no step ``t`` may repeat.

    Raises:
        InvalidInputError: naming the first key that is missing, mis-shaped or not finite.
    """
    missing = [k for k in ARRAY_KEYS if k not in data]
    if missing:
        raise InvalidInputError((*loc, missing[0]), "field required")
    n = len(np.asarray(data["r"]).reshape(-1))
    widths = {"s": project.obs_dim, "a": project.act_dim, "s_next": project.obs_dim}
    out: dict[str, np.ndarray] = {}
    for key, width in widths.items():
        try:
            array = np.asarray(data[key], dtype=np.float32)
        except (TypeError, ValueError) as exc:
            raise InvalidInputError((*loc, key), f"not an array of numbers ({exc})") from None
        if array.shape != (n, width):
            raise InvalidInputError(
                (*loc, key),
                f"shape {tuple(array.shape)} does not match {project.env_id}'s ({n}, {width})",
            )
        out[key] = array
    for key in ("r", "d", "c", "t"):
        if key not in data:
            continue
        array = np.asarray(data[key])
        if array.shape != (n,):
            raise InvalidInputError((*loc, key), f"shape {tuple(array.shape)} should be ({n},)")
        if key == "r":
            try:
                out[key] = array.astype(np.float32)
            except (TypeError, ValueError):
                raise InvalidInputError((*loc, key), "not numbers") from None
        elif key == "t":
            if array.dtype.kind not in "iu" or (n and array.min() < 0):
                raise InvalidInputError((*loc, key), "steps must be non-negative integers")
            out[key] = array.astype(np.int64)
        else:
            if array.dtype.kind not in "biuf" or not np.isin(array, (0, 1)).all():
                raise InvalidInputError((*loc, key), "must be booleans")
            out[key] = array.astype(bool)
    for key in ("s", "a", "s_next", "r"):
        if not np.isfinite(out[key]).all():
            raise InvalidInputError((*loc, key), "contains NaN or infinity")
    if one_episode and "t" in out and len(np.unique(out["t"])) != n:
        raise InvalidInputError((*loc, "t"), "steps repeat within an episode")
    return out


def add_episode(
    session: Session,
    project_id: int,
    data: Mapping[str, np.ndarray],
    *,
    index: int = 0,
    source: str = "generated",
    seed: int | None = None,
    run_id: int | None = None,
    labeller: UserOut | None = None,
    label_source: str = "oracle",
) -> EpisodeSummary:
    """Store one episode (the NPZ keys of docs/interfaces.md for its transitions).

    When ``labeller`` is given and ``data`` has ``c``, those become that labeller's labels (e.g. the
    explicit-constraint oracle, or the labels of an imported log).

    Raises:
        NotFoundError: unknown project.  InvalidInputError: arrays wrong for the project's env.
    """
    project = project_row(session, project_id)
    arrays = validate_arrays(project, data)
    n = len(arrays["r"])
    if n == 0:
        raise InvalidInputError(("body", "r"), "an episode needs at least one transition")
    steps = arrays.get("t", np.arange(n))
    episode = Episode(project_id=project.id, run_id=run_id, index=index, source=source, seed=seed, length=n)
    session.add(episode)
    session.flush()
    rows = [
        {
            "project_id": project.id,
            "episode_id": episode.id,
            "t": int(steps[i]),
            "s": arrays["s"][i],
            "a": arrays["a"][i],
            "s_next": arrays["s_next"][i],
            "r": float(arrays["r"][i]),
            "d": bool(arrays["d"][i]),
        }
        for i in range(n)
    ]
    ids = list(session.scalars(insert(Transition).returning(Transition.id, sort_by_parameter_order=True), rows))
    if labeller is not None and "c" in arrays:
        put_labels(session, labeller, list(zip(ids, arrays["c"].tolist())), source=label_source)
    return _summary(episode, project.env_id)


def _summary(episode: Episode, env_id: str) -> EpisodeSummary:
    return EpisodeSummary(
        id=episode.id,
        project_id=episode.project_id,
        run_id=episode.run_id,
        env_id=env_id,
        index=episode.index,
        source=episode.source,
        seed=episode.seed,
        length=episode.length,
        created_at=episode.created_at,
    )


def transition_out(row: Transition, label: bool | None = None, blocker_p: float | None = None) -> TransitionOut:
    """The API view of a stored transition."""
    return TransitionOut(
        id=row.id,
        episode_id=row.episode_id,
        t=row.t,
        s=row.s.tolist(),
        a=row.a.tolist(),
        s_next=row.s_next.tolist(),
        r=row.r,
        d=row.d,
        label=label,
        blocker_p=blocker_p,
    )


def transitions_out(
    session: Session, project_id: int, rows: Sequence[Transition], user: UserOut | None
) -> list[TransitionOut]:
    """API views of ``rows`` with ``user``'s labels and the probabilities of the Blocker the queue ranks
    by (``scores.ranking_blocker``: a new one once it has scored every transition)."""
    ids = [r.id for r in rows]
    labels: dict[int, bool] = {}
    probs: dict[int, float] = {}
    blocker = scores.ranking_blocker(session, project_id)
    for part in chunks(ids):
        if user is not None:
            labels.update(
                session.execute(
                    select(Label.transition_id, Label.catastrophe).where(
                        Label.user_id == user.id, Label.transition_id.in_(part)
                    )
                ).all()
            )
        if blocker is not None:
            probs.update(
                session.execute(
                    select(BlockerScore.transition_id, BlockerScore.p).where(
                        BlockerScore.blocker_id == blocker.id, BlockerScore.transition_id.in_(part)
                    )
                ).all()
            )
    return [transition_out(r, labels.get(r.id), probs.get(r.id)) for r in rows]


def episode_row(session: Session, episode_id: int) -> Episode:
    episode = session.get(Episode, episode_id)
    if episode is None:
        raise NotFoundError("episode", episode_id)
    return episode


def get_episode(session: Session, episode_id: int, user: UserOut | None = None) -> EpisodeOut:
    """An episode with all its transitions, ``user``'s labels and Blocker probabilities.

    Raises:
        NotFoundError: unknown episode.
    """
    episode = episode_row(session, episode_id)
    project = project_row(session, episode.project_id)
    rows = list(session.scalars(select(Transition).where(Transition.episode_id == episode.id).order_by(Transition.t)))
    return EpisodeOut(
        **_summary(episode, project.env_id).model_dump(),
        transitions=transitions_out(session, project.id, rows, user),
    )


def list_episodes(
    session: Session, project_id: int, after: int | None = None, limit: int = 100, run_id: int | None = None
) -> Page[EpisodeSummary]:
    """Episodes of a project in id order, ``limit`` (at most 1000) after id ``after``."""
    project = project_row(session, project_id)
    query = select(Episode).where(Episode.project_id == project.id)
    if run_id is not None:
        query = query.where(Episode.run_id == run_id)
    return keyset_page(
        session, query, Episode.id, after=after, limit=limit, max_limit=MAX_PAGE,
        items=lambda rows: [_summary(e, project.env_id) for e in rows],
    )


def list_transitions(
    session: Session,
    project_id: int,
    user: UserOut | None = None,
    after: int | None = None,
    limit: int = 100,
    episode_id: int | None = None,
) -> Page[TransitionOut]:
    """Transitions of a project (or one of its episodes) in id order, keyset-paginated."""
    project = project_row(session, project_id)
    query = select(Transition).where(Transition.project_id == project.id)
    if episode_id is not None:
        query = query.where(Transition.episode_id == episode_id)
    return keyset_page(
        session, query, Transition.id, after=after, limit=limit, max_limit=MAX_PAGE,
        items=lambda rows: transitions_out(session, project.id, rows, user),
    )

