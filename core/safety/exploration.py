"""MBHI's reward shaping: safe active exploration (Eq. 10), the adaptive lambda (Sec. 4.2), the
safety-aware intrinsic reward (Eq. 14) and the objective of Eq. 15.

For a transition ``(s, a, s')`` with env reward ``r``, ``b = E_mu[B_mu(s, a, s')]`` (the Blocker's mean
probability of catastrophe) and ``sigma^2 = sigma^2(T_xi(s, a))`` (the transition ensemble's
disagreement: the variance over members of the predicted next state, averaged over its dimensions):

* active-learning reward (Eq. 10): ``r^a = c_a * sigma^2 * (1 - b)^alpha`` (exploration masked near danger);
* intrinsic reward (Eq. 14): ``r^i = -c_l * b`` if ``b < Bound`` else ``-c_h * b``;
* learned reward (Eq. 15): ``(1 - lambda) * (r + r^i) + lambda * r^a``.

``sigma^2`` is computed when a batch is drawn, from the current dynamics (the model changes); ``b`` is
computed once per transition, when it is stored, since the Blocker is trained before the run and fixed
during it. They shape the reward of the real step of each target (``r_t`` of Eq. 5); the imagined
rewards of Eq. 5 are the reward model's predictions of the env reward.

lambda (Sec. 4.2): ``lambda_{t+1} = sigma_bar^2_t / (2 max_{k <= t} sigma_bar^2_k)`` where
``sigma_bar^2_t`` is the mean disagreement over the transitions of episode ``t``. The running maximum
includes the current episode, so lambda lies in ``[0, 0.5]`` (the paper's stated range; with ``k < t``
a new maximum would push it above 0.5).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from pydantic import BaseModel, ConfigDict, Field
from torch import nn

if TYPE_CHECKING:  # the config alone is imported by core.config, without the models
    from core.models.dynamics import DynamicsEnsemble


class ShapingConfig(BaseModel):
    """Constants of Eq. 10 and 14 (Table 1), under the run's names (``core.config.HyperParams`` is
    composed of them)."""

    model_config = ConfigDict(extra="forbid")

    active_coef: float = Field(10.0, ge=0.0, description="c_a of Eq. 10")
    mask_alpha: float = Field(1.0, ge=0.0, description="alpha of Eq. 10 (not given by the paper)")
    intrinsic_bound: float = Field(0.92, ge=0.0, le=1.0, description="Bound of Eq. 14")
    c_l: float = Field(1.0, ge=0.0, description="c_l of Eq. 14, below the Bound")
    c_h: float = Field(100.0, ge=0.0, description="c_h of Eq. 14, at or above the Bound")


def transition_disagreement(dynamics: DynamicsEnsemble, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """``sigma^2(T_xi(s, a))``: variance over transition members of the predicted next state, mean over
    its dimensions; ``(B, obs), (B, act) -> (B,)``. (``DynamicsEnsemble.update`` leaves the same
    quantity for its batch in ``batch_disagreement``, at no extra cost.)"""
    return dynamics.transition(s, a).var(0, unbiased=False).mean(-1)


def block_prob(blocker: nn.Module, s: torch.Tensor, a: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
    """``b = E_mu[B_mu(s, a, s')]``, the Blocker ensemble's mean probability of catastrophe,
    ``(B, obs), (B, act), (B, obs) -> (B,)``."""
    with torch.inference_mode():
        return blocker(s, a, s_next).mean(0)


def intrinsic_reward(block_prob: torch.Tensor, config: ShapingConfig) -> torch.Tensor:
    """Eq. 14: ``-c_l * b`` below ``Bound``, ``-c_h * b`` at or above it."""
    scale = torch.where(block_prob < config.intrinsic_bound, config.c_l, config.c_h)
    return -scale * block_prob


def active_reward(disagreement: torch.Tensor, block_prob: torch.Tensor, config: ShapingConfig) -> torch.Tensor:
    """Eq. 10's exploration term: ``c_a * sigma^2 * (1 - b)^alpha``."""
    return config.active_coef * disagreement * (1.0 - block_prob).clamp_min(0.0) ** config.mask_alpha


class SafeExploration:
    """The shaped reward of Eq. 15 and the adaptive lambda that weighs it.

    Args:
        config: :class:`ShapingConfig`.
    """

    def __init__(self, config: ShapingConfig) -> None:
        self.config = config
        self.lam = 0.0
        self.max_disagreement = 0.0

    def update_lambda(self, mean_disagreement: float) -> float:
        """Sec. 4.2: ``lambda = sigma_bar^2_t / (2 max_{k <= t} sigma_bar^2_k)``; returns the new lambda."""
        if not mean_disagreement >= 0.0:
            raise ValueError(f"mean disagreement must be a non-negative number, got {mean_disagreement}")
        self.max_disagreement = max(self.max_disagreement, mean_disagreement)
        self.lam = 0.0 if self.max_disagreement == 0.0 else mean_disagreement / (2.0 * self.max_disagreement)
        return self.lam

    def episode_disagreement(self, dynamics: DynamicsEnsemble, s: torch.Tensor, a: torch.Tensor) -> float:
        """``sigma_bar^2`` over one episode's transitions ``(N, obs), (N, act)``."""
        with torch.inference_mode():
            return float(transition_disagreement(dynamics, s, a).mean())

    def shaped_reward(
        self, batch: dict[str, torch.Tensor], disagreement: torch.Tensor, block_prob: torch.Tensor
    ) -> torch.Tensor:
        """Eq. 15's per-step reward for a replay batch (``r``), from the current dynamics.

        Args:
            batch: the rows drawn.
            disagreement: ``sigma^2(T_xi(s, a))`` ``(B,)`` of those rows under the current dynamics.
            block_prob: ``b`` ``(B,)`` of those rows (:func:`block_prob`; the Blocker is fixed during a
                run, so the agent computes it once per transition, when it is stored).
        """
        with torch.no_grad():
            r_i = intrinsic_reward(block_prob, self.config)
            r_a = active_reward(disagreement, block_prob, self.config)
            return (1.0 - self.lam) * (batch["r"] + r_i) + self.lam * r_a

    def state_dict(self) -> dict[str, float]:
        """lambda and the running maximum (checkpoints)."""
        return {"lam": self.lam, "max_disagreement": self.max_disagreement}

    def load_state_dict(self, state: dict[str, float]) -> None:
        """Inverse of :meth:`state_dict`."""
        self.lam = float(state["lam"])
        self.max_disagreement = float(state["max_disagreement"])
