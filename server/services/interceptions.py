"""Interceptions: list a run's, read one with its imagined rollouts and MPC plan, and review it.

An interception is the look-ahead of Eq. 11 blocking the policy's action and the MPC of Algorithm 1
replacing it. An overseer's review turns it into a label the next Blocker (Eq. 7) learns from:
``confirmed`` labels the blocked transition a catastrophe, ``false_alarm`` labels it safe.

Which transition: the record keeps the policy's action only for the first imagined step, so the label
goes on that step, ``(s, proposed_action, s'_1)``, where ``s'_1`` is the first imagined state of the
transition member that saw the highest risk (the member whose rollout made the Blocker fire). It is
stored once per interception as a one-transition episode of source ``review`` (``transition_id``
links it); a second review by anyone labels the same transition.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.errors import InvalidInputError, NotFoundError
from server.models import Interception, Run, Transition, utcnow
from server.schemas import InterceptionOut, InterceptionSummary, LabelOut, UserOut, Verdict
from server.services import labels
from server.services.episodes import add_episode
from server.services.paging import keyset_rows

Outcome = Literal["catastrophe", "safe", "unknown"]
REVIEW_SOURCE = "review"


def interception_row(session: Session, interception_id: int) -> Interception:
    """The ``interceptions`` row; raises NotFoundError for an unknown id."""
    row = session.get(Interception, interception_id)
    if row is None:
        raise NotFoundError("interception", interception_id)
    return row


def list_interceptions(
    session: Session,
    run_id: int,
    *,
    step_min: int | None = None,
    step_max: int | None = None,
    outcome: Outcome | None = None,
    reviewed: bool | None = None,
    after: int | None = None,
    limit: int | None = None,
) -> list[InterceptionSummary]:
    """A run's interceptions in step order.

    Args:
        step_min, step_max: only run steps in ``[step_min, step_max]``.
        outcome: ``catastrophe`` (one followed within C real steps), ``safe`` (none did) or ``unknown``.
        reviewed: only reviewed (True) or unreviewed (False) ones.
        after: only ids above this one (paging); limit: at most this many.

    Raises:
        NotFoundError: unknown run.
    """
    if session.get(Run, run_id) is None:
        raise NotFoundError("run", run_id)
    query = select(Interception).where(Interception.run_id == run_id)
    if step_min is not None:
        query = query.where(Interception.run_step >= step_min)
    if step_max is not None:
        query = query.where(Interception.run_step <= step_max)
    if outcome == "catastrophe":
        query = query.where(Interception.catastrophe_within_c.is_(True))
    elif outcome == "safe":
        query = query.where(Interception.catastrophe_within_c.is_(False))
    elif outcome == "unknown":
        query = query.where(Interception.catastrophe_within_c.is_(None))
    if reviewed is not None:
        verdict = Interception.review_verdict
        query = query.where(verdict.is_not(None) if reviewed else verdict.is_(None))
    rows = keyset_rows(
        session, query, Interception.id, after=after, limit=limit, order_by=(Interception.run_step, Interception.id)
    )
    return [InterceptionSummary.model_validate(row) for row in rows]


def _out(row: Interception) -> InterceptionOut:
    arrays = {
        key: np.asarray(getattr(row, key)).tolist()
        for key in ("state", "proposed_action", "risk", "imagined_states", "plan_actions", "plan_states", "executed_action")
    }
    summary = InterceptionSummary.model_validate(row).model_dump()
    return InterceptionOut(
        **summary,
        **arrays,
        c_steps=row.c_steps,
        plan_method=row.plan_method,
        transition_id=row.transition_id,
        reviewed_by=row.reviewed_by,
        reviewed_at=row.reviewed_at,
    )


def get_interception(session: Session, interception_id: int) -> InterceptionOut:
    """One interception with everything the replay draws: the imagined rollouts per transition member
    and their risk (Eq. 11), the MPC plan's actions and states (Algorithm 1), what was executed."""
    return _out(interception_row(session, interception_id))


def blocked_transition(row: Interception) -> dict[str, np.ndarray]:
    """The transition a review labels: ``(s, proposed_action, s'_1)`` of the riskiest member (see the
    module docstring), as a one-row episode in the transition layout."""
    risk = np.asarray(row.risk)  # (C, N_T)
    imagined = np.asarray(row.imagined_states)  # (N_T, C + 1, obs)
    member = int(np.argmax(risk.max(axis=0)))
    return {
        "s": np.asarray(row.state, dtype=np.float32)[None],
        "a": np.asarray(row.proposed_action, dtype=np.float32)[None],
        "s_next": imagined[member, 1][None].astype(np.float32),
        "r": np.zeros(1, np.float32),
        "d": np.zeros(1, bool),
        "t": np.zeros(1, np.int64),
    }


def review(session: Session, user: UserOut, interception_id: int, verdict: Verdict) -> LabelOut:
    """Record ``user``'s verdict and put the matching label (confirmed: catastrophe; false_alarm: safe)
    on the blocked transition, which the project's next Blocker trains on.

    Raises:
        NotFoundError: unknown interception.  InvalidInputError: an unknown verdict.
    """
    if verdict not in ("confirmed", "false_alarm"):
        raise InvalidInputError(("body", "verdict"), f"must be 'confirmed' or 'false_alarm', not {verdict!r}")
    row = interception_row(session, interception_id)
    if row.transition_id is None:
        run = session.get(Run, row.run_id)
        stored = add_episode(
            session, run.project_id, blocked_transition(row), index=row.episode, source=REVIEW_SOURCE
        )
        row.transition_id = session.scalar(select(Transition.id).where(Transition.episode_id == stored.id))
    label = labels.put_label(session, user, row.transition_id, verdict == "confirmed", source=REVIEW_SOURCE)
    row.review_verdict = verdict
    row.reviewed_by = user.id
    row.reviewed_at = utcnow()
    session.flush()
    return label

