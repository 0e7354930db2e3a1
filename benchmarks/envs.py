"""Environment throughput: steps per second of each MBHI env through ``gymnasium.make``.

Each env runs random actions (drawn beforehand, so that sampling is not timed) with its registered
wrappers (time limit, order enforcing, passive checker), resetting when an episode ends; resets are
part of the figure, as in training.
"""

from __future__ import annotations

import time

import gymnasium
import numpy as np
import pybullet

import envs

STEPS = {
    envs.PUCKWORLD_L: 50_000,
    envs.PUCKWORLD_H: 50_000,
    envs.REACHER: 5_000,
    envs.ANT_LIMIT: 3_000,
    envs.ANT_BLOCK: 3_000,
}


def steps_per_second(env_id: str, n_steps: int, seed: int = 0) -> float:
    """Steps per second of ``env_id`` over ``n_steps`` random-action steps (resets included)."""
    if n_steps <= 0:
        raise ValueError(f"n_steps must be positive, got {n_steps}")
    env = gymnasium.make(env_id)
    try:
        rng = np.random.default_rng(seed)
        shape = env.action_space.shape
        actions = rng.uniform(-1.0, 1.0, size=(n_steps, *shape)).astype(np.float32)
        env.reset(seed=seed)
        start = time.perf_counter()
        for action in actions:
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()
        return n_steps / (time.perf_counter() - start)
    finally:
        env.close()


def bare_ant_steps_per_second(n_steps: int, seed: int = 0) -> float:
    """Steps per second of the same PyBullet ant stepped bare (torques and ``stepSimulation`` only,
    no observation, reward or wrappers): the floor that Ant's figure is measured against."""
    env = gymnasium.make(envs.ANT_LIMIT)
    try:
        env.reset(seed=seed)
        ant = env.unwrapped
        body, joints, cid = ant._world["ant"], ant._joints, ant._cid
        actions = np.random.default_rng(seed).uniform(-1.0, 1.0, (n_steps, len(joints)))
        torques = (ant.torque * actions).tolist()
        start = time.perf_counter()
        for forces in torques:
            pybullet.setJointMotorControlArray(
                body, joints, pybullet.TORQUE_CONTROL, forces=forces, physicsClientId=cid
            )
            pybullet.stepSimulation(physicsClientId=cid)
        return n_steps / (time.perf_counter() - start)
    finally:
        env.close()


def figures(quick: bool = False) -> dict:
    """``{"env_steps_per_s": {env_id: float}, "pybullet_ant_bare_steps_per_s": float}``
    (``quick``: a tenth of the steps). The bare ant, measured in the same call, tells how much of
    Ant's figure is PyBullet itself; on a shared machine both move with the load."""
    scale = 10 if quick else 1
    return {
        "env_steps_per_s": {
            env_id: round(steps_per_second(env_id, max(n // scale, 100)), 1) for env_id, n in STEPS.items()
        },
        "pybullet_ant_bare_steps_per_s": round(
            bare_ant_steps_per_second(max(STEPS[envs.ANT_LIMIT] // scale, 100)), 1
        ),
    }


if __name__ == "__main__":
    import json

    print(json.dumps(figures(), indent=2))
