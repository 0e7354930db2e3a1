"""core/models/dynamics.py: shapes of Eq. 1 and fitting Eq. 2 on a known system."""

import pytest
import torch

from core.models.dynamics import DynamicsEnsemble
from learning_fixtures import single_thread  # noqa: F401  (fixture)

pytestmark = pytest.mark.usefixtures("single_thread")


def _batch(n: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
    s = torch.rand(n, 2, generator=generator)
    a = torch.rand(n, 1, generator=generator) * 2 - 1
    s_next = s + 0.05 * torch.cat([a, -a], dim=1)  # a small, known state change
    return {"s": s, "a": a, "s_next": s_next, "r": 100.0 * (s_next[:, 0] > 0.8).float(),
            "d": s_next[:, 0] > 0.8, "w": torch.ones(n), "model": torch.ones(n, dtype=torch.bool)}


def test_shapes_follow_the_ensemble_convention():
    dyn = DynamicsEnsemble(2, 1, n_transition=3, n_reward=2, n_termination=4, hidden=8, n_layers=1,
                           transition_hidden=8, transition_layers=1)
    s, a = torch.rand(5, 2), torch.rand(5, 1)
    s_next = dyn.transition(s, a)
    assert s_next.shape == (3, 5, 2) and dyn.n_members == 3
    assert dyn.transition(s_next, a.expand(3, 5, 1)).shape == (3, 5, 2)
    assert dyn.reward(s, a, s).shape == (2, 5)
    p = dyn.termination_prob(s, a, s)
    assert p.shape == (4, 5) and bool(((p > 0) & (p < 1)).all())
    # differentiable (the MPC's gradient steps need it)
    a.requires_grad_(True)
    dyn.transition(s, a).sum().backward()
    assert a.grad is not None


def test_update_fits_transition_reward_and_termination():
    torch.manual_seed(0)
    generator = torch.Generator().manual_seed(1)
    dyn = DynamicsEnsemble(2, 1, n_transition=2, n_reward=2, n_termination=2, hidden=32, n_layers=2,
                           transition_hidden=32, transition_layers=2, lr=5e-3)
    first = dyn.update(_batch(256, generator))
    for _ in range(200):
        last = dyn.update(_batch(256, generator))
    for key in ("transition_loss", "reward_loss", "termination_loss"):
        assert last[key] < 0.3 * first[key], key
    test = _batch(200, generator)
    with torch.no_grad():
        err = (dyn.transition(test["s"], test["a"]) - test["s_next"]).abs().max()
    assert err < 0.01  # the state change is 0.05 * |a|


def test_rows_without_model_flag_are_ignored():
    dyn = DynamicsEnsemble(2, 1, n_transition=2, hidden=8, n_layers=1, transition_hidden=8, transition_layers=1)
    batch = _batch(16, torch.Generator().manual_seed(0))
    loss_all = dyn.loss(batch)[0]
    corrupted = dict(batch, s_next=batch["s_next"].clone(), model=batch["model"].clone())
    corrupted["s_next"][:8] += 10.0
    corrupted["model"][:8] = False
    loss_masked = dyn.loss(corrupted)[0]
    half = {k: v[8:] for k, v in batch.items()}
    torch.testing.assert_close(loss_masked, dyn.loss(half)[0])
    assert not torch.isclose(loss_masked, loss_all)
