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
    def update(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> None:
        """Merge the statistics of ``x`` ``(..., size)`` into the running ones; with ``mask`` (``x``'s
        leading shape, bool) only of the rows where it is true, without indexing (a compiled update
        keeps static shapes), and nothing changes when it is all false."""
        x = x.reshape(-1, x.shape[-1])
        keep = None  # with a mask: whether it kept any row (a tensor, so that no host sync is needed)
        if mask is None:
            n = x.shape[0]
            if n == 0:
                return
            batch_mean = x.mean(0)
            batch_m2 = ((x - batch_mean) ** 2).sum(0)
        else:
            weight = mask.reshape(-1, 1).to(x.dtype)
            n = weight.sum()
            batch_mean = (x * weight).sum(0) / n.clamp_min(1.0)
            batch_m2 = (((x - batch_mean) * weight) ** 2).sum(0)
            keep = n > 0
        for buffer, value in zip((self.count, self.mean, self.m2, self.std), self._merged(n, batch_mean, batch_m2)):
            buffer.copy_(value if keep is None else torch.where(keep, value, buffer))

    def _merged(
        self, n: int | torch.Tensor, batch_mean: torch.Tensor, batch_m2: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Count, mean, ``M2`` and std after merging a batch of ``n`` rows (Chan et al.)."""
        total = self.count + n
        delta = batch_mean - self.mean
        mean = self.mean + delta * (n / total)
        m2 = self.m2 + (batch_m2 + delta**2 * (self.count * n / total))
        return total, mean, m2, (m2 / total).sqrt().clamp_min(self.eps)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        """``(x - mean) / std``, differentiable in ``x``."""
        return (x - self.mean) / self.std

    def denormalize(self, z: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`normalize`."""
        return z * self.std + self.mean
