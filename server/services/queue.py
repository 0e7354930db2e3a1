"""The labelling queue: what an overseer should label next, each item held by a soft lock.

Before a project has a Blocker the queue serves its transitions in episode order. Once one exists it
serves the transitions the Blocker ensemble (Eq. 7) is least sure of first: ranked by the members'
disagreement (the std of their probabilities), the active-learning choice that makes each human label
count; transitions the Blocker has not scored yet follow in episode order. The Blocker is the newest
one that has scored every transition (``server.services.scores.ranking_blocker``): while a new one
re-ranks, chunk by chunk in its job, the queue serves the previous ranking, whole, and needs no lock
the re-rank holds; a request scores only the transitions stored since its Blocker was ranked. An item
shown to one overseer is locked for ``lock_seconds`` so that another overseer is not shown it
meanwhile; labelling it releases the lock, and an abandoned lock simply expires.

Two overseers asking at once, whichever server process they reach, are never given one transition.
On SQLite the choice is serialised by its first write (one writer at a time). On PostgreSQL the
candidates are read ``FOR NO KEY UPDATE SKIP LOCKED``: a transition another request is choosing at
that moment is passed over, not waited for, and labels (whose foreign key only takes a key-share
lock) are never held up; expired locks are left for the upsert to take over rather than deleted,
since a delete there could deadlock with another request's upsert. ``next_episode`` takes a
transaction-level advisory lock on the project instead, as it locks whole episodes. Should a candidate
still be taken between choosing and locking it (a request whose read began just before another's lock
committed sees the transition as open; its upsert then refuses it), the queue chooses again among the
transitions it has not yet seen, until it holds ``n`` or none is left. (It used to give up after four
such rounds: with eight overseers asking at once on PostgreSQL, one lost all four and was answered an
empty list with thousands of transitions open, seen by ``mbhi bench`` in CI.)

An overseer's own live locks are read first and without row locks: another request may be holding a
row lock on one of them (it read the transition as open just before this overseer's lock committed,
and the upsert then refused it), and ``SKIP LOCKED`` would pass it over, so that asking again would not
give back the items already held.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import timedelta
from types import SimpleNamespace

from sqlalchemy import and_, bindparam, delete, exists, func, select
from sqlalchemy.orm import Session

from server.errors import NotFoundError
from server.models import Blocker, BlockerScore, Episode, Label, Project, QueueLock, Transition, utcnow
from server.schemas import EpisodeOut, QueueItem, UserOut
from server.services import scores
from server.services.episodes import get_episode, transition_out
from server.services.interceptions import REVIEW_SOURCE
from server.services.labels import release_locks
from server.services.projects import project_row
from server.upsert_many import upsert_many

LOCK_SECONDS = 300.0
MAX_ITEMS = 500
ADVISORY_LOCK_CLASS = 0x4D424849  # "MBHI": the first key of the queue's advisory locks, the project id the second


def _serialise_on_sqlite(session: Session, project_id: int) -> None:
    """On SQLite, drop the project's expired locks: that first write takes the write lock, so that the
    rest of the request's choice runs alone (see the module docstring)."""
    if session.get_bind().dialect.name == "sqlite":
        _expire(session, project_id)


def _one_episode_request_at_a_time(session: Session, project_id: int) -> None:
    """Serialise this project's episode requests until the transaction ends (see the module docstring)."""
    if session.get_bind().dialect.name == "postgresql":
        session.execute(select(func.pg_advisory_xact_lock(ADVISORY_LOCK_CLASS, project_id)))
    _serialise_on_sqlite(session, project_id)


def _open(transition_id):
    """SQL condition: the asking user (``:user_id``) has not labelled the transition and no one else
    holds a live lock on it (at ``:now``).

    "Not labelled" is ``NOT IN`` the user's labels, not ``NOT EXISTS``: both databases then collect the
    user's labelled ids once (a hashed subplan, an ephemeral index) and walk the transitions in order
    until they have enough. As an anti-join, PostgreSQL with a labels table grown faster than its
    statistics scanned every label for every transition passed (docs/decisions.md, "Figures behind the
    code's choices").
    """
    user = bindparam("user_id")
    labelled = select(Label.transition_id).where(Label.user_id == user)
    locked = exists().where(
        QueueLock.transition_id == transition_id, QueueLock.user_id != user, QueueLock.expires_at > bindparam("now")
    )
    return and_(transition_id.not_in(labelled), ~locked)


# The queue's reads, built once with bound parameters: a request then spends no time building and
# hashing SQL expressions. Whole transitions are read with the choice, so the answer needs no further query.
_ROW = (Transition.id, Transition.episode_id, Transition.t, Transition.s, Transition.a, Transition.s_next,
        Transition.r, Transition.d)
