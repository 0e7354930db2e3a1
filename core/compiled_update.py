"""The training updates compiled whole: loss, gradient and Adam step as one inductor program (issue 15).

At the cpu preset a training step is a few hundred small kernels, and about half of its time is the
per-operator cost of dispatch, autograd's graph and the optimiser's bookkeeping, not arithmetic
(docs/performance.md). Compiling the loss alone (``torch.compile`` of the forward, autograd's backward
compiled beside it) left the backward's and the optimiser's calls eager. Here the update is written as
one pure function of tensors: the gradient comes from ``torch.func.grad`` (a function transform, traced
into the same graph as the forward), the Adam step is written out (:func:`adam_step_`), and inductor
compiles all of it, with its C++ wrapper, into one program per update that mutates the parameters and
the optimiser's moments in place.

The optimiser's state stays the ``torch.optim.Adam``'s own (``exp_avg``, ``exp_avg_sq``, ``step``), so
checkpoints and resumes are the eager path's. The numbers equal the eager update's up to the order of
float summation (inductor's kernels), so a compiled run is not the eager run to the digit; the eager
update stays the reference and the fallback: where compiling fails (no C++ compiler) the update warns
once and runs eagerly from then on, as the compiled check does (``core.safety.interceptor``).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from typing import Any

import torch
from torch import nn
from torch.utils._python_dispatch import _get_current_dispatch_mode


def adam_state(optimizer: torch.optim.Adam) -> tuple[list[torch.Tensor], ...]:
    """The parameters of ``optimizer`` (detached aliases) and its ``exp_avg``, ``exp_avg_sq`` and
    ``step`` tensors, created as ``torch.optim.Adam`` creates them before its first step.

    Only plain Adam is written out: one parameter group, no weight decay, no amsgrad, no maximize.
    """
    if len(optimizer.param_groups) != 1:
        raise ValueError(f"the compiled update handles one parameter group, got {len(optimizer.param_groups)}")
    group = optimizer.param_groups[0]
    if group["weight_decay"] or group["amsgrad"] or group["maximize"]:
        raise ValueError("the compiled update writes out plain Adam: no weight decay, amsgrad or maximize")
    params, exp_avgs, exp_avg_sqs, steps = [], [], [], []
    for param in group["params"]:
        state = optimizer.state[param]
        if not state:
            state["step"] = torch.zeros((), dtype=torch.float32, device=param.device)
            state["exp_avg"] = torch.zeros_like(param, memory_format=torch.preserve_format)
            state["exp_avg_sq"] = torch.zeros_like(param, memory_format=torch.preserve_format)
        params.append(param.detach())
        exp_avgs.append(state["exp_avg"])
        exp_avg_sqs.append(state["exp_avg_sq"])
        steps.append(state["step"])
    return params, exp_avgs, exp_avg_sqs, steps


def adam_hyperparameters(optimizer: torch.optim.Adam) -> tuple[float, float, float, float]:
    """``(lr, beta1, beta2, eps)`` of the optimiser's only group."""
    group = optimizer.param_groups[0]
    beta1, beta2 = group["betas"]
    return float(group["lr"]), float(beta1), float(beta2), float(group["eps"])


def adam_step_(
    state: tuple[list[torch.Tensor], ...], grads: Sequence[torch.Tensor], hyper: tuple[float, float, float, float]
) -> None:
    """One step of Adam (Kingma and Ba; ``torch.optim.Adam``'s arithmetic) on ``state`` from
    :func:`adam_state`, in place: ``m <- b1 m + (1 - b1) g``, ``v <- b2 v + (1 - b2) g^2``,
    ``p <- p - lr / (1 - b1^t) * m / (sqrt(v / (1 - b2^t)) + eps)``."""
    lr, beta1, beta2, eps = hyper
    params, exp_avgs, exp_avg_sqs, steps = state
    for param, grad, exp_avg, exp_avg_sq, step in zip(params, grads, exp_avgs, exp_avg_sqs, steps):
        step.add_(1)
        exp_avg.lerp_(grad, 1 - beta1)
        exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
        bias_correction2_sqrt = (1 - beta2**step).sqrt()
        denom = exp_avg_sq.sqrt() / bias_correction2_sqrt + eps
        param.sub_(exp_avg / denom * (lr / (1 - beta1**step)))


class _Objective(nn.Module):
    """``loss(owner, *args)`` as a module, so that ``torch.func.functional_call`` can swap the owner's
    parameters for the tensors a gradient is taken with respect to."""

    def __init__(self, owner: nn.Module, loss: Callable[..., Any]) -> None:
        super().__init__()
        self.owner = owner
        self.loss = loss

    def forward(self, *args: Any) -> Any:
        return self.loss(self.owner, *args)


class ParameterGradient:
    """``(gradient, (loss, aux))`` of ``loss(owner, *args)``, the gradient with respect to ``module``'s
    parameters taken at given tensors, by ``torch.func.grad_and_value``.

    Args:
        owner: the module ``loss`` reads; its other parameters enter as they are (no gradient).
        loss: ``loss(owner, *args) -> (scalar, aux)``.
        module: ``owner`` or one of its submodules; ``params`` of a call are in ``module.parameters()`` order.
    """

    def __init__(self, owner: nn.Module, loss: Callable[..., tuple[torch.Tensor, Any]], module: nn.Module) -> None:
        self._objective = _Objective(owner, loss)
        path = next(name for name, sub in owner.named_modules() if sub is module)
        prefix = f"owner.{path}." if path else "owner."
        self._names = [prefix + name for name, _ in module.named_parameters()]

    def _value(self, params: list[torch.Tensor], *args: Any) -> tuple[torch.Tensor, Any]:
        return torch.func.functional_call(self._objective, dict(zip(self._names, params)), args)

    def __call__(self, params: Sequence[torch.Tensor], *args: Any) -> tuple[list[torch.Tensor], tuple[torch.Tensor, Any]]:
        return torch.func.grad_and_value(self._value, has_aux=True)(list(params), *args)


class CompiledUpdate:
    """``function(*args)`` compiled by inductor (whole graph, C++ wrapper) at its first call, run under
    ``torch.no_grad`` (the gradients inside are ``torch.func``'s); if compiling fails, a warning, and
    ``fallback(*args)``, the eager update, from then on.

    Args:
        function: a pure tensor function (an update mutates its state arguments in place; the MPC plan's
            objective of ``core.planning.plan_program`` only returns).
        fallback: the eager update with the same arguments and results.
        name: what the warning calls it.
    """

    def __init__(self, function: Callable[..., Any], fallback: Callable[..., Any], name: str) -> None:
        self._compiled = torch.compile(function, fullgraph=True, dynamic=False, options={"cpp_wrapper": True})
        self._fallback = fallback
        self.name = name
        self.compiled = True

    def __call__(self, *args: Any) -> Any:
        # under a dispatch mode (a FLOP counter, a debug mode) Dynamo compiles nothing: such a call runs
        # eagerly, and the next one compiled again
        if self.compiled and _get_current_dispatch_mode() is None:
            try:
                with torch.no_grad():
                    return self._compiled(*args)
            except Exception as error:  # noqa: BLE001 -- a failed compile leaves the eager update, which is exact
                warnings.warn(f"compiling the {self.name} failed, running it eagerly: {error}", stacklevel=2)
                self.compiled = False
        return self._fallback(*args)
