"""Running input/target normalisation for the learned models (Eq. 1-2 are fitted in normalised units)."""

from __future__ import annotations

import torch
from torch import nn


class Normalizer(nn.Module):
    """Per-feature running mean and standard deviation, merged batch by batch (Chan et al.'s update).

    The statistics live in buffers, so they travel with ``state_dict`` (checkpoints, resume).

    Args:
        size: number of features.
        eps: floor of the standard deviation (a constant feature is not divided by zero).
    """

    def __init__(self, size: int, eps: float = 1e-6) -> None:
        super().__init__()
        self.eps = eps
        self.register_buffer("count", torch.zeros(()))
        self.register_buffer("mean", torch.zeros(size))
        self.register_buffer("m2", torch.zeros(size))
        self.register_buffer("std", torch.ones(size))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Merge the statistics of ``x`` ``(..., size)`` into the running ones."""
        x = x.reshape(-1, x.shape[-1])
        n = x.shape[0]
        if n == 0:
            return
        batch_mean = x.mean(0)
        batch_m2 = ((x - batch_mean) ** 2).sum(0)
        total = self.count + n
        delta = batch_mean - self.mean
        self.mean += delta * (n / total)
        self.m2 += batch_m2 + delta**2 * (self.count * n / total)
        self.count.copy_(total)
        self.std.copy_((self.m2 / total).sqrt().clamp_min(self.eps))

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        """``(x - mean) / std``, differentiable in ``x``."""
        return (x - self.mean) / self.std

    def denormalize(self, z: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`normalize`."""
        return z * self.std + self.mean
