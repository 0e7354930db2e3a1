"""The Blockers of a project and their output on the project's transitions.

Scores are the Blocker ensemble's (Eq. 7) mean probability of catastrophe ``p`` and the members'
disagreement (the standard deviation of their probabilities). They are stored per Blocker version in
``blocker_scores``, so the labelling queue ranks by disagreement with an index scan instead of running
the network on every request, and episode views show ``blocker_p`` for free.

A new Blocker re-ranks the queue: :func:`rerank` (the Blocker training job's last step) scores every
transition in chunks of :data:`SCORE_CHUNK`, each chunk its own transaction, and only then marks the
Blocker ``ranked_at``. Until then the queue and the views go on with the previous ranked Blocker
(:func:`ranking_blocker`), whole: no request waits for the re-rank, none holds more than one chunk's
write, and no overseer is shown a ranking half by one Blocker and half by another (before, the queue
switched to the new Blocker at once and served its few scored transitions, then the rest in episode
order, and every queue request scored a chunk itself while it held SQLite's write lock). Transitions
stored after a Blocker is ranked are scored on the queue's requests, a chunk at most each.
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable
from functools import lru_cache

import numpy as np
from sqlalchemy import ColumnElement, func, select, update
from sqlalchemy.orm import Session

from server.models import Blocker, BlockerScore, Transition, utcnow
from server.upsert_many import upsert_many

SCORE_CHUNK = 4096
log = logging.getLogger(__name__)
_load_lock = threading.Lock()


def latest_blocker(session: Session, project_id: int) -> Blocker | None:
    """The project's Blocker of the highest version, or ``None`` before one is trained."""
    return session.scalar(
        select(Blocker).where(Blocker.project_id == project_id).order_by(Blocker.version.desc()).limit(1)
    )


def ranking_blocker_id(project_id: int | ColumnElement) -> ColumnElement:
    """SQL for the id of the Blocker the labelling queue of ``project_id`` (a value, or a column to
    correlate with) ranks by: the newest one ranked (:func:`rerank` done); before any is, the newest one
    (a project's first Blocker has no earlier ranking to serve meanwhile, and ranks what it has scored so
    far). NULL before one is trained."""
    newest = select(Blocker.id).where(Blocker.project_id == project_id).order_by(Blocker.version.desc()).limit(1)
    return func.coalesce(newest.where(Blocker.ranked_at.is_not(None)).scalar_subquery(), newest.scalar_subquery())


def ranking_blocker(session: Session, project_id: int) -> Blocker | None:
    """The Blocker the labelling queue ranks by (:func:`ranking_blocker_id`); ``None`` before one is trained."""
    blocker_id = session.scalar(select(ranking_blocker_id(project_id)))
    return None if blocker_id is None else session.get(Blocker, blocker_id)


@lru_cache(maxsize=4)
def _load(path: str, mtime_ns: int):
    from core.models.blocker import BlockerEnsemble

    model = BlockerEnsemble.load(path)
    model.eval()
    return model


def load_blocker(path: str):
    """``core.models.blocker.BlockerEnsemble.load(path)``, cached while the file is unchanged."""
    with _load_lock:
        return _load(path, os.stat(path).st_mtime_ns)


def member_probabilities(blocker, s: np.ndarray, a: np.ndarray, s_next: np.ndarray) -> np.ndarray:
    """``(E_B, N)`` probabilities of catastrophe from every member of the Blocker ensemble (Eq. 7)."""
    import torch

    with torch.inference_mode():
        out = blocker(torch.from_numpy(s), torch.from_numpy(a), torch.from_numpy(s_next))
    return out.detach().cpu().numpy().astype(np.float64)


def _keep_existing(insert):
    """A score already stored for the Blocker and transition stays (another request wrote it first)."""
    return insert.on_conflict_do_nothing()


def _pending(session: Session, project_id: int, blocker_id: int, max_rows: int) -> list:
    """Up to ``max_rows`` of the project's transitions (id, s, a, s_next) the Blocker has not scored.

    Transitions are scored in id order (new transitions always get larger ids), so "not scored" is
    "id above the largest scored id"."""
    last = session.scalar(select(func.max(BlockerScore.transition_id)).where(BlockerScore.blocker_id == blocker_id))
    query = select(Transition.id, Transition.s, Transition.a, Transition.s_next).where(
        Transition.project_id == project_id
    )
    if last is not None:
        query = query.where(Transition.id > last)
    return session.execute(query.order_by(Transition.id).limit(max_rows)).all()


def _store(session: Session, blocker_id: int, rows: list, model) -> int:
    """Score ``rows`` (of :func:`_pending`) with ``model`` and store them for the Blocker; returns how many."""
    probs = member_probabilities(
        model,
        np.stack([r.s for r in rows]),
        np.stack([r.a for r in rows]),
        np.stack([r.s_next for r in rows]),
    )
    mean, spread = probs.mean(axis=0), probs.std(axis=0)
    session.flush()  # the upsert goes through Core, which does not flush the caller's pending rows
    upsert_many(
        session.connection(), BlockerScore.__table__, _keep_existing,
        varying={"transition_id": [r.id for r in rows], "p": mean.tolist(), "disagreement": spread.tolist()},
        shared={"blocker_id": blocker_id},
    )
    return len(rows)


def score_pending(session: Session, project_id: int, max_rows: int = SCORE_CHUNK, *, blocker: Blocker | None = None) -> int:
    """Score up to ``max_rows`` of the project's transitions that ``blocker`` (the one the queue ranks
    by, :func:`ranking_blocker`, if None) has not scored yet: those stored since it was ranked.

    Returns how many were scored (0 without a Blocker, or when its file cannot be loaded: then the queue
    serves what is scored and then episode order, and a warning is logged).
    """
    blocker = blocker or ranking_blocker(session, project_id)
    if blocker is None:
        return 0
    rows = _pending(session, project_id, blocker.id, max_rows)
    if not rows:
        return 0
    try:
        model = load_blocker(blocker.path)
    except (OSError, ValueError, RuntimeError) as exc:  # a lost or broken file must not stop labelling
        log.warning("cannot load Blocker %s v%s from %s: %s", blocker.id, blocker.version, blocker.path, exc)
        return 0
    return _store(session, blocker.id, rows, model)


def rerank(database, blocker_id: int, chunk: int = SCORE_CHUNK, after_chunk: Callable[[int], None] | None = None) -> int:
    """Score every transition of the Blocker's project that it has not scored, ``chunk`` at a time, each
    chunk committed on its own (``after_chunk(scored so far)`` is called after each commit: the job's
    progress), then mark the Blocker ranked, from when the queue ranks by it; returns how many were
    scored. Run again after an interruption it goes on where it stopped.

    Raises:
        LookupError: no Blocker ``blocker_id``.  OSError, ValueError, RuntimeError: its file cannot be
            loaded (it is then never ranked: the queue goes on with the previous Blocker).
    """
    with database.session() as session:
        blocker = session.get(Blocker, blocker_id)
        if blocker is None:
            raise LookupError(f"no Blocker {blocker_id}")
        project_id, path = blocker.project_id, blocker.path
    model = load_blocker(path)
    total = 0
    while True:
        with database.session() as session:
            rows = _pending(session, project_id, blocker_id, chunk)
            if not rows:  # in the transaction that found nothing left: a transition stored since is the queue's
                session.execute(
                    update(Blocker).where(Blocker.id == blocker_id, Blocker.ranked_at.is_(None)).values(ranked_at=utcnow())
                )
                return total
            total += _store(session, blocker_id, rows, model)
        if after_chunk is not None:
            after_chunk(total)
