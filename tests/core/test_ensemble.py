"""core/models/ensemble.py: the batched ensemble equals its members run one by one."""

import pytest
import torch

from core.models.ensemble import ROW_DOT_MAX_BATCH, EnsembleLinear, EnsembleMLP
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


def test_out_in_storage_holds_the_same_network_in_nn_linear_layout():
    """``storage="out_in"``: the same initial values (same seed), indexed (E, in, out) but laid out
    (E, out, in) in memory, and the layout survives an optimiser step and a state-dict load."""
    nets = {}
    for storage in ("in_out", "out_in"):
        torch.manual_seed(0)
        nets[storage] = EnsembleMLP(4, 5, 3, hidden=16, n_layers=2, storage=storage)
    weights = {storage: [layer.weight for layer in net.net if isinstance(layer, EnsembleLinear)] for storage, net in nets.items()}
    for plain, transposed in zip(weights["in_out"], weights["out_in"]):
        assert plain.is_contiguous() and not transposed.is_contiguous()
        assert transposed.transpose(1, 2).is_contiguous()
        torch.testing.assert_close(plain, transposed, rtol=0, atol=0)
    net = nets["out_in"]
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-2, fused=True)
    net(torch.randn(7, 5)).square().mean().backward()
    optimizer.step()
    net.load_state_dict(nets["in_out"].state_dict())
    assert all(w.transpose(1, 2).is_contiguous() for w in weights["out_in"])
    torch.testing.assert_close(net(torch.ones(2, 5)), nets["in_out"](torch.ones(2, 5)))
    with pytest.raises(ValueError, match="storage must be 'in_out' or 'out_in', got 'rows'"):
        EnsembleLinear(2, 3, 4, storage="rows")


# a batch of one (the look-ahead check's) is compiled by default in tests/core/test_interceptor.py's check
@pytest.mark.parametrize("batch", [pytest.param(1, marks=pytest.mark.slow), ROW_DOT_MAX_BATCH, ROW_DOT_MAX_BATCH + 3])
def test_compiled_out_in_layers_equal_the_eager_matmul(batch):
    """Compiled, an ``out_in`` net computes small batches as row dot products and larger ones as the
    batched matmul; both equal the eager forward, for shared and per-member inputs."""
    torch.manual_seed(1)
    net = EnsembleMLP(3, 6, 4, hidden=32, n_layers=2, storage="out_in")
    compiled = torch.compile(net, dynamic=False)
    for x in (torch.randn(batch, 6), torch.randn(3, batch, 6)):
        with torch.no_grad():
            torch.testing.assert_close(compiled(x), net(x), rtol=1e-5, atol=1e-5)
