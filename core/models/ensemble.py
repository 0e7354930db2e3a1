"""Batched ensembles: every member of an ensemble in one matmul per layer.

All ensemble models of MBHI (transition, reward, termination, Q and Blocker ensembles, Eq. 1, 5, 7)
are built from :class:`EnsembleLinear`, whose weight is shaped ``(E, in, out)``, so that one
``torch.baddbmm`` evaluates every member at once (as in mbrl-lib's ensemble layer).

Shape convention, used by every ensemble in ``core``:

* input ``(B, in)``: every member sees the same batch; output ``(E, B, out)``;
* input ``(E, B, in)``: member ``e`` sees slice ``e``; output ``(E, B, out)``.

Weight storage. The weight is always indexed ``(E, in, out)``; ``storage="out_in"`` keeps each member's
matrix in memory as ``(out, in)`` (``nn.Linear``'s layout; the parameter is a transposed view of it).
``torch.baddbmm`` takes the transposed view without a copy; compiled (``torch.compile`` or ``torch.export``)
a product with a batch of at most :data:`ROW_DOT_MAX_BATCH` rows is instead written as row-by-row dot
products (in the weights' dtype: autocast does not cover them), which inductor turns into one kernel
that streams each member's matrix once: the look-ahead check of Eq. 11 runs at batch one or two, where
reading the weights is the whole cost and a batched matmul reads them at a third of the memory's speed.
The paper preset stores its transition ensemble (8 layers of 512) so (``HyperParams.transition_storage``);
the cpu preset's 64-wide nets keep ``in_out``, with which their training step is faster.
"""

from __future__ import annotations

import math
from typing import Literal, get_args

import torch
from torch import nn

WeightStorage = Literal["in_out", "out_in"]
ROW_DOT_MAX_BATCH = 4
"""The largest batch (rows per member) that a compiled ``out_in`` layer computes as row dot products
(the paper's 8 x 512 transition net, compiled: faster than the batched matmul up to 6 rows, slower at 8)."""


def row_dot_products(x: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
    """``x (E, R, in)`` times ``rows (E, out, in)`` transposed, ``(E, R, out)``, as one reduction per input
    row over the same weights: inductor fuses them into one loop that reads each weight once for all rows."""
    return torch.stack([(x[:, row, None, :] * rows).sum(-1) for row in range(x.shape[1])], dim=1)


class EnsembleLinear(nn.Module):
    """``E`` independent affine maps ``x_e W_e + b_e`` evaluated as one batched matmul.

    Args:
        n_members: ensemble size ``E``.
        in_features: input width.
        out_features: output width.
        storage: the weight's memory layout, ``in_out`` or ``out_in`` (module docstring).
    """

    def __init__(
        self, n_members: int, in_features: int, out_features: int, storage: WeightStorage = "in_out"
    ) -> None:
        super().__init__()
        if storage not in get_args(WeightStorage):
            raise ValueError(f"storage must be {' or '.join(map(repr, get_args(WeightStorage)))}, got {storage!r}")
        self.n_members = n_members
        self.in_features = in_features
        self.out_features = out_features
        self.storage = storage
        weight = torch.empty(n_members, in_features, out_features)
        if storage == "out_in":
            weight = weight.transpose(1, 2).contiguous().transpose(1, 2)
        self.weight = nn.Parameter(weight)
        self.bias = nn.Parameter(torch.empty(n_members, 1, out_features))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Each member gets its own draw of PyTorch's default ``nn.Linear`` initialisation (the same
        values in either storage)."""
        bound = 1.0 / math.sqrt(self.in_features)
        with torch.no_grad():
            self.weight.copy_(torch.empty(self.weight.shape).uniform_(-bound, bound))
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Apply every member; ``x`` is ``(B, in)`` (shared) or ``(E, B, in)`` (per member)."""
        if x.dim() == 2:
            x = x.unsqueeze(0).expand(self.n_members, -1, -1)
        if torch.compiler.is_compiling():
            if self.storage == "out_in" and x.shape[-2] <= ROW_DOT_MAX_BATCH:
                return row_dot_products(x, self.weight.transpose(1, 2)) + self.bias  # (E, out, in), contiguous
            # inductor calls baddbmm as it is, writing the broadcast bias into the output first; the bias
            # added after a bmm fuses with the activation that follows instead
            return torch.bmm(x, self.weight) + self.bias
        return torch.baddbmm(self.bias, x, self.weight)

    def extra_repr(self) -> str:
        return f"members={self.n_members}, in={self.in_features}, out={self.out_features}, storage={self.storage}"


class EnsembleMLP(nn.Module):
    """A fully connected network per member, all members batched (see module docstring).

    Args:
        n_members: ensemble size ``E``.
        in_features: input width.
        out_features: output width.
        hidden: width of every hidden layer (the appendix: 128, or 512 for the transition model).
        n_layers: number of hidden layers (the appendix: 4, or 8 for the transition model).
        activation: module class put between layers.
        storage: weight layout of every layer (module docstring).
    """

    def __init__(
        self,
        n_members: int,
        in_features: int,
        out_features: int,
        hidden: int,
        n_layers: int,
        activation: type[nn.Module] = nn.SiLU,
        storage: WeightStorage = "in_out",
    ) -> None:
        super().__init__()
        widths = [in_features] + [hidden] * n_layers
        layers: list[nn.Module] = []
        for width_in, width_out in zip(widths[:-1], widths[1:]):
            layers += [EnsembleLinear(n_members, width_in, width_out, storage), activation()]
        layers.append(EnsembleLinear(n_members, widths[-1], out_features, storage))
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
