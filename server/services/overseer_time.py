"""What the overseers' time has bought a project: their labels and minutes, their actions, and the Blocker's
held-out recall and false alarms (issue 37; DESIGN.md, "Evaluation protocol").

The paper prices a person's judgement as ``C = t_human x N_all`` with ``t_human`` = 0.1 s a label
(:data:`SECONDS_PER_LABEL`). Labels by people are those of the ``human`` and ``review`` sources (the
oracle's and imported ones cost no one's time). An action is one labelling request (one keypress or
click: a flag, "rest of the episode safe", a review), which writes all its labels at one instant: the
actions are counted as the distinct ``(labeller, time)`` of those labels, the last action on each
label (a label changed later counts once).
"""

from __future__ import annotations

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from server.models import Blocker, Label, Transition
from server.run_schemas import OverseerTime
from server.services import labels, scores
from server.services.projects import project_row

SECONDS_PER_LABEL = 0.1
PERSON_SOURCES = ("human", "review")


def _people_labels(project_id: int, user_id: int | None):
    query = select(Label.user_id, Label.updated_at).join(Transition, Transition.id == Label.transition_id)
    query = query.where(Transition.project_id == project_id, Label.source.in_(PERSON_SOURCES))
    return query if user_id is None else query.where(Label.user_id == user_id)


def _counts(session: Session, project_id: int, user_id: int | None) -> tuple[int, int]:
    """``(labels, actions)`` by people (``user_id``: by that one only)."""
    rows = _people_labels(project_id, user_id).subquery()
    n_labels = session.scalar(select(func.count()).select_from(rows)) or 0
    n_actions = session.scalar(select(func.count()).select_from(select(rows.c.user_id, rows.c.updated_at).distinct().subquery()))
    return n_labels, n_actions or 0


def overseer_time(session: Session, project_id: int, user_id: int | None = None, blocker_id: int | None = None) -> OverseerTime:
    """The project's labels by people, their minutes at :data:`SECONDS_PER_LABEL` and their actions (and
    ``user_id``'s own), with Blocker ``blocker_id``'s held-out figures (the project's latest if None).

    Raises:
        NotFoundError: unknown project.
    """
    project_row(session, project_id)
    n_labels, n_actions = _counts(session, project_id, None)
    mine = _counts(session, project_id, user_id) if user_id is not None else (0, 0)
    blocker = session.get(Blocker, blocker_id) if blocker_id is not None else scores.latest_blocker(session, project_id)
    metrics = (blocker.metrics or {}) if blocker is not None else {}
    return OverseerTime(
        labels=n_labels,
        minutes=n_labels * SECONDS_PER_LABEL / 60,
        actions=n_actions,
        your_labels=mine[0],
        your_actions=mine[1],
        blocker_id=None if blocker is None else blocker.id,
        blocker_version=None if blocker is None else blocker.version,
        recall=metrics.get("operating_recall"),
        false_alarm_rate=metrics.get("operating_false_alarm_rate"),
        threshold=metrics.get("operating_threshold"),
        n_test=metrics.get("n_test"),
        n_test_positive=metrics.get("n_test_positive"),
    )


def labelled_points(session: Session, project_id: int, limit: int = 3000) -> tuple[np.ndarray, np.ndarray]:
    """The next states ``(n, obs)`` of up to ``limit`` of the project's labelled transitions (the first, in
    id order) and their ``c`` under the project's label policy (``labels.resolved``)."""
    resolved = labels.resolved(session, project_id, limit=limit)
    if not resolved:
        return np.zeros((0, 0), dtype=np.float32), np.zeros(0, dtype=bool)
    flags = dict(resolved)
    rows = session.execute(select(Transition.id, Transition.s_next).where(Transition.id.in_(list(flags)))).all()
    states = np.stack([np.asarray(s_next, dtype=np.float32) for _, s_next in rows])
    return states, np.array([flags[tid] for tid, _ in rows], dtype=bool)
