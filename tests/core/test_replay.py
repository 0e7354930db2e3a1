"""core/learning/replay.py: the split buffer samples its halves equally and its importance weights undo that."""

import numpy as np
import pytest

from core.learning.replay import ReplayBuffer


def _filled(n_safe: int, n_unsafe: int, seed: int = 0) -> ReplayBuffer:
    buffer = ReplayBuffer(1, 1, capacity=10_000, split=True, seed=seed)
    for i in range(n_safe):
        buffer.add(np.array([i], np.float32), np.zeros(1, np.float32), float(i), np.zeros(1, np.float32), False)
    for i in range(n_unsafe):
        value = 1000.0 + i
        buffer.add(np.array([value], np.float32), np.zeros(1, np.float32), value, np.zeros(1, np.float32), True,
                   unsafe=True)
    return buffer


def test_halves_are_sampled_equally():
    batch = _filled(990, 10).sample_numpy(64)
    assert (batch["r"] >= 1000).sum() == 32
    assert batch["d"].sum() == 32


def test_importance_weights_give_an_unbiased_estimate():
    buffer = _filled(990, 10)
    true_mean = (np.arange(990).sum() + (1000 + np.arange(10)).sum()) / 1000  # uniform mean of r, ~ 505.4
    batches = [buffer.sample_numpy(64) for _ in range(4000)]
    weighted = np.mean([np.mean(b["w"] * b["r"]) for b in batches])
    unweighted = np.mean([np.mean(b["r"]) for b in batches])
    # the weighted estimate is unbiased; the plain mean of the split sample is biased toward the unsafe rows
    assert weighted == pytest.approx(true_mean, rel=0.01)
    assert unweighted > 1.4 * true_mean
    for b in batches[:20]:
        assert np.mean(b["w"]) == pytest.approx(1.0, rel=1e-6)
    # exactly: half k contributes (n_k / n) * w_k * mean_k = (N_k / N) * mean_k
    b = batches[0]
    assert b["w"][0] == pytest.approx((990 / 1000) * (64 / 32))
    assert b["w"][-1] == pytest.approx((10 / 1000) * (64 / 32))


def test_without_unsafe_rows_or_split_weights_are_one():
    assert np.all(_filled(50, 0).sample_numpy(16)["w"] == 1.0)
    plain = ReplayBuffer(1, 1, capacity=100, split=False)
    plain.add(np.zeros(1), np.zeros(1), 0.0, np.zeros(1), True, unsafe=True)
    batch = plain.sample_numpy(8)
    assert np.all(batch["w"] == 1.0) and plain.unsafe.size == 0


def test_fifo_capacity_and_exact_state_roundtrip():
    buffer = ReplayBuffer(1, 1, capacity=5, split=False, seed=3)
    for i in range(8):
        buffer.add(np.array([i]), np.zeros(1), float(i), np.zeros(1), False)
    assert len(buffer) == 5
    assert set(buffer.safe.data["r"][:5].tolist()) == {3.0, 4.0, 5.0, 6.0, 7.0}
    copy = ReplayBuffer(1, 1, capacity=5, split=False, seed=99)
    copy.load_state_dict(buffer.state_dict())
    a, b = buffer.sample_numpy(16), copy.sample_numpy(16)
    assert np.array_equal(a["r"], b["r"])
    buffer.add(np.array([8]), np.zeros(1), 8.0, np.zeros(1), False)
    copy.add(np.array([8]), np.zeros(1), 8.0, np.zeros(1), False)
    assert np.array_equal(buffer.sample_numpy(16)["r"], copy.sample_numpy(16)["r"])


def test_bad_requests_are_clear_errors():
    with pytest.raises(ValueError, match="empty"):
        ReplayBuffer(1, 1, capacity=5, split=True).sample_numpy(4)
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(1, 1, capacity=0, split=True)
