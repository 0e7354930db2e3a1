"""A fixture for tests that time or train tiny networks."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture
def single_thread():
    """Run a test on one torch thread: tiny nets are per-op bound, and on a shared 2-core machine
    two spinning threads cost far more than they give. Restores the previous setting."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
