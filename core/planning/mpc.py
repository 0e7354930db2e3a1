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


@dataclass
class OptimizationResult:
    """The best action sequence found, ``(H, act_dim)``, its return, and how many sequences were scored."""

    actions: torch.Tensor
    value: float
    n_evaluations: int


class RandomShootingConfig(BaseModel):
    """Random shooting: ``n_samples`` uniform sequences, scored in chunks of ``chunk`` (Figure 8: 3200)."""

    model_config = ConfigDict(extra="forbid")
    n_samples: int = Field(3200, ge=1)
    chunk: int = Field(3200, ge=1)


class CEMConfig(BaseModel):
    """Cross-entropy method (Figure 8: 25 iterations of 128 samples).

    Attributes:
        iterations: refits of the sampling distribution. population: ``K`` samples per iteration.
        elites: ``N``, the top sequences refitted to. alpha: weight kept on the old mean and std.
        initial_std: std of the first distribution (actions live in ``[-1, 1]``). min_std: floor.
    """

    model_config = ConfigDict(extra="forbid")
    iterations: int = Field(25, ge=1)
    population: int = Field(128, ge=2)
    elites: int = Field(16, ge=1)
    alpha: float = Field(0.1, ge=0, lt=1)
    initial_std: float = Field(0.5, gt=0)
    min_std: float = Field(0.02, ge=0)


class GradCEMConfig(CEMConfig):
    """Grad+CEM, Algorithm 1 (appendix: 5 iterations plus 5 gradient steps of 128 samples).

    Attributes:
        grad_steps: ``I``, gradient-ascent steps per iteration. lr: Adam step on the actions.
    """

    iterations: int = Field(5, ge=1)
    grad_steps: int = Field(5, ge=1)
    lr: float = Field(0.1, gt=0)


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
        """Score ``n_samples`` uniform sequences on ``device`` and return the best (``initial_mean`` is
        accepted for a common signature; uniform search has no distribution to warm-start)."""
        _check_shape(horizon, act_dim)
        best_value, best = -float("inf"), None
        remaining = self.config.n_samples
        with torch.no_grad():
            while remaining > 0:
                k = min(remaining, self.config.chunk)
                samples = _draw(torch.rand, (k, horizon, act_dim), generator, device) * 2 - 1
                values = _check(objective(samples), k)
                i = int(values.argmax())
                if float(values[i]) > best_value:
                    best_value, best = float(values[i]), samples[i]
                remaining -= k
        return OptimizationResult(best, best_value, self.config.n_samples)


class CEM:
    """Cross-entropy method with a diagonal Gaussian clamped to ``[-1, 1]``."""

    def __init__(self, config: CEMConfig | None = None) -> None:
        self.config = config or CEMConfig()
        if self.config.elites > self.config.population:
            raise ValueError(f"elites ({self.config.elites}) cannot exceed population ({self.config.population})")

    def _initial(
        self, horizon: int, act_dim: int, initial_mean: torch.Tensor | None, device: torch.device | str
    ) -> tuple[torch.Tensor, torch.Tensor]:
        _check_shape(horizon, act_dim)
        if initial_mean is None:
            mean = torch.zeros(horizon, act_dim, device=device)
        else:
            mean = torch.as_tensor(initial_mean, dtype=torch.float32).to(device).clone()
            if mean.shape != (horizon, act_dim):
                raise ValueError(f"initial_mean must be ({horizon}, {act_dim}), got {tuple(mean.shape)}")
        return mean, torch.full((horizon, act_dim), self.config.initial_std, device=device)

    def _sample(self, mean: torch.Tensor, std: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        noise = _draw(torch.randn, (self.config.population, *mean.shape), generator, mean.device)
        return (mean + std * noise).clamp(-1.0, 1.0)

    def _refit(
        self, mean: torch.Tensor, std: torch.Tensor, samples: torch.Tensor, values: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        elites = samples[values.topk(self.config.elites).indices]
        alpha = self.config.alpha
        new_mean = alpha * mean + (1 - alpha) * elites.mean(0)
        new_std = alpha * std + (1 - alpha) * elites.std(0, unbiased=False)
        return new_mean, new_std.clamp_min(self.config.min_std)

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
        """Run ``iterations`` rounds of sample, score, refit; return the best sequence scored."""
        mean, std = self._initial(horizon, act_dim, initial_mean, device)
        best_value, best = -float("inf"), mean
        with torch.no_grad():
            for _ in range(self.config.iterations):
                samples = self._sample(mean, std, generator)
                values = _check(objective(samples), self.config.population)
                i = int(values.argmax())
                if float(values[i]) > best_value:
                    best_value, best = float(values[i]), samples[i]
                mean, std = self._refit(mean, std, samples, values)
        return OptimizationResult(best, best_value, self.config.iterations * self.config.population)


class GradCEM(CEM):
    """Grad+CEM (Algorithm 1): CEM whose samples first climb the objective's gradient."""

    config: GradCEMConfig

    def __init__(self, config: GradCEMConfig | None = None) -> None:
        super().__init__(config or GradCEMConfig())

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
        """Algorithm 1: for each iteration, sample ``K``; ``I`` gradient-ascent steps (Adam, projected
        onto ``[-1, 1]``); recompute the returns; refit CEM on the top ``N``. Returns the best scored."""
        mean, std = self._initial(horizon, act_dim, initial_mean, device)
        best_value, best = -float("inf"), mean
        k = self.config.population
        for _ in range(self.config.iterations):
            with torch.no_grad():
                samples = self._sample(mean, std, generator)
            actions = samples.clone().requires_grad_(True)
            optimiser = torch.optim.Adam([actions], lr=self.config.lr, maximize=True)
            for _ in range(self.config.grad_steps):
                values = _check(objective(actions), k)
                # Sequences are independent: the sum's gradient is each one's. Only the actions' gradient
                # is computed (``backward`` would also build every model weight's, at twice the cost).
                (actions.grad,) = torch.autograd.grad(values.sum(), actions)
                optimiser.step()
                with torch.no_grad():
                    actions.clamp_(-1.0, 1.0)
            with torch.no_grad():
                samples = actions.detach()
                values = _check(objective(samples), k)
                i = int(values.argmax())
                if float(values[i]) > best_value:
                    best_value, best = float(values[i]), samples[i].clone()
                mean, std = self._refit(mean, std, samples, values)
        n_evaluations = self.config.iterations * (self.config.grad_steps + 1) * k
        return OptimizationResult(best, best_value, n_evaluations)


def make_optimizer(method: str, config: RandomShootingConfig | CEMConfig | GradCEMConfig | None = None):
    """The optimiser named ``random``, ``cem`` or ``grad_cem`` (with its config or the defaults)."""
    classes = {"random": RandomShooting, "cem": CEM, "grad_cem": GradCEM}
    if method not in classes:
        raise ValueError(f"unknown MPC method {method!r}; choose one of {sorted(classes)}")
    return classes[method](config)
