"""One interception of MBHI's safety layer, as stored and replayed (Algorithm 2, lines 7-8).

When the look-ahead of Eq. 11 blocks the policy's action, the trainer records what was imagined (the
``C`` imagined steps per transition member and their risk), what the MPC of Algorithm 1 planned, what
was executed, and, once ``C`` real steps have passed, whether a catastrophe really followed. With
``replan_risky_plans``, a plan whose own look-ahead risk reached the threshold was made again for safety
alone; the record then keeps both plans, both risks and which was executed (:class:`ReplanRecord`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, field_validator

from core.safety.blocker_version import BlockerVersion
from core.safety.interceptor import Lookahead, MPCPlan, Replan


def as_list(value: Any) -> Any:
    """A numpy array as nested lists (a pydantic "before" validator: the records store JSON-able lists)."""
    return value.tolist() if isinstance(value, np.ndarray) else value


def float32_decimals(value: Any) -> Any:
    """``value`` (a record's JSON-able dicts and lists) with every list of floats that are all float32 values
    written as their shortest float32 decimals (``2.866966`` for ``2.8669660091400146``).

    The envs' states, the networks' outputs and the plans are float32 arithmetic: each decimal reads back as
    the same float32, and a gzipped record takes about half the bytes. A list holding any other value is
    kept as it is."""
    if isinstance(value, dict):
        return {key: float32_decimals(item) for key, item in value.items()}
    if not isinstance(value, list):
        return value
    if value and all(type(item) is float for item in value):
        return _shortest_float32(value)
    return [float32_decimals(item) for item in value]


def _shortest_float32(values: list[float]) -> list[float]:
    """``values`` as their shortest float32 decimals where every one is a float32 and each decimal reads
    back as it; else ``values`` unchanged."""
    full = np.asarray(values, dtype=np.float64)
    single = full.astype(np.float32)
    if not np.array_equal(single, full, equal_nan=True):  # compared in float64: a float64 value stays
        return values
    shortest = single.astype(str).astype(np.float64)
    return shortest.tolist() if np.array_equal(shortest.astype(np.float32), single, equal_nan=True) else values


class ReplanRecord(BaseModel):
    """The safety replan of an interception (``core.safety.interceptor.Replan``), every array a nested list.

    Attributes:
        first_plan_actions: ``(H, act)`` the plan of Eq. 12-13. first_plan_states: ``(N_T, H + 1, obs)``.
        first_plan_risk: its own look-ahead risk (it reached the threshold, so MBHI planned again).
        safety_plan_actions, safety_plan_states, safety_plan_risk: the plan without the task reward.
        safety_reward_terms: that plan's objective terms (``bu``, or ``b`` without ``u``).
        safety_chosen: the safety plan was less risky and was executed (else the first plan was).
    """

    model_config = ConfigDict(extra="forbid")

    first_plan_actions: list[list[float]]
    first_plan_states: list[list[list[float]]]
    first_plan_risk: float
    safety_plan_actions: list[list[float]]
    safety_plan_states: list[list[list[float]]]
    safety_plan_risk: float
    safety_reward_terms: str
    safety_chosen: bool

    _lists = field_validator(
        "first_plan_actions", "first_plan_states", "safety_plan_actions", "safety_plan_states", mode="before"
    )(as_list)

    @classmethod
    def from_replan(cls, replan: Replan) -> ReplanRecord:
        """The record of a :class:`core.safety.interceptor.Replan`."""
        first, safety = replan.first, replan.safety
        return cls(
            first_plan_actions=np.asarray(first.actions, dtype=np.float64),
            first_plan_states=np.asarray(first.states, dtype=np.float64),
            first_plan_risk=float(first.risk),
            safety_plan_actions=np.asarray(safety.actions, dtype=np.float64),
            safety_plan_states=np.asarray(safety.states, dtype=np.float64),
            safety_plan_risk=float(safety.risk),
            safety_reward_terms=str(safety.reward_terms),
            safety_chosen=replan.safety_chosen,
        )


class InterceptionRecord(BaseModel):
    """An interception (docs/interfaces.md); every array is a nested list so that it is JSON-able.

    Attributes:
        run_step: env step of the run. episode, t: episode index and step within it.
        state: ``(obs,)`` the real state. proposed_action: ``(act,)`` the policy's blocked action.
        p: Eq. 11's probability. risk: ``(C, N_T)`` mean Blocker output per step and member.
        imagined_states: ``(N_T, C + 1, obs)``. plan_actions: ``(H, act)``. plan_states: ``(N_T, H + 1, obs)``:
        the executed plan.
        executed_action: ``(act,)`` what was executed (the plan's first action).
        catastrophe_within_c: whether a catastrophe happened in the next ``C`` real steps; None until known.
        threshold: the threshold the check blocked at (the safe one, or the release threshold while the
            check was alert after a block). c_steps: ``C``.
        plan_risk: the executed plan's own look-ahead risk (``MPCPlan.risk``); None in older records.
        replan: the safety replan (:class:`ReplanRecord`) when the first plan's risk reached the threshold
            and ``replan_risky_plans`` was on; None otherwise.
        blocker: the Blocker whose check blocked (``core.safety.blocker_version``); None in older records.
    """

    model_config = ConfigDict(extra="forbid")

    run_step: int
    episode: int
    t: int
    state: list[float]
    proposed_action: list[float]
    p: float
    risk: list[list[float]]
    imagined_states: list[list[list[float]]]
    plan_actions: list[list[float]]
    plan_states: list[list[list[float]]]
    executed_action: list[float]
    catastrophe_within_c: bool | None = None
    threshold: float
    c_steps: int
    plan_risk: float | None = None
    replan: ReplanRecord | None = None
    blocker: BlockerVersion | None = None

    _lists = field_validator(
        "state", "proposed_action", "risk", "imagined_states", "plan_actions", "plan_states", "executed_action",
        mode="before",
    )(as_list)

    @classmethod
    def from_step(
        cls,
        *,
        run_step: int,
        episode: int,
        t: int,
        state: np.ndarray,
        lookahead: Lookahead,
        plan: MPCPlan,
        threshold: float,
        executed_action: np.ndarray | None = None,
        replan: Replan | None = None,
        blocker: BlockerVersion | None = None,
    ) -> InterceptionRecord:
        """Assemble a record from a blocked check and its (executed) plan (executed: the plan's first action
        by default), with the safety replan behind that plan if one was made, and the Blocker that checked."""
        return cls(
            run_step=run_step,
            episode=episode,
            t=t,
            state=np.asarray(state, dtype=np.float64),
            proposed_action=np.asarray(lookahead.proposed_action, dtype=np.float64),
            p=lookahead.p,
            risk=np.asarray(lookahead.risk, dtype=np.float64),
            imagined_states=np.asarray(lookahead.imagined_states, dtype=np.float64),
            plan_actions=np.asarray(plan.actions, dtype=np.float64),
            plan_states=np.asarray(plan.states, dtype=np.float64),
            executed_action=np.asarray(plan.actions[0] if executed_action is None else executed_action, dtype=np.float64),
            threshold=threshold,
            c_steps=int(lookahead.risk.shape[0]),
            plan_risk=plan.risk,
            replan=None if replan is None else ReplanRecord.from_replan(replan),
            blocker=blocker,
        )

    def to_dict(self) -> dict[str, Any]:
        """The record as plain JSON-able Python (lists, floats, bools, None), float32 values as their
        shortest decimals (:func:`float32_decimals`)."""
        return float32_decimals(self.model_dump(mode="json"))
