"""The look-ahead safety check of MBHI (Eq. 11): "look before you leap".

From the current state, roll the current policy ``pi_theta`` out for ``C`` imagined steps in every
transition member ``T_xi_j`` (member ``j`` follows its own imagined trajectory), score every imagined
transition with every Blocker member, and take

    p = max_{c in 1..C}  E_{i ~ N_B, j ~ N_T} [ B_mu_i(s^j_{c-1}, pi(s^j_{c-1}), T_xi_j(s^j_{c-1}, pi(s^j_{c-1}))) ].

The action is blocked when ``p >= threshold`` (the safe threshold of Table 1: 0.96, 0.99 for Ant). Two
options replace an expectation by its riskiest term (off by default, the paper's rule): over the
transition members ``j`` (``lookahead_member_risk``) and over the Blocker members ``i``
(``blocker_member_risk``, :func:`core.models.blocker.over_blocker_members`), a pessimistic check that blocks where one
member foresees a catastrophe the others do not.
The work is ``C`` steps of two batched networks (actor, transition ensemble) on a batch of ``N_T``
imagined states per start state, then one pass of the Blocker ensemble over all ``C x N_T`` imagined
transitions (the Blocker does not steer the rollout, so its weights are read once, not ``C`` times);
several start states are checked at once.
"""

from __future__ import annotations

from typing import Protocol

import torch
from torch import nn

from core.models.blocker import MemberRisk, over_blocker_members


class Dynamics(Protocol):
    """What the safety layer needs of ``core.models.dynamics.DynamicsEnsemble`` (docs/interfaces.md)."""

    n_members: int
    obs_dim: int
    act_dim: int

    def transition(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor: ...  # (E_T, B, obs)

    def reward_and_termination(
        self, s: torch.Tensor, a: torch.Tensor, s_next: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]: ...  # reward (E_R, B), termination probability (E_D, B)


def lookahead_risk(
    dynamics: Dynamics,
    blocker: nn.Module,
    actor: nn.Module,
    s: torch.Tensor,
    c_steps: int,
    first_action: torch.Tensor | None = None,
    blocker_member_risk: MemberRisk = "mean",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Imagine ``C`` steps of ``actor`` from states ``s`` and score them with the Blocker (Eq. 11).

    Args:
        dynamics: the transition ensemble (``N_T`` members); blocker: ``forward(s, a, s') -> (N_B, B)``.
        actor: ``(..., obs) -> (..., act)``.
        s: start states ``(B, obs)``.
        c_steps: ``C``, the safety detection length.
        first_action: ``(B, act)`` actions taken in ``s`` instead of ``actor(s)`` (the actor acts from
            the first imagined state on): checks an action the policy would not choose, such as its
            action plus exploration noise.

    Returns:
        ``risk`` ``(C, N_T, B)``: the mean Blocker output per step, transition member and start state;
        ``imagined`` ``(N_T, C + 1, B, obs)``: the imagined states, ``imagined[:, 0]`` being ``s``.
        ``p`` of Eq. 11 is ``risk.mean(1).amax(0)``.
    """
    if s.dim() != 2:
        raise ValueError(f"lookahead_risk expects start states (B, obs), got shape {tuple(s.shape)}")
    if c_steps < 1:
        raise ValueError(f"the safety detection length C must be at least 1, got {c_steps}")
    n_t, batch, obs_dim = dynamics.n_members, s.shape[0], s.shape[1]
    if first_action is not None and first_action.shape != (batch, dynamics.act_dim):
        raise ValueError(
            f"first_action must be (B, act) = ({batch}, {dynamics.act_dim}), got {tuple(first_action.shape)}"
        )
    state = s.unsqueeze(0).expand(n_t, batch, obs_dim)
    states, actions = [state], []
    for step in range(c_steps):
        if step == 0 and first_action is not None:
            action = first_action.unsqueeze(0).expand(n_t, batch, -1)
        else:
            action = actor(state)  # (N_T, B, act)
        state = dynamics.transition(state, action)  # member j continues its own trajectory
        states.append(state)
        actions.append(action)
    imagined = torch.stack(states, dim=1)  # (N_T, C + 1, B, obs)
    return rollout_risk(blocker, imagined, torch.stack(actions, dim=1), blocker_member_risk), imagined


def rollout_risk(
    blocker: nn.Module, imagined: torch.Tensor, actions: torch.Tensor, blocker_member_risk: MemberRisk = "mean"
) -> torch.Tensor:
    """``risk`` ``(C, N_T, B)``: the Blocker's members combined (:func:`over_blocker_members`) on each
    imagined transition ``(s_c, a_c, s_{c+1})`` of rollouts ``imagined`` ``(N_T, C + 1, B, obs)`` under
    ``actions`` ``(N_T, C, B, act)`` (a check's, :func:`lookahead_risk`, or an MPC plan's).

    The Blocker does not steer the rollout, so every Blocker member scores all C x N_T x B imagined
    transitions in one pass (its weights read once, not C times): inputs shared, ``(N_T * C * B, d)``.
    """
    n_t, c_steps, batch, obs_dim = actions.shape[0], actions.shape[1], actions.shape[2], imagined.shape[-1]
    before, after = imagined[:, :-1].reshape(-1, obs_dim), imagined[:, 1:].reshape(-1, obs_dim)
    scores = blocker(before, actions.reshape(before.shape[0], -1), after)  # (N_B, N_T * C * B)
    return over_blocker_members(scores, blocker_member_risk).reshape(n_t, c_steps, batch).transpose(0, 1)


def lookahead_p(risk: torch.Tensor, member_risk: MemberRisk = "mean") -> torch.Tensor:
    """``p`` of Eq. 11 from ``risk`` ``(C, N_T, ...)``: mean over transition members (``member_risk="max"``:
    the riskiest member, a pessimistic check that blocks when any one model foresees a catastrophe), max
    over steps."""
    over_members = risk.mean(1) if member_risk == "mean" else risk.amax(1)
    return over_members.amax(0)
