"""The training updates compiled whole: loss, gradient and Adam step as one program (issue 15).

At the cpu preset a training step is a few hundred small kernels, and about half of its time is the
per-operator cost of dispatch, autograd's graph and the optimiser's bookkeeping, not arithmetic
(docs/performance.md). Compiling the loss alone (``torch.compile`` of the forward, autograd's backward
compiled beside it) left the backward's and the optimiser's calls eager. Here the update is written as
one pure function of tensors: the gradient comes from ``torch.func.grad`` (a function transform, traced
into the same graph as the forward), the Adam step is written out (:func:`adam_step_`), and
AOTInductor compiles all of it into one C++ program per update (:class:`AheadOfTimeUpdate`) that writes
the parameters and the optimiser's moments in place, kept between runs as the look-ahead check's is.

The optimiser's state stays the ``torch.optim.Adam``'s own (``exp_avg``, ``exp_avg_sq``, ``step``), so
checkpoints and resumes are the eager path's. The numbers equal the eager update's up to the order of
float summation (inductor's kernels), so a compiled run is not the eager run to the digit; the eager
update stays the reference and the fallback: where compiling fails (no C++ compiler) the update warns
once and runs eagerly from then on, as the compiled check does (``core.safety.interceptor``).
:class:`CompiledUpdate` (``torch.compile``, the same fallback) runs the MPC objective's programs."""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import torch
from torch import nn
from torch.utils._python_dispatch import _get_current_dispatch_mode
from torch.utils._pytree import TreeSpec, tree_flatten, tree_unflatten

from core.ahead_of_time import AheadOfTimeFunction


def adam_state(optimizer: torch.optim.Adam) -> tuple[list[torch.Tensor], ...]:
    """The ``exp_avg``, ``exp_avg_sq`` and ``step`` tensors of ``optimizer``'s parameters, created as
    ``torch.optim.Adam`` creates them before its first step. The parameters themselves are read from
    their module by the update (:func:`adam_step_`): an ahead-of-time program takes every tensor once.

    Only plain Adam is written out: one parameter group, no weight decay, no amsgrad, no maximize.
    """
    if len(optimizer.param_groups) != 1:
        raise ValueError(f"the compiled update handles one parameter group, got {len(optimizer.param_groups)}")
    group = optimizer.param_groups[0]
    if group["weight_decay"] or group["amsgrad"] or group["maximize"]:
        raise ValueError("the compiled update writes out plain Adam: no weight decay, amsgrad or maximize")
    exp_avgs, exp_avg_sqs, steps = [], [], []
    for param in group["params"]:
        state = optimizer.state[param]
        if not state:
            state["step"] = torch.zeros((), dtype=torch.float32, device=param.device)
            state["exp_avg"] = torch.zeros_like(param, memory_format=torch.preserve_format)
            state["exp_avg_sq"] = torch.zeros_like(param, memory_format=torch.preserve_format)
        exp_avgs.append(state["exp_avg"])
        exp_avg_sqs.append(state["exp_avg_sq"])
        steps.append(state["step"])
    return exp_avgs, exp_avg_sqs, steps


def adam_hyperparameters(optimizer: torch.optim.Adam) -> tuple[float, float, float, float]:
    """``(lr, beta1, beta2, eps)`` of the optimiser's only group."""
    group = optimizer.param_groups[0]
    beta1, beta2 = group["betas"]
    return float(group["lr"]), float(beta1), float(beta2), float(group["eps"])


def adam_step_(
    params: Sequence[torch.Tensor], state: tuple[list[torch.Tensor], ...], grads: Sequence[torch.Tensor],
    hyper: tuple[float, float, float, float],
) -> None:
    """One step of Adam (Kingma and Ba; ``torch.optim.Adam``'s arithmetic) on ``params`` (in the
    optimiser's order) and their ``state`` from :func:`adam_state`, in place:
    ``m <- b1 m + (1 - b1) g``, ``v <- b2 v + (1 - b2) g^2``,
    ``p <- p - lr / (1 - b1^t) * m / (sqrt(v / (1 - b2^t)) + eps)``."""
    lr, beta1, beta2, eps = hyper
    exp_avgs, exp_avg_sqs, steps = state
    with torch.no_grad():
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


class _WithEagerFallback:
    """``compiled(*args)`` with its eager twin: if a call fails (no C++ compiler, an unsupported
    operation), a warning, and ``fallback(*args)`` from then on. Under a dispatch mode (a FLOP counter, a
    debug mode), which a compiled program would not show its operations to, a call runs eagerly, and the
    next one compiled again."""

    def __init__(self, compiled: Callable[..., Any], fallback: Callable[..., Any], name: str) -> None:
        self._compiled = compiled
        self._fallback = fallback
        self.name = name
        self.compiled = True

    def __call__(self, *args: Any) -> Any:
        if self.compiled and _get_current_dispatch_mode() is None:
            try:
                return self._compiled(*args)
            except Exception as error:  # noqa: BLE001 -- a failed compile leaves the eager twin, which is exact
                warnings.warn(f"compiling the {self.name} failed, running it eagerly: {error}", stacklevel=2)
                self.compiled = False
        return self._fallback(*args)


