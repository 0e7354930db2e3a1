"""The MPC objective and its gradient in the actions, each compiled as one inductor program (issue 15's plan).

At the cpu preset a Grad+CEM plan (3 iterations of 2 gradient steps and a scoring, 64 candidates, a
10-step horizon) is 9 rollouts of the transition, reward, termination and Blocker ensembles and 6
backward passes through them: thousands of small kernels whose dispatch, not their arithmetic, is the
cost. On Reacher the check blocks a few percent of the env steps, and the plans took three quarters of an
MBHI run's time (docs/performance.md). :class:`PlanProgram` compiles two functions of tensors with
:class:`core.compiled_update.CompiledUpdate` (the same fallback: a failed compile warns once and runs
eagerly from then on): Eq. 12's value of a batch of action sequences from a start state, and its
gradient in the actions (``torch.func.grad``, traced with the rollout into one program). The optimiser's
loop around them (:meth:`core.planning.mpc.CEM.search`) stays eager: a few dozen small tensor operations a
plan, no host round trip. Compiling the whole plan as one program unrolls 9 rollouts and 6 backward
passes into one graph that gcc takes minutes to build; these two take seconds.

The fit behind ``u`` of Eq. 13 enters as tensors (:func:`core.safety.unsafe_density.leave_one_out_kl`), so
the run's new unsafe states refit it without a recompile; the models' weights are the programs' inputs, so
training them does not recompile either. Compiled values differ from the eager objective's by the order of
float summation in inductor's kernels, so a compiled plan can pick another of two near-equal candidates.
"""

from __future__ import annotations

import torch

from core.compiled_update import CompiledUpdate
from core.planning.mpc import actions_gradient
from core.planning.mpc_objective import MPCObjective, MPCObjectiveConfig
from core.safety.unsafe_density import leave_one_out_kl


class PlanProgram:
    """The compiled value and gradient of one MPC objective (terms and weights fixed).

    Args:
        owner: what holds ``dynamics`` and ``blocker`` (the Interceptor); read at every call, so a
            replaced Blocker is planned with (the programs recompile for it).
        objective_config: the objective's terms and weights; with ``u`` in its terms, :meth:`objective`
            takes the fit of :meth:`core.safety.unsafe_density.UnsafeDensity.fit_on`.
    """

    def __init__(self, owner, objective_config: MPCObjectiveConfig) -> None:
        self.owner, self.objective_config = owner, objective_config
        self._value = CompiledUpdate(self._eager_value, self._eager_value, "MPC objective")
        self._gradient = CompiledUpdate(self._functional_gradient, self._eager_gradient, "MPC objective's gradient")

    @property
    def compiled(self) -> bool:
        """Whether both programs run compiled (no compile has failed)."""
        return self._value.compiled and self._gradient.compiled

    def objective(self, s0: torch.Tensor, *u_fit: torch.Tensor) -> ProgramObjective:
        """The objective from the start state ``s0`` ``(obs,)`` for :mod:`core.planning.mpc`'s optimisers."""
        return ProgramObjective(self, s0, u_fit)

    def _eager_value(self, s0: torch.Tensor, actions: torch.Tensor, *u_fit: torch.Tensor) -> torch.Tensor:
        unsafe_density = (lambda s: leave_one_out_kl(s, *u_fit)) if u_fit else None
        objective = MPCObjective(self.owner.dynamics, self.owner.blocker, unsafe_density, s0, self.objective_config)
        return objective(actions).float()

    def _functional_gradient(self, s0: torch.Tensor, actions: torch.Tensor, *u_fit: torch.Tensor) -> torch.Tensor:
        return torch.func.grad(lambda a: self._eager_value(s0, a, *u_fit).sum())(actions)

    def _eager_gradient(self, s0: torch.Tensor, actions: torch.Tensor, *u_fit: torch.Tensor) -> torch.Tensor:
        return actions_gradient(lambda a: self._eager_value(s0, a, *u_fit), actions, actions.shape[0])


class ProgramObjective:
    """``actions (K, H, act) -> values (K,)`` and ``gradient(actions)`` through a :class:`PlanProgram`."""

    def __init__(self, program: PlanProgram, s0: torch.Tensor, u_fit: tuple[torch.Tensor, ...]) -> None:
        self.program, self.s0, self.u_fit = program, s0, u_fit

    def __call__(self, actions: torch.Tensor) -> torch.Tensor:
        return self.program._value(self.s0, actions, *self.u_fit)

    def gradient(self, actions: torch.Tensor) -> torch.Tensor:
        """The gradient of the values' sum in the actions (each sequence's own: they are independent)."""
        return self.program._gradient(self.s0, actions, *self.u_fit)
