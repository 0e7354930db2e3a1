"""Tests of core/planning/plan_program.py and the search of core/planning/mpc.py it runs in: the MPC plan with
its objective and gradient compiled (issue 15), against the eager plan and against Algorithm 1 written
with ``torch.optim.Adam``."""

import numpy as np
import pytest
import torch

from core.models.blocker import BlockerConfig, BlockerEnsemble
from core.models.dynamics import DynamicsEnsemble
from core.planning.mpc import GradCEM, GradCEMConfig
from core.safety.interceptor import Interceptor, InterceptorConfig

OBS, ACT = 4, 2


def reference_grad_cem(objective, config: GradCEMConfig, horizon: int, generator: torch.Generator):
    """Algorithm 1 as it was first written here: torch.optim.Adam on the samples, a draw per iteration."""
    mean = torch.zeros(horizon, ACT)
    std = torch.full((horizon, ACT), config.initial_std)
    best_value, best = -float("inf"), mean
    for _ in range(config.mpc_iterations):
        samples = (mean + std * torch.randn(config.mpc_candidates, horizon, ACT, generator=generator)).clamp(-1, 1)
        actions = samples.clone().requires_grad_(True)
        adam = torch.optim.Adam([actions], lr=config.grad_lr, maximize=True)
        for _ in range(config.mpc_gradient_steps):
            (actions.grad,) = torch.autograd.grad(objective(actions).sum(), actions)
            adam.step()
            with torch.no_grad():
                actions.clamp_(-1, 1)
        with torch.no_grad():
            values = objective(actions)
            i = int(values.argmax())
            if float(values[i]) > best_value:
                best_value, best = float(values[i]), actions[i].clone()
            elites = actions[values.topk(config.elites).indices]
            mean = config.alpha * mean + (1 - config.alpha) * elites.mean(0)
            std = (config.alpha * std + (1 - config.alpha) * elites.std(0, unbiased=False)).clamp_min(config.min_std)
    return best, best_value


def test_grad_cem_search_is_algorithm_1_with_torch_adam_to_the_digit():
    """The search draws every iteration's noise up front and writes Adam out so that it compiles; run eagerly
    it is the optimiser written with ``torch.optim.Adam``, bit for bit."""
    torch.manual_seed(0)
    weights = torch.randn(ACT, 6)

    def objective(actions):
        return -(torch.tanh(actions @ weights) - 0.3).square().sum((1, 2)) + torch.sin(3 * actions).sum((1, 2))

    config = GradCEMConfig(mpc_iterations=3, mpc_gradient_steps=2, mpc_candidates=32, elites=4)
    result = GradCEM(config).optimize(objective, 5, ACT, generator=torch.Generator().manual_seed(1))
    best, best_value = reference_grad_cem(objective, config, 5, torch.Generator().manual_seed(1))
    assert result.value == best_value
    assert torch.equal(result.actions, best)


def small_interceptor(compile_plan: bool, unsafe: np.ndarray) -> Interceptor:
    torch.manual_seed(0)  # the same models for every interceptor
    dynamics = DynamicsEnsemble(OBS, ACT, transition_hidden=16, transition_layers=2, hidden=16, n_layers=2)
    blocker = BlockerEnsemble(OBS, ACT, BlockerConfig(hidden=16, n_layers=2))
    config = InterceptorConfig(
        lookahead_steps=2, mpc_horizon=3, mpc_candidates=16, elites=4, mpc_iterations=2, mpc_gradient_steps=2,
        compile_plan=compile_plan,
    )
    return Interceptor(dynamics, blocker, unsafe, config)


@pytest.mark.slow  # two inductor programs, 50 s on a cold cache: the eager plan's test above runs by default
def test_compiled_plan_equals_the_eager_plan_and_follows_new_unsafe_states_without_recompiling():
    """With ``compile_plan`` the objective and its gradient run compiled: the plan's actions and value are
    the eager plan's up to float summation order. A refit of ``u`` (the run labels an unsafe state) changes
    the compiled plan as it changes the eager one, and compiles nothing new: the fit is the programs' input."""
    from torch._dynamo.utils import counters

    unsafe = np.random.default_rng(0).normal(size=(20, OBS)).astype(np.float32)
    eager, compiled = small_interceptor(False, unsafe), small_interceptor(True, unsafe)
    state = unsafe[3] + 0.5
    plans, graphs = [], []
    for _ in range(2):
        want, got = eager.plan(state), compiled.plan(state)
        assert compiled._plan_programs["rbu"].compiled  # no fallback
        np.testing.assert_allclose(got.actions, want.actions, atol=1e-4)
        assert got.mpc_return == pytest.approx(want.mpc_return, rel=1e-4, abs=1e-4)
        assert got.risk == pytest.approx(want.risk, abs=1e-5)
        plans.append(got.mpc_return)
        graphs.append(counters["stats"]["unique_graphs"])
        for interceptor in (eager, compiled):  # move u: many unsafe states where the plan goes
            interceptor.add_unsafe_state(np.repeat(want.states[:, 1], 10, axis=0) + 0.01)
            interceptor.load_state_dict({"generator": torch.Generator().manual_seed(5).get_state()})
    assert graphs[0] > 0 and graphs[1] == graphs[0]  # the second plan ran the first one's programs
    assert plans[0] != pytest.approx(plans[1], abs=1e-3)  # and u did move it
