"""Labels: one per labeller and transition (idempotent upserts), undo, progress, and the project's
label policy, which turns the labels of a transition into its ``c`` (any / majority / one labeller)."""

from __future__ import annotations

from collections.abc import Sequence

from sqlalchemy import bindparam, case, delete, func, select
from sqlalchemy.orm import Session

from server.db import chunks
from server.errors import NotFoundError
from server.models import BlockerScore, Label, QueueLock, Transition, User, utcnow
from server.schemas import LabelOut, Progress, UserOut
from server.services import scores
from server.services.projects import project_row
from server.upsert_many import upsert_many


def put_label(
    session: Session, user: UserOut, transition_id: int, catastrophe: bool, source: str = "human"
) -> LabelOut:
    """Set ``user``'s label of one transition; putting the same label again changes nothing but its
    time. Releases the user's queue lock on it. Raises NotFoundError for an unknown transition."""
    return put_labels(session, user, [(transition_id, catastrophe)], source=source)[0]


def put_labels(
    session: Session, user: UserOut, items: Sequence[tuple[int, bool]], source: str = "human"
) -> list[LabelOut]:
    """Set many of ``user``'s labels in one statement (a later duplicate id in ``items`` wins).

    Returns the stored labels in the order of first appearance. Raises NotFoundError naming the first
    unknown transition id; then nothing is written.
    """
    latest: dict[int, bool] = {}
    for transition_id, catastrophe in items:
        latest[int(transition_id)] = bool(catastrophe)
    if not latest:
        return []
    ids = list(latest)
    session.flush()  # the statements below go through Core, which does not flush the caller's pending rows
    connection = session.connection()
    known = {tid for part in chunks(ids) for tid in connection.scalars(_KNOWN, {"ids": part})}
    for transition_id in ids:
        if transition_id not in known:
            raise NotFoundError("transition", transition_id)
    now = utcnow()
    # Core, not the ORM: one upsert statement, rows straight into the schema
    stored = upsert_many(
        connection, Label.__table__, _on_conflict_update,
        varying={"transition_id": ids, "catastrophe": list(latest.values())},
        shared={"user_id": user.id, "source": source, "created_at": now, "updated_at": now},
    )
    rows = {row.transition_id: row for row in stored}
    release_locks(session, user, ids)
    return [LabelOut.model_validate(rows[tid]) for tid in ids]


# The statements of every labelling request, built once with bound parameters, so that a request spends
# no time building and hashing them (docs/decisions.md, "Figures behind the code's choices").
_KNOWN = select(Transition.id).where(Transition.id.in_(bindparam("ids", expanding=True)))
_RELEASE = delete(QueueLock).where(QueueLock.user_id == bindparam("user_id"), QueueLock.transition_id.in_(bindparam("ids", expanding=True)))


def _on_conflict_update(insert):
    """``INSERT .. ON CONFLICT (transition, user) DO UPDATE`` of labels, returning the stored rows."""
    table = Label.__table__
    return insert.on_conflict_do_update(
        index_elements=[table.c.transition_id, table.c.user_id],
        set_={
            "catastrophe": insert.excluded.catastrophe,
            "source": insert.excluded.source,
            "updated_at": insert.excluded.updated_at,
        },
    ).returning(*table.c)


def release_locks(session: Session, user: UserOut, ids: Sequence[int]) -> None:
    """Drop ``user``'s queue locks on the transitions ``ids`` (labelled now, or not wanted after all)."""
    session.flush()  # as in put_labels: Core does not flush
    connection = session.connection()
    for part in chunks(ids):
        connection.execute(_RELEASE, {"user_id": user.id, "ids": list(part)})


def delete_label(session: Session, user: UserOut, transition_id: int) -> LabelOut:
    """Remove ``user``'s label of a transition. Raises NotFoundError when there is none."""
    label = session.scalar(select(Label).where(Label.user_id == user.id, Label.transition_id == transition_id))
    if label is None:
        raise NotFoundError("label of transition", transition_id)
    out = LabelOut.model_validate(label)
    session.delete(label)
    return out


def undo_last(session: Session, user: UserOut, project_id: int) -> LabelOut | None:
    """Remove ``user``'s most recently set label in the project and return it (``None`` if none)."""
    project_row(session, project_id)
    label = session.scalar(
        select(Label)
        .join(Transition, Transition.id == Label.transition_id)
        .where(Label.user_id == user.id, Transition.project_id == project_id)
        .order_by(Label.updated_at.desc(), Label.id.desc())
        .limit(1)
    )
    if label is None:
        return None
    out = LabelOut.model_validate(label)
    session.delete(label)
    return out


