"""Batched ensembles: every member of an ensemble in one matmul per layer.

All ensemble models of MBHI (transition, reward, termination, Q and Blocker ensembles, Eq. 1, 5, 7)
are built from :class:`EnsembleLinear`, whose weight is shaped ``(E, in, out)``, so that one
``torch.baddbmm`` evaluates every member at once (as in mbrl-lib's ensemble layer).

Shape convention, used by every ensemble in ``core``:

* input ``(B, in)``: every member sees the same batch; output ``(E, B, out)``;
* input ``(E, B, in)``: member ``e`` sees slice ``e``; output ``(E, B, out)``.
"""

from __future__ import annotations

import math

import torch
from torch import nn


class EnsembleLinear(nn.Module):
    """``E`` independent affine maps ``x_e W_e + b_e`` evaluated as one batched matmul.

    Args:
        n_members: ensemble size ``E``.
        in_features: input width.
        out_features: output width.
    """

    def __init__(self, n_members: int, in_features: int, out_features: int) -> None:
        super().__init__()
        self.n_members = n_members
        self.in_features = in_features
        self.out_features = out_features
        self.weight = nn.Parameter(torch.empty(n_members, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(n_members, 1, out_features))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Each member gets its own draw of PyTorch's default ``nn.Linear`` initialisation."""
        bound = 1.0 / math.sqrt(self.in_features)
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Apply every member; ``x`` is ``(B, in)`` (shared) or ``(E, B, in)`` (per member)."""
        if x.dim() == 2:
            x = x.unsqueeze(0).expand(self.n_members, -1, -1)
        return torch.baddbmm(self.bias, x, self.weight)

    def extra_repr(self) -> str:
        return f"members={self.n_members}, in={self.in_features}, out={self.out_features}"


class EnsembleMLP(nn.Module):
    """A fully connected network per member, all members batched (see module docstring).

    Args:
        n_members: ensemble size ``E``.
        in_features: input width.
        out_features: output width.
        hidden: width of every hidden layer (the appendix: 128, or 512 for the transition model).
        n_layers: number of hidden layers (the appendix: 4, or 8 for the transition model).
        activation: module class put between layers.
    """

    def __init__(
        self,
        n_members: int,
        in_features: int,
        out_features: int,
        hidden: int,
        n_layers: int,
        activation: type[nn.Module] = nn.SiLU,
    ) -> None:
        super().__init__()
        widths = [in_features] + [hidden] * n_layers
        layers: list[nn.Module] = []
        for width_in, width_out in zip(widths[:-1], widths[1:]):
            layers += [EnsembleLinear(n_members, width_in, width_out), activation()]
        layers.append(EnsembleLinear(n_members, widths[-1], out_features))
        self.net = nn.Sequential(*layers)
        self.n_members = n_members

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, in)`` or ``(E, B, in)`` -> ``(E, B, out)``."""
        return self.net(x)

    def member(self, index: int) -> nn.Sequential:
        """Member ``index`` as a plain ``nn.Sequential`` of ``nn.Linear`` (for tests and export)."""
        modules: list[nn.Module] = []
        for layer in self.net:
            if isinstance(layer, EnsembleLinear):
                linear = nn.Linear(layer.in_features, layer.out_features)
                with torch.no_grad():
                    linear.weight.copy_(layer.weight[index].T)
                    linear.bias.copy_(layer.bias[index, 0])
                modules.append(linear)
            else:
                modules.append(type(layer)())
        return nn.Sequential(*modules)
