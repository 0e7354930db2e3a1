"""The ahead-of-time programs' cache (core.ahead_of_time): a program built once is loaded by the
next build of the same key, in this process or another, and gives the eager numbers on the live weights."""

import os
import subprocess
import sys
import time
import warnings

import torch
from torch import nn

from core.ahead_of_time import (
    STALE_BUILD_SECONDS, UNUSED_PROGRAM_SECONDS, AheadOfTimeFunction, TensorSlots, program_key, trace,
)

KEY_OF = """
import sys, torch
from tests.core.test_ahead_of_time import _key, _net
torch.manual_seed(int(sys.argv[1]))
print(_key(_net(), torch.randn(4, 3)))
"""


def _net(hidden: int = 8) -> nn.Module:
    return nn.Sequential(nn.Linear(3, hidden), nn.Tanh(), nn.Linear(hidden, 2))


def _key(net: nn.Module, x: torch.Tensor) -> str:
    """The key :class:`AheadOfTimeFunction` files the program of ``net(x)`` under."""
    slots = TensorSlots([net])
    return program_key(trace(lambda x: (net(x),), slots, [x]), [*slots.tensors(), x])


def test_the_key_names_the_program_not_the_weights_and_is_the_same_in_another_process():
    torch.manual_seed(0)
    net, x = _net(), torch.randn(4, 3)
    key = _key(net, x)
    assert _key(_net(), torch.randn(4, 3)) == key  # other weights and inputs, the same program
    assert _key(_net(16), x) != key  # other sizes
    assert _key(net, torch.randn(5, 3)) != key  # another batch
    assert _key(net, torch.randn(3, 4).t()) != key  # another layout of the input
    assert _key(_net().double(), x.double()) != key  # another dtype
    other = subprocess.run([sys.executable, "-c", KEY_OF, "7"], capture_output=True, text=True, check=True)
    assert other.stdout.strip() == _key(_net(), x)  # what lets a later run load it


def test_a_damaged_program_is_built_again_and_the_next_build_loads_it(tmp_path):
    torch.manual_seed(0)
    net, x = _net(), torch.randn(4, 3)
    (tmp_path / f"{_key(net, x)}.pt2").write_bytes(b"not a package")  # left by a killed process, or other code
    killed, building = tmp_path / ".building-killed.pt2", tmp_path / ".building-now.pt2"  # another process's
    killed.write_bytes(b"half")
    building.write_bytes(b"half")
    os.utime(killed, (time.time() - 2 * STALE_BUILD_SECONDS,) * 2)
    unused, recent = tmp_path / "unused.pt2", tmp_path / "recent.pt2"  # other sizes' programs
    unused.write_bytes(b"program")
    recent.write_bytes(b"program")
    os.utime(unused, (time.time() - 2 * UNUSED_PROGRAM_SECONDS,) * 2)
    os.utime(recent, (time.time() - UNUSED_PROGRAM_SECONDS / 2,) * 2)
    with torch.inference_mode():
        with warnings.catch_warnings(record=True) as caught:  # (pytest.warns would show torch's own warnings)
            warnings.simplefilter("always", UserWarning)
            built = AheadOfTimeFunction(lambda x: (net(x),), [net], [x], cache=tmp_path)
        assert any("could not be loaded, compiling it again" in str(warning.message) for warning in caught)
        assert not built.from_cache and list(tmp_path.glob(".building-*")) == [building]  # the killed build's went
        kept = tmp_path / f"{_key(net, x)}.pt2"
        assert sorted(path.name for path in tmp_path.glob("[!.]*")) == sorted([kept.name, "recent.pt2"])  # unused went
        os.utime(kept, (time.time() - UNUSED_PROGRAM_SECONDS / 2,) * 2)
        loaded = AheadOfTimeFunction(lambda x: (net(x),), [net], [x], cache=tmp_path)
        assert loaded.from_cache and kept.read_bytes() != b"not a package"  # replaced
        assert time.time() - kept.stat().st_mtime < 60  # the load counts as a use
    with torch.no_grad():
        for parameter in net.parameters():
            parameter.add_(0.5 * torch.randn_like(parameter))  # a training step: the programs read it
    with torch.inference_mode():
        torch.testing.assert_close(loaded(x)[0], net(x), rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(built(x)[0], net(x), rtol=1e-5, atol=1e-5)