_NOT_SEEN = Transition.id.not_in(bindparam("exclude", expanding=True))
_CHOOSING = {"skip_locked": True, "key_share": True, "of": Transition}  # PostgreSQL; SQLite ignores it
_SCORED = (
    select(*_ROW, BlockerScore.disagreement, BlockerScore.p)
    .join(BlockerScore, BlockerScore.transition_id == Transition.id)
    .where(BlockerScore.blocker_id == bindparam("blocker_id"), _open(Transition.id), _NOT_SEEN)
    .order_by(BlockerScore.disagreement.desc(), BlockerScore.transition_id)
    .limit(bindparam("k"))
    .with_for_update(**_CHOOSING)
)
_SCORED_UP_TO = select(func.max(BlockerScore.transition_id)).where(BlockerScore.blocker_id == bindparam("blocker_id"))
_UNSCORED = (
    select(*_ROW)
    .where(Transition.project_id == bindparam("project_id"), _open(Transition.id), _NOT_SEEN)
    .order_by(Transition.episode_id, Transition.t)
    .limit(bindparam("k"))
    .with_for_update(**_CHOOSING)
)
# The asking user's own live locks on transitions they have not labelled, scored ones first: what asking
# again gives back.
_HELD = (
    select(*_ROW, BlockerScore.disagreement, BlockerScore.p)
    .join(QueueLock, QueueLock.transition_id == Transition.id)
    .outerjoin(
        BlockerScore,
        and_(BlockerScore.transition_id == Transition.id, BlockerScore.blocker_id == bindparam("blocker_id")),
    )
    .where(
        QueueLock.project_id == bindparam("project_id"),
        QueueLock.user_id == bindparam("user_id"),
        QueueLock.expires_at > bindparam("now"),
        Transition.id.not_in(select(Label.transition_id).where(Label.user_id == bindparam("user_id"))),
    )
    .order_by(BlockerScore.disagreement.desc().nulls_last(), Transition.id)
    .limit(bindparam("k"))
)
# Past the Blocker's scores only: a separate statement, since ``id > :after`` alone would lead SQLite to
# scan by id and sort, rather than walk the (project, episode, t) index.
_UNSCORED_AFTER = _UNSCORED.where(Transition.id > bindparam("after"))


def _lock_unless_held_live(insert):
    """The upsert that takes (or renews) a lock row unless someone else holds it live at ``:now``.
    Its ``RETURNING`` names the rows inserted or taken over: those now held."""
    return insert.on_conflict_do_update(
        index_elements=[QueueLock.transition_id],
        set_={"user_id": insert.excluded.user_id, "expires_at": insert.excluded.expires_at},
        where=(QueueLock.user_id == insert.excluded.user_id) | (QueueLock.expires_at <= bindparam("now")),
    ).returning(QueueLock.transition_id)


def _lock(session: Session, user: UserOut, project_id: int, ids: list[int], until) -> set[int]:
    """Take (or renew) the locks on ``ids`` not held live by someone else; returns the ids now held."""
    if not ids:
        return set()
    held = upsert_many(
        session.connection(), QueueLock.__table__, _lock_unless_held_live,
        varying={"transition_id": sorted(ids)},  # in id order, so that two requests lock rows in one order
        shared={"project_id": project_id, "user_id": user.id, "expires_at": until},
        params={"now": utcnow()},
    )
    return set(held.scalars())


_EXPIRED = delete(QueueLock).where(QueueLock.project_id == bindparam("project_id"), QueueLock.expires_at <= bindparam("now"))


def _expire(session: Session, project_id: int) -> None:
    session.connection().execute(_EXPIRED, {"project_id": project_id, "now": utcnow()})


@dataclass
class _Candidate:
    """An open transition (a row of ``_ROW``) with the latest Blocker's verdict on it (``None``: unscored)."""

    row: SimpleNamespace  # the columns of ``_ROW`` (a Row's own ``t`` is its tuple, not the column)
    disagreement: float | None = None
    p: float | None = None

    @classmethod
    def of(cls, row) -> _Candidate:
        """The candidate of a result row of ``_ROW`` (with the Blocker's ``disagreement`` and ``p`` where
        the statement read them; ``None`` where the transition is unscored)."""
        values = row._asdict()  # a dict: a missing key is no KeyError raised and caught, as RowMapping.get's is
        disagreement, p = values.get("disagreement"), values.get("p")
        return cls(SimpleNamespace(**values), None if disagreement is None else float(disagreement),
                   None if p is None else float(p))

    def queue_order(self) -> tuple:
        """Scored transitions by disagreement first, then the unscored ones in episode order."""
        if self.disagreement is None:
            return (1, self.row.episode_id, self.row.t)
        return (0, -self.disagreement, self.row.id)


def _held(session: Session, user: UserOut, project_id: int, blocker, k: int) -> list[_Candidate]:
    """Up to ``k`` of the transitions ``user`` already holds live locks on, in the queue's order."""
    params = {"user_id": user.id, "project_id": project_id, "now": utcnow(), "k": k,
              "blocker_id": None if blocker is None else blocker.id}
    return [_Candidate.of(row) for row in session.connection().execute(_HELD, params)]


