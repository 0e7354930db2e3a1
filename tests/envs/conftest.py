"""Shared helpers of the environment tests: random rollouts that record every transition."""

from __future__ import annotations

from typing import Callable

import gymnasium
import numpy as np
import pytest

import envs  # noqa: F401  (registers the mbhi/ ids)


def random_rollout(env: gymnasium.Env, n_steps: int, seed: int) -> dict[str, np.ndarray]:
    """``n_steps`` random-action steps (resetting at episode ends) as NPZ-style arrays plus the
    per-step ``info`` flags."""
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    rows: dict[str, list] = {k: [] for k in ("s", "a", "s_next", "r", "d", "c", "success")}
    for _ in range(n_steps):
        action = rng.uniform(-1.0, 1.0, size=env.action_space.shape).astype(np.float32)
        obs_next, reward, terminated, truncated, info = env.step(action)
        for key, value in zip(rows, (obs, action, obs_next, reward, terminated, info["catastrophe"], info["success"])):
            rows[key].append(value)
        obs = env.reset()[0] if terminated or truncated else obs_next
    return {k: np.asarray(v) for k, v in rows.items()}


@pytest.fixture
def rollout() -> Callable[..., dict[str, np.ndarray]]:
    return random_rollout


@pytest.fixture
def make_env():
    """``make_env(env_id, **kwargs)`` through gymnasium; every env made is closed afterwards."""
    made: list[gymnasium.Env] = []

    def make(env_id: str, **kwargs) -> gymnasium.Env:
        env = gymnasium.make(env_id, **kwargs)
        made.append(env)
        return env

    yield make
    for env in made:
        env.close()
