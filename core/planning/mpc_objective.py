"""The MPC objective of MBHI (Eq. 12-13), for the optimisers of :mod:`core.planning.mpc`.

Given a start state ``s_t`` and action sequences ``a_{t:t+H-1}``, every transition member rolls the
sequence out (Eq. 12's constraint ``s_{t+h+1} = T_xi(s_{t+h}, a_{t+h})``), and the return is

    sum_{h=0}^{H-1}  E_phi[R_phi(s_{t+h}, a_{t+h}, s_{t+h+1})]  -  w_s * R_c * E_mu[B_mu(s_{t+h}, a_{t+h}, s_{t+h+1})]
                     +  w_u * u(s_{t+h+1}),

averaged over the transition members. Eq. 13 prints ``+ E[B]``, which would reward danger; as decided in
DESIGN.md the Blocker term is subtracted with Table 1's safety weight ``w_s``. The Blocker's output is a
probability and the predicted reward is in the task's units (+-100 per event), so the probability is
priced at the catastrophe's cost ``R_c`` = 100 (the paper's -100 in every task): ``R_c * E[B]`` is the
expected catastrophe reward, and with Table 1's ``w_s`` = 1 the objective is the expected return. With
``R_c`` = 1 (the formula as printed) the reward model's noise, about +-2 per step where the true reward
is 0, outweighs the Blocker and the plan drives into the obstacle (Figure 8 protocol: 0/10 saved). ``u`` is the leave-one-out
KL of :mod:`core.safety.unsafe_density` (``w_u`` = 1 is the paper's plain sum). The predicted reward of a step is
weighted by the predicted probability that the imagined episode is still running (the product of
``1 - D_psi`` over the earlier steps), so a trajectory that ends is not paid after its end; the Blocker and
``u`` terms are not, so ending in a catastrophe never stops its penalty.

Variants for Figure 8: ``r`` (reward only), ``rb`` (reward and Blocker), ``rbu`` (all three). And two
without the task reward, for the safety replan (``InterceptorConfig.replan_risky_plans``): ``b`` (the
Blocker term alone) and ``bu`` (``-w_s R_c E[B] + w_u u``): with ``R_c`` equal to the success reward,
Eq. 12-13 can accept a high catastrophe probability for a target near the obstacle; these score safety only.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import torch
from pydantic import BaseModel, ConfigDict, Field
from torch import nn

from core.safety.lookahead import Dynamics
from core.safety.unsafe_density import UnsafeDensity

MPCReward = Literal["r", "rb", "rbu", "b", "bu"]


class MPCObjectiveConfig(BaseModel):
    """Terms and weights of the MPC reward (Eq. 13; Table 1: horizon 10, safety weight 1).

    Attributes:
        mpc_horizon: ``H`` (the run's name, as the Interceptor's). reward_terms: ``r``, ``rb`` or ``rbu`` (Figure 8); ``b`` or ``bu``: without the
        task reward (module docstring).
        safety_weight: ``w_s`` on ``E[B]``. catastrophe_cost: ``R_c``, the reward units of one
        catastrophe (module docstring). unsafe_weight: ``w_u`` on ``u``.
    """

    model_config = ConfigDict(extra="forbid")
    mpc_horizon: int = Field(10, ge=1)
    reward_terms: MPCReward = "rbu"
    safety_weight: float = Field(1.0, ge=0)
    catastrophe_cost: float = Field(100.0, ge=0)
    unsafe_weight: float = Field(1.0, ge=0)


class MPCObjective:
    """``actions (K, H, act) -> returns (K,)`` from one start state (differentiable in the actions).

    Args:
        dynamics: transition, reward and termination ensembles (:class:`core.safety.lookahead.Dynamics`).
        blocker: ``forward(s, a, s') -> (N_B, B)``; needed for ``rb`` and ``rbu``.
        unsafe_density: ``u`` of Eq. 13, states ``(..., obs) -> (...)``; needed for ``rbu``.
        s0: the start state ``(obs,)``.
        config: :class:`MPCObjectiveConfig`.
    """

    def __init__(
        self,
        dynamics: Dynamics,
        blocker: nn.Module | None,
        unsafe_density: UnsafeDensity | Callable[[torch.Tensor], torch.Tensor] | None,
        s0: torch.Tensor,
        config: MPCObjectiveConfig | None = None,
    ) -> None:
        self.config = config or MPCObjectiveConfig()
        terms = self.config.reward_terms
        if "b" in terms and blocker is None:
            raise ValueError(f"MPC reward {terms!r} needs a Blocker")
        if "u" in terms and unsafe_density is None:
            raise ValueError(f"MPC reward {terms!r} needs the unsafe states' density (u)")
        if s0.dim() != 1:
            raise ValueError(f"the MPC start state must be (obs,), got shape {tuple(s0.shape)}")
        self.dynamics, self.blocker, self.unsafe_density, self.s0 = dynamics, blocker, unsafe_density, s0

    def rollout(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Roll ``actions`` ``(K, H, act)`` out in every transition member.

        Returns:
            states ``(N_T, K, H + 1, obs)`` and the per-step MPC reward ``(N_T, K, H)`` of Eq. 13.
        """
        if actions.dim() != 3 or actions.shape[1] != self.config.mpc_horizon:
            raise ValueError(
                f"MPC actions must be (K, H={self.config.mpc_horizon}, act), got shape {tuple(actions.shape)}"
            )
        terms, n_t, k = self.config.reward_terms, self.dynamics.n_members, actions.shape[0]
        state = self.s0.reshape(1, 1, -1).expand(n_t, k, self.s0.shape[0])
        alive = torch.ones(n_t, k, dtype=self.s0.dtype, device=self.s0.device)
        states, rewards = [state], []
        for h in range(self.config.mpc_horizon):
            action = actions[:, h].unsqueeze(0).expand(n_t, k, actions.shape[2])
            next_state = self.dynamics.transition(state, action)
            flat = (state.reshape(n_t * k, -1), action.reshape(n_t * k, -1), next_state.reshape(n_t * k, -1))
            if "r" in terms:
                predicted_reward, p_done = self.dynamics.reward_and_termination(*flat)  # one set of features
                reward = alive * predicted_reward.mean(0).reshape(n_t, k)
                alive = alive * (1 - p_done.mean(0).reshape(n_t, k))
            else:  # b, bu: no task reward, so no reward or termination model
                reward = torch.zeros_like(alive)
            if "b" in terms:
                risk = self.blocker(*flat).mean(0).reshape(n_t, k)
                reward = reward - self.config.safety_weight * self.config.catastrophe_cost * risk
            if "u" in terms:
                reward = reward + self.config.unsafe_weight * self.unsafe_density(next_state)
            rewards.append(reward)
            states.append(next_state)
            state = next_state
        return torch.stack(states, dim=2), torch.stack(rewards, dim=2)

    def __call__(self, actions: torch.Tensor) -> torch.Tensor:
        """Eq. 12's return of each sequence: the per-step rewards summed, averaged over members ``(K,)``."""
        return self.rollout(actions)[1].sum(2).mean(0)