def _candidates(
    session: Session, user: UserOut, project_id: int, blocker, k: int, exclude: set[int]
) -> list[_Candidate]:
    """Up to ``k`` open transitions not in ``exclude``, best first: by ``blocker``'s disagreement, then
    the ones it has not scored in episode order."""
    connection = session.connection()
    params = {"user_id": user.id, "now": utcnow(), "exclude": sorted(exclude), "k": k}
    out: list[_Candidate] = []
    after = None
    if blocker is not None:
        out = [_Candidate.of(row) for row in connection.execute(_SCORED, {**params, "blocker_id": blocker.id})]
        after = connection.scalar(_SCORED_UP_TO, {"blocker_id": blocker.id})
    if len(out) < k:
        unscored = _UNSCORED if after is None else _UNSCORED_AFTER
        rows = connection.execute(unscored, {**params, "project_id": project_id, "after": after, "k": k - len(out)})
        out += [_Candidate.of(row) for row in rows]
    return out


# The project (to refuse an unknown one) and the id of the Blocker its queue ranks by, in one statement.
_PROJECT_AND_BLOCKER = select(Project.id, scores.ranking_blocker_id(Project.id).label("blocker_id")).where(
    Project.id == bindparam("project_id")
)


def next_items(
    session: Session, user: UserOut, project_id: int, n: int = 10, lock_seconds: float = LOCK_SECONDS
) -> list[QueueItem]:
    """The next (at most ``n``, at most 500) transitions for ``user`` to label, locked for them.

    Asking again before labelling returns the same items first (the user's own live locks, renewed). The
    transitions are read with the choice itself (none is labelled by ``user``: that is what makes it
    open), so the answer needs no further query once the locks are committed.
    Raises NotFoundError for an unknown project.
    """
    n = max(1, min(n, MAX_ITEMS))
    found = session.connection().execute(_PROJECT_AND_BLOCKER, {"project_id": project_id}).first()
    if found is None:
        raise NotFoundError("project", project_id)
    blocker = None if found.blocker_id is None else session.get(Blocker, found.blocker_id)
    if blocker is not None and blocker.ranked_at is not None:  # a first Blocker still scoring is its job's to score
        scores.score_pending(session, project_id, blocker=blocker)
    _serialise_on_sqlite(session, project_id)
    until = utcnow() + timedelta(seconds=lock_seconds)
    held = _held(session, user, project_id, blocker, n)
    renewed = _lock(session, user, project_id, [c.row.id for c in held], until)
    chosen = [c for c in held if c.row.id in renewed]  # one may have expired and been taken just now
    seen = {c.row.id for c in held}
    while len(chosen) < n:  # should candidates be taken between read and write, choose again
        candidates = _candidates(session, user, project_id, blocker, n - len(chosen), seen)
        if not candidates:  # every open transition seen: the queue is done for now
            break
        taken = _lock(session, user, project_id, [c.row.id for c in candidates], until)
        chosen += [c for c in candidates if c.row.id in taken]
        seen |= {c.row.id for c in candidates}
    session.commit()  # the choice is made: the row locks (PostgreSQL) or the write lock (SQLite) go
    chosen.sort(key=_Candidate.queue_order)
    return [
        QueueItem(
            transition=transition_out(c.row, blocker_p=c.p), episode_id=c.row.episode_id,
            disagreement=c.disagreement, locked_until=until,
        )
        for c in chosen
    ]


def next_episode(
    session: Session, user: UserOut, project_id: int, lock_seconds: float = LOCK_SECONDS
) -> EpisodeOut | None:
    """The first episode (in id order) with transitions ``user`` has not labelled and no transition
    locked by another overseer; its open transitions are locked for ``user``. ``None`` when done.
    An interception review's one-transition episode is the reviewer's verdict, not work for others."""
    project_row(session, project_id)
    _one_episode_request_at_a_time(session, project_id)
    until = utcnow() + timedelta(seconds=lock_seconds)
    skipped: list[int] = []
    while True:  # another overseer may take part of the episode between read and write: the next one
        now = utcnow()
        has_open = exists().where(
            Transition.episode_id == Episode.id,
            ~exists().where(Label.transition_id == Transition.id, Label.user_id == user.id),
        )
        taken = exists().where(
            QueueLock.transition_id == Transition.id,
            Transition.episode_id == Episode.id,
            QueueLock.user_id != user.id,
            QueueLock.expires_at > now,
        )
        query = select(Episode.id).where(
            Episode.project_id == project_id, Episode.source != REVIEW_SOURCE, has_open, ~taken
        )
        if skipped:
            query = query.where(Episode.id.not_in(skipped))
        episode_id = session.scalar(query.order_by(Episode.id).limit(1))
        if episode_id is None:
            return None
        open_ids = list(
            session.scalars(
                select(Transition.id).where(
                    Transition.episode_id == episode_id,
                    ~exists().where(Label.transition_id == Transition.id, Label.user_id == user.id),
                )
            )
        )
        held = _lock(session, user, project_id, open_ids, until)
        if held == set(open_ids):
            return get_episode(session, episode_id, user)
        release_locks(session, user, sorted(held))
        skipped.append(episode_id)
