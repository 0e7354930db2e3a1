"""Trajectory optimisers for MBHI's action replacement (Section 4.3, Algorithm 1).

They know nothing of models, rewards or the Blocker (as mbrl-lib's ``trajectory_opt``): each
maximises an objective callable that maps action sequences ``(K, H, act_dim)`` in ``[-1, 1]`` to
returns ``(K,)``. :mod:`core.planning.mpc_objective` builds the MBHI objective (Eq. 12-13).

* :class:`RandomShooting` (Nagabandi et al.): uniform samples, keep the best.
* :class:`CEM` (Chua et al.): refit a diagonal Gaussian to the top ``N`` of ``K`` samples.
* :class:`GradCEM` (Algorithm 1): sample ``K`` sequences from the CEM distribution, take ``I``
  gradient-ascent steps on them through the (differentiable) objective, recompute the returns, and
  refit the CEM distribution to the top ``N``. Needs an objective that is differentiable in the actions.

Every optimiser returns the best sequence it evaluated and its return (:class:`OptimizationResult`).
``optimize(..., device=)`` keeps the sequences on the objective's device; the samples are drawn with the
given generator where it lives (the Interceptor's is on the CPU, so a plan draws the same numbers on
every device) and copied to the device, one small copy per iteration.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from pydantic import BaseModel, ConfigDict, Field

Objective = Callable[[torch.Tensor], torch.Tensor]
"""``actions (K, H, act) -> values (K,)``; Grad+CEM uses its ``gradient(actions)`` method where it has one."""


@dataclass
class OptimizationResult:
    """The best action sequence found, ``(H, act_dim)``, its return, and how many sequences were scored."""

    actions: torch.Tensor
    value: float
    n_evaluations: int


class RandomShootingConfig(BaseModel):
    """Random shooting: ``random_samples`` uniform sequences, scored in chunks of ``chunk`` (Figure 8: 3200)."""

    model_config = ConfigDict(extra="forbid")
    random_samples: int = Field(3200, ge=1)
    chunk: int = Field(3200, ge=1)


class CEMConfig(BaseModel):
    """Cross-entropy method (Figure 8: 25 iterations of 128 samples).

    The fields take the run's names (``core.config.HyperParams``), as every config the planner reads.

    Attributes:
        mpc_iterations: ``T``, refits of the sampling distribution. mpc_candidates: ``K`` samples per
        iteration. elites: ``N``, the top sequences refitted to. alpha: weight kept on the old mean and std.
        initial_std: std of the first distribution (actions live in ``[-1, 1]``). min_std: floor.
    """

    model_config = ConfigDict(extra="forbid")
    mpc_iterations: int = Field(25, ge=1)
    mpc_candidates: int = Field(128, ge=2)
    elites: int = Field(16, ge=1)
    alpha: float = Field(0.1, ge=0, lt=1)
    initial_std: float = Field(0.5, gt=0)
    min_std: float = Field(0.02, ge=0)


class GradCEMConfig(CEMConfig):
    """Grad+CEM, Algorithm 1 (appendix: 5 iterations plus 5 gradient steps of 128 samples).

    Attributes:
        mpc_gradient_steps: ``I``, gradient-ascent steps per iteration. grad_lr: Adam step on the actions.
    """

    mpc_iterations: int = Field(5, ge=1)
    mpc_gradient_steps: int = Field(5, ge=1)
    grad_lr: float = Field(0.1, gt=0)


def _check(objective_value: torch.Tensor, k: int) -> torch.Tensor:
    if objective_value.shape != (k,):
        raise ValueError(f"the objective must return one value per sequence, shape ({k},), got {tuple(objective_value.shape)}")
    return objective_value


def _draw(
    draw, shape: tuple[int, ...], generator: torch.Generator | None, device: torch.device | str
) -> torch.Tensor:
    """``draw(*shape)`` (``torch.rand`` or ``torch.randn``) from ``generator`` on its own device, on ``device``."""
    return draw(*shape, generator=generator, device=generator.device if generator is not None else device).to(device)


def _check_shape(horizon: int, act_dim: int) -> None:
    if horizon < 1 or act_dim < 1:
        raise ValueError(f"horizon and act_dim must be positive, got horizon={horizon}, act_dim={act_dim}")


def actions_gradient(objective: Objective, actions: torch.Tensor, k: int) -> torch.Tensor:
    """The gradient of ``objective(actions).sum()`` in the actions alone (never the models' weights'): the
    objective's own ``gradient(actions)`` where it has one (``core.planning.plan_program``'s compiled
    program), else autograd's."""
    if hasattr(objective, "gradient"):
        return objective.gradient(actions)
    with torch.enable_grad():
        leaf = actions.detach().requires_grad_(True)
        (grad,) = torch.autograd.grad(_check(objective(leaf), k).sum(), leaf)
    return grad