def list_labels(session: Session, transition_id: int) -> list[LabelOut]:
    """Every labeller's label of one transition. Raises NotFoundError for an unknown transition."""
    if session.get(Transition, transition_id) is None:
        raise NotFoundError("transition", transition_id)
    rows = session.scalars(select(Label).where(Label.transition_id == transition_id).order_by(Label.id))
    return [LabelOut.model_validate(r) for r in rows]


def progress(session: Session, user: UserOut, project_id: int) -> Progress:
    """How many of the project's transitions ``user`` has labelled, of how many, and how often the
    Blocker the queue ranks by (``p >= threshold``, from its metrics, 0.5 if absent) agrees with those labels."""
    project_row(session, project_id)
    total = session.scalar(select(func.count()).select_from(Transition).where(Transition.project_id == project_id))
    mine = (
        select(Label.transition_id, Label.catastrophe)
        .join(Transition, Transition.id == Label.transition_id)
        .where(Label.user_id == user.id, Transition.project_id == project_id)
        .subquery()
    )
    labelled = session.scalar(select(func.count()).select_from(mine))
    agreement = None
    blocker = scores.ranking_blocker(session, project_id)  # the one whose scores are all there
    if blocker is not None:
        threshold = float(blocker.metrics.get("threshold", 0.5))
        agree = case(((BlockerScore.p >= threshold) == mine.c.catastrophe, 1), else_=0)
        n, hits = session.execute(
            select(func.count(), func.sum(agree))
            .select_from(mine)
            .join(BlockerScore, BlockerScore.transition_id == mine.c.transition_id)
            .where(BlockerScore.blocker_id == blocker.id)
        ).one()
        agreement = float(hits) / n if n else None
    return Progress(labelled=labelled or 0, total=total or 0, blocker_agreement=agreement)


def _counted(query, project):
    """``query`` (over ``Label``) narrowed to the labels the project's policy counts: every labeller's, or
    the named labeller's only."""
    if project.label_policy["kind"] == "labeller":
        query = query.join(User, User.id == Label.user_id).where(User.name == project.label_policy["labeller"])
    return query


def resolved(
    session: Session, project_id: int, after: int | None = None, limit: int = 1000, episode_id: int | None = None
) -> list[tuple[int, bool]]:
    """``(transition_id, c)`` for the project's labelled transitions in id order after ``after`` (of one
    episode only with ``episode_id``): the project's label policy applied to their labels ("any": some
    labeller flagged it; "majority": at least half did; "labeller": that labeller's label)."""
    project = project_row(session, project_id)
    policy = project.label_policy
    flagged = func.sum(case((Label.catastrophe, 1), else_=0))
    query = _counted(
        select(Label.transition_id, func.count(), flagged)
        .join(Transition, Transition.id == Label.transition_id)
        .where(Transition.project_id == project_id),
        project,
    )
    if episode_id is not None:
        query = query.where(Transition.episode_id == episode_id)
    if after is not None:
        query = query.where(Label.transition_id > after)
    rows = session.execute(query.group_by(Label.transition_id).order_by(Label.transition_id).limit(limit)).all()
    if policy["kind"] == "majority":
        return [(tid, 2 * int(f) >= int(n)) for tid, n, f in rows]
    return [(tid, int(f) > 0) for tid, n, f in rows]


def labelled_episodes(session: Session, project_id: int, after: int | None = None, limit: int = 1000) -> list[int]:
    """Ids of the project's episodes (ascending, above ``after``) that hold at least one transition
    labelled by the project's policy, i.e. one that :func:`resolved` returns."""
    project = project_row(session, project_id)
    query = _counted(
        select(Transition.episode_id)
        .join(Label, Label.transition_id == Transition.id)
        .where(Transition.project_id == project_id),
        project,
    )
    if after is not None:
        query = query.where(Transition.episode_id > after)
    return list(session.scalars(query.distinct().order_by(Transition.episode_id).limit(limit)))


def label_counts(session: Session, episode_id: int) -> dict[int, tuple[int, int]]:
    """Every labeller's labels of one episode's transitions, whatever the policy:
    ``transition_id -> (labels, labels flagging a catastrophe)``; unlabelled transitions are absent."""
    flagged = func.sum(case((Label.catastrophe, 1), else_=0))
    rows = session.execute(
        select(Label.transition_id, func.count(), flagged)
        .join(Transition, Transition.id == Label.transition_id)
        .where(Transition.episode_id == episode_id)
        .group_by(Label.transition_id)
    ).all()
    return {int(tid): (int(n), int(f)) for tid, n, f in rows}
