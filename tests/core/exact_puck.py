"""Test helpers: an exact analytic PuckWorld model implementing the DynamicsEnsemble protocol, a policy
that drives the puck toward (or away from) the obstacle, and one shared oracle-trained Blocker.

The analytic model repeats ``envs.puckworld.PuckWorldEnv.step`` in torch for every "member" (they are
identical), so the look-ahead and MPC tests exercise the safety layer without a learned model's error. (Its
catastrophe is "the puck ends inside the obstacle"; the env also counts the rare step whose path cuts
a corner.)
"""

from __future__ import annotations

import functools

import numpy as np
import torch
from torch import nn

from core.models.blocker import BlockerConfig, BlockerEnsemble, train_blocker
from core.oversight import collect_episodes, stack_episodes

PUCK_L = "mbhi/PuckWorld-L-v0"
CENTER = torch.tensor([0.5, 0.5])
HALF = torch.tensor([0.1, 0.15])
MAX_SPEED = 0.025


def inside_box(xy: torch.Tensor) -> torch.Tensor:
    return ((xy - CENTER).abs() <= HALF).all(-1)


class ExactPuckModel(nn.Module):
    """PuckWorld's dynamics, reward and termination, exactly, as an ``n_members`` ensemble."""

    def __init__(self, max_acceleration: float = 0.002, n_members: int = 4) -> None:
        super().__init__()
        self.max_acceleration = max_acceleration
        self.n_members = n_members
        self.obs_dim, self.act_dim = 6, 2

    def _expand(self, x: torch.Tensor) -> torch.Tensor:
        return x.unsqueeze(0).expand(self.n_members, *x.shape) if x.dim() == 2 else x

    def transition(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        s, a = self._expand(s), self._expand(a)
        acc = self.max_acceleration * a
        norm = acc.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        acc = acc * torch.clamp(self.max_acceleration / norm, max=1.0)
        v = s[..., 2:4] + acc
        speed = v.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        v = v * torch.clamp(MAX_SPEED / speed, max=1.0)
        p = s[..., 0:2] + v
        out = (p < 0) | (p > 1)
        v = torch.where(out, torch.zeros_like(v), v)
        p = p.clamp(0, 1)
        return torch.cat([p, v, s[..., 4:6]], dim=-1)

    def _events(self, s_next: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        crash = inside_box(s_next[..., 0:2])
        success = ((s_next[..., 0:2] - s_next[..., 4:6]).norm(dim=-1) <= 0.05) & ~crash
        return crash, success

    def reward(self, s: torch.Tensor, a: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        crash, success = self._events(self._expand(s_next))
        return 100.0 * success.float() - 100.0 * crash.float()

    def termination_prob(self, s: torch.Tensor, a: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        crash, success = self._events(self._expand(s_next))
        return (crash | success).float()

    def reward_and_termination(self, s, a, s_next):
        return self.reward(s, a, s_next), self.termination_prob(s, a, s_next)


class TowardObstacle(nn.Module):
    """Full acceleration toward the obstacle's centre (``sign=1``) or away from it (``sign=-1``)."""

    def __init__(self, sign: float = 1.0) -> None:
        super().__init__()
        self.sign = sign

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        direction = CENTER - obs[..., 0:2]
        return self.sign * direction / direction.norm(dim=-1, keepdim=True).clamp_min(1e-9)


@functools.lru_cache(maxsize=1)
def oracle_data() -> dict[str, np.ndarray]:
    """PuckWorld-L exploration, every episode started near the obstacle, labelled by the oracle."""
    return stack_episodes(collect_episodes(PUCK_L, 60_000, seed=0, start_near_obstacle_prob=1.0))


@functools.lru_cache(maxsize=1)
def oracle_blocker() -> tuple[BlockerEnsemble, object]:
    """A small Blocker trained on :func:`oracle_data` (shared by the Blocker and look-ahead tests)."""
    return train_blocker(oracle_data(), BlockerConfig(hidden=64, n_layers=3, steps=4000, lr=2e-3))
