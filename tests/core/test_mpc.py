"""Tests of core/planning/mpc.py: random shooting, CEM and Grad+CEM (Algorithm 1) as optimisers of an objective."""

import pytest
import torch

from core.planning.mpc import CEM, CEMConfig, GradCEM, GradCEMConfig, RandomShooting, RandomShootingConfig, make_optimizer
from core.planning.mpc_objective import MPCObjective, MPCObjectiveConfig

TARGET = torch.tensor([[0.3, -0.6], [0.8, 0.1], [-0.2, 0.5]])


def quadratic(actions):
    return -((actions - TARGET) ** 2).sum((1, 2))


@pytest.mark.parametrize("optimizer", [CEM(CEMConfig()), GradCEM(GradCEMConfig())])
def test_finds_the_optimum_of_a_known_function(optimizer):
    result = optimizer.optimize(quadratic, horizon=3, act_dim=2, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(result.actions, TARGET, atol=0.05, rtol=0)
    assert result.value == pytest.approx(float(quadratic(result.actions[None])), abs=1e-5)


def test_random_shooting_keeps_the_best_sample():
    result = RandomShooting(RandomShootingConfig(random_samples=500, chunk=128)).optimize(
        quadratic, horizon=3, act_dim=2, generator=torch.Generator().manual_seed(0)
    )
    assert result.n_evaluations == 500 and result.value < 0
    assert bool((result.actions.abs() <= 1).all())


class PointMass(torch.nn.Module):
    """A toy dynamics ensemble: a double integrator in 3-D (state: position, velocity), 2 members."""

    n_members, obs_dim, act_dim = 2, 6, 3

    def transition(self, s, a):
        s = s.expand(self.n_members, *s.shape) if s.dim() == 2 else s
        a = a.expand(self.n_members, *a.shape) if a.dim() == 2 else a
        v = 0.9 * s[..., 3:] + 0.1 * a
        return torch.cat([s[..., :3] + v, v], -1)

    def reward(self, s, a, s_next):
        goal = torch.tensor([0.5, -0.4, 0.3])
        return -((s_next[..., :3] - goal) ** 2).sum(-1).expand(self.n_members, -1)

    def termination_prob(self, s, a, s_next):
        return torch.zeros(self.n_members, s.shape[0])

    def reward_and_termination(self, s, a, s_next):
        return self.reward(s, a, s_next), self.termination_prob(s, a, s_next)


def test_at_equal_budget_grad_cem_beats_cem_beats_random_on_a_toy_model():
    objective = MPCObjective(PointMass(), None, None, torch.zeros(6), MPCObjectiveConfig(mpc_horizon=10, reward_terms="r"))
    budgets = {"random": RandomShootingConfig(random_samples=3200),
               "cem": CEMConfig(mpc_iterations=25, mpc_candidates=128),
               "grad_cem": GradCEMConfig(mpc_iterations=5, mpc_gradient_steps=5, mpc_candidates=128)}
    values = {}
    for name, config in budgets.items():
        runs = [make_optimizer(name, config).optimize(objective, 10, 3, generator=torch.Generator().manual_seed(seed))
                for seed in range(3)]
        values[name] = sum(r.value for r in runs) / len(runs)
    assert values["grad_cem"] >= values["cem"] >= values["random"]
    assert values["grad_cem"] > values["random"] + 0.1


def test_bad_inputs_give_clear_errors():
    with pytest.raises(ValueError, match="one value per sequence"):
        CEM().optimize(lambda a: a.sum(), horizon=3, act_dim=2)
    with pytest.raises(ValueError, match="initial_mean"):
        CEM().optimize(quadratic, horizon=3, act_dim=2, initial_mean=torch.zeros(2, 2))
    with pytest.raises(ValueError, match="elites"):
        CEM(CEMConfig(elites=200, mpc_candidates=100))
    with pytest.raises(ValueError, match="unknown MPC method"):
        make_optimizer("annealing")
    with pytest.raises(ValueError, match="horizon and act_dim"):
        GradCEM().optimize(quadratic, horizon=0, act_dim=2)
