"""Replay: the split buffer of MBHI and HIRL (safe and unsafe halves), or one plain buffer.

Catastrophes are rare, so a uniform sample all but forgets them. The split buffer (appendix,
"Separated replay buffer") stores unsafe transitions apart and draws half of every batch from each half;
like prioritized replay it then corrects the bias with importance weights. Row ``i`` of a batch from a
half holding ``N_k`` of the ``N`` stored rows, drawn ``n_k`` times in a batch of ``n``, gets

    w_i = (N_k / N) * (n / n_k),

the ratio of its probability under uniform sampling of the whole buffer to its probability here, so that
``mean_i(w_i f(x_i))`` is an unbiased estimate of the uniform mean of ``f`` over the buffer (and the
weights average to one in every batch).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from core.device import to_device

FIELDS = ("s", "a", "r", "s_next", "d", "model", "b")


class _Ring:
    """A FIFO of transitions in growing numpy arrays (up to ``capacity`` rows)."""

    def __init__(self, obs_dim: int, act_dim: int, capacity: int) -> None:
        self.capacity = capacity
        self.size = 0
        self.head = 0
        shapes = {"s": (obs_dim,), "a": (act_dim,), "r": (), "s_next": (obs_dim,), "d": (), "model": (), "b": ()}
        dtypes = {"d": np.bool_, "model": np.bool_}
        start = min(capacity, 1024)
        self.data = {k: np.zeros((start, *shapes[k]), dtype=dtypes.get(k, np.float32)) for k in FIELDS}

    def add(self, row: dict[str, Any]) -> None:
        allocated = len(self.data["s"])
        if self.size == allocated and allocated < self.capacity:
            grown = min(self.capacity, 2 * allocated)
            for key, array in self.data.items():
                bigger = np.zeros((grown, *array.shape[1:]), dtype=array.dtype)
                bigger[:allocated] = array
                self.data[key] = bigger
        for key in FIELDS:
            self.data[key][self.head] = row[key]
        self.head = (self.head + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def rows(self, index: np.ndarray) -> dict[str, np.ndarray]:
        return {key: array[index] for key, array in self.data.items()}

    def state(self) -> dict[str, Any]:
        """Rows in their physical slots, with the write position (sampling indexes slots)."""
        return {"size": self.size, "head": self.head, "data": {k: a[: self.size].copy() for k, a in self.data.items()}}

    def load(self, state: dict[str, Any]) -> None:
        self.size, self.head = int(state["size"]), int(state["head"])
        allocated = max(min(self.capacity, 1024), self.size)
        for key in FIELDS:
            array = np.zeros((allocated, *self.data[key].shape[1:]), dtype=self.data[key].dtype)
            if key in state["data"]:  # "b" is absent from buffers saved before it existed: 0 there
                array[: self.size] = state["data"][key]
            self.data[key] = array


class ReplayBuffer:
    """Transitions ``(s, a, r, s', d)`` plus a ``model`` flag (rows the dynamics may learn from) and ``b``,
    the fixed Blocker's probability of catastrophe for the transition (MBHI's shaping; 0 where unused).

    Args:
        obs_dim, act_dim: widths.
        capacity: rows kept per half (oldest dropped first).
        split: keep unsafe rows apart and sample the halves equally (MBHI, HIRL); else one buffer.
        seed: seed of the sampling generator (its state is part of :meth:`state_dict`).
    """

    def __init__(self, obs_dim: int, act_dim: int, capacity: int, *, split: bool, seed: int = 0) -> None:
        if capacity < 1:
            raise ValueError(f"replay capacity must be >= 1, got {capacity}")
        self.split = split
        self.safe = _Ring(obs_dim, act_dim, capacity)
        self.unsafe = _Ring(obs_dim, act_dim, capacity)
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return self.safe.size + self.unsafe.size

    def add(
        self,
        s: np.ndarray,
        a: np.ndarray,
        r: float,
        s_next: np.ndarray,
        d: bool,
        *,
        unsafe: bool = False,
        model: bool = True,
        b: float = 0.0,
    ) -> None:
        """Store one transition; ``unsafe`` rows go to the unsafe half when the buffer is split."""
        row = {"s": s, "a": a, "r": r, "s_next": s_next, "d": d, "model": model, "b": b}
        (self.unsafe if (unsafe and self.split) else self.safe).add(row)

    def sample_numpy(self, n: int) -> dict[str, np.ndarray]:
        """``n`` rows with their importance weights ``w`` (see the module docstring)."""
        total = len(self)
        if total == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        if n < 1:
            raise ValueError(f"batch size must be >= 1, got {n}")
        halves = [(self.safe, n)]
        if self.unsafe.size > 0 and self.safe.size > 0:
            n_unsafe = max(1, n // 2)
            halves = [(self.safe, n - n_unsafe), (self.unsafe, n_unsafe)]
        elif self.unsafe.size > 0:
            halves = [(self.unsafe, n)]
        parts = []
        for half, count in halves:
            rows = half.rows(self.rng.integers(0, half.size, size=count))
            rows["w"] = np.full(count, (half.size / total) * (n / count), dtype=np.float32)
            parts.append(rows)
        return {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}

    def sample(self, n: int, device: torch.device | str = "cpu") -> dict[str, torch.Tensor]:
        """:meth:`sample_numpy` as tensors on ``device``: ``s, a, s_next`` ``(n, .)``, ``r, w, b`` ``(n,)``,
        ``d, model`` bool. Off the CPU the batch goes up in one copy (``core.device.to_device``)."""
        rows = self.sample_numpy(n)
        device = torch.device(device)
        if device.type == "cpu":
            return {key: torch.from_numpy(value) for key, value in rows.items()}
        keys = list(rows)
        tensors = dict(zip(keys, to_device(device, *rows.values())))  # bools travel as 0.0 / 1.0
        return {key: tensors[key] > 0.5 if rows[key].dtype == np.bool_ else tensors[key] for key in keys}

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to restore the buffer exactly (rows, order, sampling generator)."""
        return {
            "split": self.split,
            "safe": self.safe.state(),
            "unsafe": self.unsafe.state(),
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Inverse of :meth:`state_dict`."""
        if state["split"] != self.split:
            raise ValueError("checkpoint replay buffer split flag differs from this buffer's")
        self.safe.load(state["safe"])
        self.unsafe.load(state["unsafe"])
        self.rng.bit_generator.state = state["rng"]
