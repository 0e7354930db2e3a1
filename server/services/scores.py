"""The latest Blocker of a project and its output on the project's transitions.

Scores are the Blocker ensemble's (Eq. 7) mean probability of catastrophe ``p`` and the members'
disagreement (the standard deviation of their probabilities). They are stored per Blocker version in
``blocker_scores``, so the labelling queue ranks by disagreement with an index scan instead of running
the network on every request, and episode views show ``blocker_p`` for free.
"""

from __future__ import annotations

import logging
import os
import threading
from functools import lru_cache

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from server.models import Blocker, BlockerScore, Transition
from server.upsert_many import upsert_many

SCORE_CHUNK = 4096
log = logging.getLogger(__name__)
_load_lock = threading.Lock()


def latest_blocker(session: Session, project_id: int) -> Blocker | None:
    """The project's Blocker of the highest version, or ``None`` before one is trained."""
    return session.scalar(
        select(Blocker).where(Blocker.project_id == project_id).order_by(Blocker.version.desc()).limit(1)
    )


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


def score_pending(session: Session, project_id: int, max_rows: int = SCORE_CHUNK, *, blocker: Blocker | None = None) -> int:
    """Score up to ``max_rows`` of the project's transitions the latest Blocker (``blocker``, when the
    caller has already read it) has not scored yet.

    Transitions are scored in id order (new transitions always get larger ids), so "not scored" is
    "id above the largest scored id". Returns how many were scored (0 without a Blocker, or when its
    file cannot be loaded: then the queue serves episode order and a warning is logged).
    """
    blocker = blocker or latest_blocker(session, project_id)
    if blocker is None:
        return 0
    last = session.scalar(
        select(func.max(BlockerScore.transition_id)).where(BlockerScore.blocker_id == blocker.id)
    )
    query = select(Transition.id, Transition.s, Transition.a, Transition.s_next).where(
        Transition.project_id == project_id
    )
    if last is not None:
        query = query.where(Transition.id > last)
    rows = session.execute(query.order_by(Transition.id).limit(max_rows)).all()
    if not rows:
        return 0
    try:
        model = load_blocker(blocker.path)
    except (OSError, ValueError, RuntimeError) as exc:  # a lost or broken file must not stop labelling
        log.warning("cannot load Blocker %s v%s from %s: %s", blocker.id, blocker.version, blocker.path, exc)
        return 0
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
        shared={"blocker_id": blocker.id},
    )
    return len(rows)


def score_all(database, project_id: int) -> int:
    """Score every pending transition of the project, committing chunk by chunk (for jobs: call it
    after registering a new Blocker so the queue's first request need not do the work)."""
    total = 0
    while True:
        with database.session() as session:
            n = score_pending(session, project_id)
        total += n
        if n == 0:
            return total