class CompiledUpdate(_WithEagerFallback):
    """``function(*args)`` compiled by inductor (``torch.compile``: whole graph, C++ wrapper) at its first
    call, run under ``torch.no_grad`` (the gradients inside are ``torch.func``'s), with the eager
    ``fallback`` of :class:`_WithEagerFallback`: the MPC objective's programs (``core.planning.plan_program``).

    Args:
        function: a pure tensor function.
        fallback: the eager function with the same arguments and results.
        name: what the warning calls it.
    """

    def __init__(self, function: Callable[..., Any], fallback: Callable[..., Any], name: str) -> None:
        compiled = torch.compile(function, fullgraph=True, dynamic=False, options={"cpp_wrapper": True})
        super().__init__(torch.no_grad()(compiled), fallback, name)


class AheadOfTimeUpdate(_WithEagerFallback):
    """A training update ``function(*args)`` compiled ahead of time (AOTInductor) at its first call:
    loss, ``torch.func`` gradient and Adam step as one C++ program that writes the parameters, the
    moments and the normalisers' statistics in place (``core.ahead_of_time``, kept between runs), with
    the eager ``fallback`` of :class:`_WithEagerFallback`.

    Against ``torch.compile`` a call skips Dynamo's guards and AOTAutograd's wrappers (docs/decisions.md,
    "Figures behind the code's choices"). ``args`` holds tensors,
    lists, tuples and dicts of them, modules and fixed values: its tensors are the program's inputs at the
    shapes of the first call (other shapes build another program); its modules (the dynamics a STEVE
    update reads) join ``owner`` as modules whose tensors are read where they are held now, and the
    program is built for those very modules.

    Args:
        function: the update as a pure tensor function that writes its state in place.
        fallback: the eager update with the same arguments and results.
        name: what the warning calls it.
        owner: the module whose parameters and buffers the update reads and writes.
    """

    def __init__(self, function: Callable[..., Any], fallback: Callable[..., Any], name: str, owner: nn.Module) -> None:
        super().__init__(self._run, fallback, name)
        self._function = function
        self._owner = owner
        self._programs: dict[Any, tuple[AheadOfTimeFunction, TreeSpec]] = {}

    def _run(self, *args: Any) -> Any:
        """The program built for ``args``' layout (built at the first call of that layout) run on them."""
        tensors: list[torch.Tensor] = []
        key = _tensors_and_layout(args, tensors)
        if key not in self._programs:
            self._programs[key] = self._build(args, tensors)
        program, out_spec = self._programs[key]
        return tree_unflatten(program(*tensors), out_spec)

    def _build(self, args: tuple, tensors: list[torch.Tensor]) -> tuple[AheadOfTimeFunction, TreeSpec]:
        """The program for ``args`` and the structure of its results (seen while it is traced)."""
        out_spec: list = [None]

        def flat_function(*inputs: torch.Tensor) -> tuple[torch.Tensor, ...]:
            results, out_spec[0] = tree_flatten(self._function(*_with_tensors(args, iter(inputs))))
            return tuple(results)

        modules: list[nn.Module] = []
        _tensors_and_layout(args, [], modules)
        with torch.no_grad():
            program = AheadOfTimeFunction(flat_function, [self._owner, *modules], tensors, through_aten=True)
        return program, out_spec[0]


def _tensors_and_layout(tree: Any, tensors: list[torch.Tensor], modules: list[nn.Module] | None = None) -> Any:
    """Append the tensors of ``tree`` (tensors, and lists, tuples and dicts of them) to ``tensors`` in
    order, and the modules in it to ``modules``; return a hashable description of the rest: the
    containers and their keys, each tensor's shape, strides, dtype and device, the other leaves
    themselves (a program is built for one such description). A few dozen microseconds where ``torch.utils._pytree``
    takes some hundreds for an update's hundred tensors."""
    if isinstance(tree, torch.Tensor):
        tensors.append(tree)
        return tree.shape, tree.stride(), tree.dtype, tree.device
    if isinstance(tree, (list, tuple)):
        return type(tree), tuple(_tensors_and_layout(item, tensors, modules) for item in tree)
    if isinstance(tree, dict):
        return dict, tuple(tree), tuple(_tensors_and_layout(value, tensors, modules) for value in tree.values())
    if modules is not None and isinstance(tree, nn.Module):
        modules.append(tree)
    return tree


def _with_tensors(tree: Any, given: Iterator[torch.Tensor]) -> Any:
    """``tree`` with its tensors replaced, in :func:`_tensors_and_layout`'s order, by the ``given`` ones."""
    if isinstance(tree, torch.Tensor):
        return next(given)
    if isinstance(tree, (list, tuple)):
        return type(tree)(_with_tensors(item, given) for item in tree)
    if isinstance(tree, dict):
        return {key: _with_tensors(value, given) for key, value in tree.items()}
    return tree
