"""core/ensemble.py: the batched ensemble equals its members run one by one."""

import pytest
import torch

from core.ensemble import EnsembleMLP
from learning_fixtures import single_thread  # noqa: F401  (fixture)

pytestmark = pytest.mark.usefixtures("single_thread")


def test_batched_ensemble_equals_members_one_by_one():
    torch.manual_seed(0)
    net = EnsembleMLP(4, 5, 3, hidden=16, n_layers=3)
    shared = torch.randn(7, 5)
    per_member = torch.randn(4, 7, 5)
    out_shared, out_each = net(shared), net(per_member)
    assert out_shared.shape == out_each.shape == (4, 7, 3)
    for e in range(4):
        member = net.member(e)
        torch.testing.assert_close(out_shared[e], member(shared), rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(out_each[e], member(per_member[e]), rtol=1e-5, atol=1e-6)
    # members differ: each got its own initialisation
    assert not torch.allclose(out_shared[0], out_shared[1])
