"""core/safety/exploration.py: Eq. 10, 14, 15 and the adaptive lambda of Sec. 4.2."""

import numpy as np
import pytest
import torch

from core.models.dynamics import DynamicsEnsemble
from core.safety.exploration import (
    SafeExploration, ShapingConfig, active_reward, block_prob, intrinsic_reward, transition_disagreement,
)
from learning_fixtures import single_thread  # noqa: F401  (fixture)

pytestmark = pytest.mark.usefixtures("single_thread")

CONFIG = ShapingConfig(active_coef=10.0, mask_alpha=2.0, intrinsic_bound=0.92, c_l=1.0, c_h=100.0)


def test_lambda_stays_in_zero_half():
    rng = np.random.default_rng(0)
    shaping = SafeExploration(CONFIG)
    values = []
    for scale in (1.0, 1e-3, 50.0, 1e-6):
        for v in rng.exponential(scale, size=200):
            values.append(shaping.update_lambda(float(v)))
    assert min(values) >= 0.0 and max(values) <= 0.5
    assert max(values) == pytest.approx(0.5)  # a new maximum gives exactly 0.5
    assert shaping.update_lambda(0.0) == 0.0
    with pytest.raises(ValueError):
        shaping.update_lambda(float("nan"))


def test_lambda_formula():
    shaping = SafeExploration(CONFIG)
    shaping.update_lambda(4.0)
    assert shaping.update_lambda(1.0) == pytest.approx(1.0 / 8.0)
    assert shaping.update_lambda(2.0) == pytest.approx(2.0 / 8.0)


def test_intrinsic_reward_switches_at_bound():
    b = torch.tensor([0.0, 0.5, 0.919, 0.92, 0.99])
    expected = torch.tensor([0.0, -0.5, -0.919, -92.0, -99.0])
    torch.testing.assert_close(intrinsic_reward(b, CONFIG), expected)


def test_active_reward_is_masked_near_danger():
    sigma2 = torch.tensor([0.1, 0.1, 0.1])
    b = torch.tensor([0.0, 0.5, 1.0])
    torch.testing.assert_close(active_reward(sigma2, b, CONFIG), torch.tensor([1.0, 0.25, 0.0]))


class _ConstantBlocker(torch.nn.Module):
    def __init__(self, p):
        super().__init__()
        self.p = p

    def forward(self, s, a, s_next):
        return torch.full((3, s.shape[0]), self.p)


def test_shaped_reward_is_eq_15_from_current_models():
    torch.manual_seed(0)
    dynamics = DynamicsEnsemble(3, 2, n_transition=4, hidden=8, n_layers=1, transition_hidden=8, transition_layers=1)
    batch = {"s": torch.randn(5, 3), "a": torch.rand(5, 2), "s_next": torch.randn(5, 3), "r": torch.arange(5.0)}
    shaping = SafeExploration(CONFIG)
    shaping.lam = 0.3
    sigma2 = transition_disagreement(dynamics, batch["s"], batch["a"])
    assert sigma2.shape == (5,) and bool((sigma2 > 0).all())
    b = block_prob(_ConstantBlocker(0.95), batch["s"], batch["a"], batch["s_next"])
    torch.testing.assert_close(b, torch.full((5,), 0.95))
    got = shaping.shaped_reward(batch, sigma2, b)
    expected = 0.7 * (batch["r"] - 100.0 * 0.95) + 0.3 * 10.0 * sigma2 * 0.05**2
    torch.testing.assert_close(got, expected)


def test_update_leaves_the_batch_disagreement_of_the_model_it_saw():
    torch.manual_seed(0)
    dynamics = DynamicsEnsemble(3, 2, n_transition=4, hidden=8, n_layers=1, transition_hidden=8, transition_layers=1)
    batch = {"s": torch.randn(6, 3), "a": torch.rand(6, 2), "s_next": torch.randn(6, 3), "r": torch.zeros(6),
             "d": torch.zeros(6, dtype=torch.bool), "w": torch.ones(6), "model": torch.ones(6, dtype=torch.bool)}
    dynamics.state_norm.update(batch["s"])
    dynamics.delta_norm.update(batch["s_next"] - batch["s"])
    before = transition_disagreement(dynamics, batch["s"], batch["a"])
    dynamics.update(batch)  # the normalisers absorb the same rows again: statistics unchanged
    torch.testing.assert_close(dynamics.batch_disagreement, before, rtol=1e-4, atol=1e-7)
    assert not torch.allclose(transition_disagreement(dynamics, batch["s"], batch["a"]), before)