class RandomShooting:
    """Uniform random search over ``[-1, 1]^(H x act_dim)``."""

    def __init__(self, config: RandomShootingConfig | None = None) -> None:
        self.config = config or RandomShootingConfig()

    def optimize(
        self,
        objective: Objective,
        horizon: int,
        act_dim: int,
        *,
        initial_mean: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        device: torch.device | str = "cpu",
    ) -> OptimizationResult:
        """Score ``random_samples`` uniform sequences on ``device`` and return the best (``initial_mean`` is
        accepted for a common signature; uniform search has no distribution to warm-start)."""
        _check_shape(horizon, act_dim)
        best_value, best = -float("inf"), None
        remaining = self.config.random_samples
        with torch.no_grad():
            while remaining > 0:
                k = min(remaining, self.config.chunk)
                samples = _draw(torch.rand, (k, horizon, act_dim), generator, device) * 2 - 1
                values = _check(objective(samples), k)
                i = int(values.argmax())
                if float(values[i]) > best_value:
                    best_value, best = float(values[i]), samples[i]
                remaining -= k
        return OptimizationResult(best, best_value, self.config.random_samples)


class CEM:
    """Cross-entropy method with a diagonal Gaussian clamped to ``[-1, 1]``.

    :meth:`optimize` is :meth:`prepare` (the first distribution and every iteration's noise, drawn up
    front in the order the iterations use them) and :meth:`search`, tensor operations with no host round
    trip, around the objective (compiled by ``core.planning.plan_program``).
    """

    def __init__(self, config: CEMConfig | None = None) -> None:
        self.config = config or CEMConfig()
        if self.config.elites > self.config.mpc_candidates:
            raise ValueError(f"elites ({self.config.elites}) cannot exceed mpc_candidates ({self.config.mpc_candidates})")

    def prepare(
        self,
        horizon: int,
        act_dim: int,
        *,
        initial_mean: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        device: torch.device | str = "cpu",
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The first mean and std ``(H, act)`` and the standard normal noise of every iteration
        ``(mpc_iterations, K, H, act)``, on ``device``."""
        _check_shape(horizon, act_dim)
        if initial_mean is None:
            mean = torch.zeros(horizon, act_dim, device=device)
        else:
            mean = torch.as_tensor(initial_mean, dtype=torch.float32).to(device).clone()
            if mean.shape != (horizon, act_dim):
                raise ValueError(f"initial_mean must be ({horizon}, {act_dim}), got {tuple(mean.shape)}")
        std = torch.full((horizon, act_dim), self.config.initial_std, device=device)
        shape = (self.config.mpc_candidates, horizon, act_dim)
        noise = torch.stack([_draw(torch.randn, shape, generator, device) for _ in range(self.config.mpc_iterations)])
        return mean, std, noise

    def _refit(
        self, mean: torch.Tensor, std: torch.Tensor, samples: torch.Tensor, values: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        elites = samples[values.topk(self.config.elites).indices]
        alpha = self.config.alpha
        new_mean = alpha * mean + (1 - alpha) * elites.mean(0)
        new_std = alpha * std + (1 - alpha) * elites.std(0, unbiased=False)
        return new_mean, new_std.clamp_min(self.config.min_std)

    def _improve(self, objective: Objective, samples: torch.Tensor) -> torch.Tensor:
        """What an iteration does to its samples before they are scored: nothing, for CEM."""
        return samples

    def search(
        self, objective: Objective, mean: torch.Tensor, std: torch.Tensor, noise: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Every iteration: sample ``mean + std * noise[i]`` (clamped), improve (:meth:`_improve`), score,
        refit on the top ``N``. Returns the best sequence scored ``(H, act)`` and its value ``()``; the first
        of equal values wins, as in a scan with ``>``."""
        best, best_value = mean, torch.full((), -float("inf"), device=mean.device)
        k = self.config.mpc_candidates
        with torch.no_grad():  # a gradient in _improve is torch.func's, which this does not switch off
            for iteration_noise in noise:
                samples = self._improve(objective, (mean + std * iteration_noise).clamp(-1.0, 1.0))
                values = _check(objective(samples), k)
                value, i = values.max(0)
                better = value > best_value
                best = torch.where(better, samples.index_select(0, i.reshape(1))[0], best)
                best_value = torch.where(better, value, best_value)
                mean, std = self._refit(mean, std, samples, values)
        return best, best_value

    @property
    def evaluations(self) -> int:
        """Sequences scored by one :meth:`search`."""
        return self.config.mpc_iterations * self.config.mpc_candidates

    def optimize(
        self,
        objective: Objective,
        horizon: int,
        act_dim: int,
        *,
        initial_mean: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        device: torch.device | str = "cpu",
    ) -> OptimizationResult:
        """:meth:`prepare`, then :meth:`search`: return the best sequence scored."""
        mean, std, noise = self.prepare(horizon, act_dim, initial_mean=initial_mean, generator=generator, device=device)
        best, best_value = self.search(objective, mean, std, noise)
        return OptimizationResult(best, float(best_value), self.evaluations)


class GradCEM(CEM):
    """Grad+CEM (Algorithm 1): CEM whose samples first climb the objective's gradient."""

    config: GradCEMConfig

    def __init__(self, config: GradCEMConfig | None = None) -> None:
        super().__init__(config or GradCEMConfig())

    def _improve(self, objective: Objective, samples: torch.Tensor) -> torch.Tensor:
        """Algorithm 1's inner loop: ``I`` steps of Adam ascent on the samples (``torch.optim.Adam``'s
        arithmetic with ``maximize``, written out so that it compiles), each projected onto ``[-1, 1]``.
        Sequences are independent, so the gradient of the values' sum is each one's."""
        lr, (beta1, beta2), eps = self.config.grad_lr, (0.9, 0.999), 1e-8
        actions = samples
        exp_avg, exp_avg_sq = torch.zeros_like(samples), torch.zeros_like(samples)
        for step in range(1, self.config.mpc_gradient_steps + 1):
            grad = -actions_gradient(objective, actions, self.config.mpc_candidates)  # maximize
            exp_avg = exp_avg.lerp(grad, 1 - beta1)
            exp_avg_sq = exp_avg_sq.mul(beta2).addcmul(grad, grad, value=1 - beta2)
            denom = (exp_avg_sq.sqrt() / (1 - beta2**step) ** 0.5).add(eps)
            actions = actions.addcdiv(exp_avg, denom, value=-lr / (1 - beta1**step)).clamp(-1.0, 1.0)
        return actions

    @property
    def evaluations(self) -> int:
        """Sequences scored by one :meth:`search`: ``I`` gradient steps and one scoring per iteration."""
        return self.config.mpc_iterations * (self.config.mpc_gradient_steps + 1) * self.config.mpc_candidates


def make_optimizer(method: str, config: RandomShootingConfig | CEMConfig | GradCEMConfig | None = None):
    """The optimiser named ``random``, ``cem`` or ``grad_cem`` (with its config or the defaults)."""
    classes = {"random": RandomShooting, "cem": CEM, "grad_cem": GradCEM}
    if method not in classes:
        raise ValueError(f"unknown MPC method {method!r}; choose one of {sorted(classes)}")
    return classes[method](config)
