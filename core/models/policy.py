"""The deterministic actor pi_theta of STEVE/DDPG (and so of MBHI and HIRL): ``(..., obs) -> (..., act)``."""

from __future__ import annotations

import torch
from torch import nn

from core.models.normalizer import Normalizer


def mlp(in_features: int, out_features: int, hidden: int, n_layers: int) -> nn.Sequential:
    """A plain fully connected net: ``n_layers`` hidden layers of width ``hidden`` with ReLU."""
    widths = [in_features] + [hidden] * n_layers
    layers: list[nn.Module] = []
    for width_in, width_out in zip(widths[:-1], widths[1:]):
        layers += [nn.Linear(width_in, width_out), nn.ReLU()]
    layers.append(nn.Linear(widths[-1], out_features))
    return nn.Sequential(*layers)


class Actor(nn.Module):
    """DDPG-style deterministic policy with a tanh head, so actions lie in ``[-1, 1]^act_dim``.

    Observations are normalised inside (``obs_norm``, whose statistics the learner updates from its
    training batches and which the critic shares), so the actor can be applied to raw and imagined states.

    Args:
        obs_dim: observation width.
        act_dim: action width.
        hidden, n_layers: the appendix uses 4 layers of 128.
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: int = 128, n_layers: int = 4) -> None:
        super().__init__()
        self.obs_dim = obs_dim
        self.act_dim = act_dim
        self.obs_norm = Normalizer(obs_dim)
        self.net = mlp(obs_dim, act_dim, hidden, n_layers)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """``(..., obs) -> (..., act)`` in ``[-1, 1]``."""
        return torch.tanh(self.net(self.obs_norm.normalize(obs)))
