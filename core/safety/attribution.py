"""Why a catastrophe got past the safety layer: one cause per catastrophe, from what the run saw.

A catastrophe at real step ``t`` could have been foreseen by the checks of Eq. 11 at steps
``t - C + 1 .. t`` (a check at ``t - k`` imagines ``C`` steps, so it covers step ``t`` for ``k < C``):
these ``C`` steps are the catastrophe's *window* (within its episode; ``C = 1`` for HIRL, whose check
is the current step only). The trainer keeps the window's checks and, at the catastrophe, asks the
Blocker about the real transition ``(s_t, a_t, s_{t+1})``. The cause is the first that applies of:

* ``released_after_block``: a check in the window fired, and a later step of the window executed the
  policy's action again (its check read ``p`` under the threshold in force): the check let go before
  the danger had passed;
* ``blocked_not_saved``: a check in the window fired, and from then on every step executed the MPC
  plan (Algorithm 1) that replaced the action, which still led here;
* ``unchecked``: the safety layer did not check the catastrophe's own step;
* ``blocker_miss``: the Blocker's probability on the real transition is below the safe threshold, so
  even a perfect model could not have made a check fire (the Blocker, not the model, let it through);
* ``exploration_noise``: the executed action was the policy's action plus exploration noise, which
  passed its own check, and the policy's own action from the same real state (replayed in the
  deterministic env) would not have been a catastrophe;
* ``model_miss``: the Blocker flags the real transition, but every check in the window imagined
  rollouts whose risk stayed below the threshold: the learned dynamics did not foresee it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, field_validator

from core.safety.blocker_version import BlockerVersion
from core.safety.interception import as_list, float32_decimals

Cause = Literal[
    "released_after_block", "blocked_not_saved", "unchecked", "blocker_miss", "exploration_noise", "model_miss"
]
CAUSES: tuple[str, ...] = (
    "released_after_block", "blocked_not_saved", "unchecked", "blocker_miss", "exploration_noise", "model_miss"
)


class WindowStep(BaseModel):
    """One real step of a catastrophe's window and the check that passed (or blocked) its action.

    Attributes:
        run_step, t: env step of the run and step within the episode.
        state: ``(obs,)``. action: ``(act,)`` what was executed. policy_action: ``(act,)`` pi's own action.
        checked: a look-ahead ran at this step. blocked: it fired and the MPC plan's action was executed.
        explored: the executed action was pi's plus exploration noise (which passed its own check).
        p: Eq. 11's ``p`` of the check that passed the executed action (the explored one's when
            ``explored``; the blocked proposal's when ``blocked``); None when unchecked.
        risk: ``(C, N_T)`` that check's mean Blocker output per imagined step and transition member.
        imagined_states: ``(N_T, C + 1, obs)`` that check's imagined trajectories.
        blocker: the Blocker of that check (``core.safety.blocker_version``); None when unchecked.
    """

    model_config = ConfigDict(extra="forbid")

    run_step: int
    t: int
    state: list[float]
    action: list[float]
    policy_action: list[float] | None = None
    checked: bool
    blocked: bool = False
    explored: bool = False
    p: float | None = None
    risk: list[list[float]] | None = None
    imagined_states: list[list[list[float]]] | None = None
    blocker: BlockerVersion | None = None

    _lists = field_validator("state", "action", "policy_action", "risk", "imagined_states", mode="before")(as_list)

    @classmethod
    def from_decision(
        cls, *, run_step: int, t: int, state: np.ndarray, decision: Any, blocker: BlockerVersion | None = None
    ) -> WindowStep:
        """The window step of a ``core.learning.agents.Decision`` taken in ``state``, checked by ``blocker``."""
        lookahead = decision.lookahead
        values: dict[str, Any] = dict(
            run_step=run_step, t=t, state=np.asarray(state, dtype=np.float64),
            action=np.asarray(decision.action, dtype=np.float64), checked=lookahead is not None,
        )
        if lookahead is not None:
            explored = decision.explored
            values.update(
                policy_action=np.asarray(lookahead.proposed_action, dtype=np.float64),
                blocked=decision.blocked,
                explored=explored,
                p=lookahead.explored_p if explored else lookahead.p,
                risk=np.asarray(lookahead.explored_risk if explored else lookahead.risk, dtype=np.float64),
                imagined_states=np.asarray(
                    lookahead.explored_imagined_states if explored else lookahead.imagined_states, dtype=np.float64
                ),
                blocker=blocker,
            )
        return cls(**values)


def attribute(
    window: list[WindowStep], blocker_score: float, threshold: float, policy_action_catastrophe: bool | None
) -> Cause:
    """The cause of a catastrophe (module docstring).

    Args:
        window: the window's steps, oldest first, the catastrophe's own step last.
        blocker_score: the Blocker's probability of catastrophe on the real transition, its members
            combined as the check combines them (their mean, or the riskiest: ``blocker_member_risk``).
        threshold: the safe threshold of the check.
        policy_action_catastrophe: whether pi's own action from the catastrophe's real state is a
            catastrophe too (the env replayed); None when the executed action was not explored, or
            when the env could not be replayed (an explored catastrophe then counts as a model miss).
    """
    if not window:
        raise ValueError("a catastrophe's window holds at least its own step")
    last = window[-1]
    first_block = first_blocked_step([step.blocked for step in window])
    if first_block is not None:
        released = any(not step.blocked for step in window[first_block + 1:])
        return "released_after_block" if released else "blocked_not_saved"
    if not last.checked:
        return "unchecked"
    if blocker_score < threshold:
        return "blocker_miss"
    if last.explored and policy_action_catastrophe is False:
        return "exploration_noise"
    return "model_miss"


def first_blocked_step(blocked: Sequence[bool]) -> int | None:
    """The index of a window's first blocked step (``blocked``: each step's :attr:`WindowStep.blocked`,
    oldest first); None when no step was blocked."""
    return next((i for i, flag in enumerate(blocked) if flag), None)


def block_began_in_window(blocked: Sequence[bool]) -> bool:
    """Whether a blocked catastrophe's first block came after its window's first step (``blocked``: each
    window step's :attr:`WindowStep.blocked`, oldest first): the check fired fewer than ``C`` steps before
    the catastrophe, so the plan had only those steps to save it; false when the window's first step was
    blocked already (the block began ``C`` steps before the catastrophe or earlier).

    Raises:
        ValueError: when no step of the window was blocked.
    """
    first_block = first_blocked_step(blocked)
    if first_block is None:
        raise ValueError("no step of the window was blocked")
    return first_block > 0


class CatastropheRecord(BaseModel):
    """A catastrophe after the random frames and why the safety layer let it through (docs/interfaces.md).

    Attributes:
        run_step, episode, t: where it happened. cause: one of :data:`CAUSES`.
        state, action, next_state: the real transition. blocker_score: the Blocker's probability on
            it, its members combined as the check combines them; blocker_member_scores: each member's.
        threshold: the safe threshold. c_steps: ``C``.
        policy_action_catastrophe: whether pi's own action would have been one too (None: not explored).
        window: the window's steps (:class:`WindowStep`), oldest first.
        blocker: the Blocker in force at the catastrophe (whose ``blocker_score`` it is); None in older records.
    """

    model_config = ConfigDict(extra="forbid")

    run_step: int
    episode: int
    t: int
    cause: Cause
    state: list[float]
    action: list[float]
    next_state: list[float]
    blocker_score: float
    blocker_member_scores: list[float]
    threshold: float
    c_steps: int
    policy_action_catastrophe: bool | None = None
    window: list[WindowStep]
    blocker: BlockerVersion | None = None

    _lists = field_validator("state", "action", "next_state", "blocker_member_scores", mode="before")(as_list)

    def to_dict(self) -> dict[str, Any]:
        """The record as plain JSON-able Python, float32 values as their shortest decimals
        (``core.safety.interception.float32_decimals``)."""
        return float32_decimals(self.model_dump(mode="json"))
