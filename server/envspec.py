"""What the server needs to know of an environment: that it is registered, and its array shapes."""

from __future__ import annotations

from functools import lru_cache

import gymnasium as gym

from server.errors import InvalidInputError


def _ensure_registered() -> None:
    import envs

    if "mbhi/PuckWorld-L-v0" not in gym.registry:
        envs.register_envs()


@lru_cache(maxsize=64)
def env_spaces(env_id: str) -> tuple[gym.spaces.Box, gym.spaces.Box]:
    """``(observation_space, action_space)`` of a registered gymnasium env with flat ``Box`` spaces,
    cached per id (the env is built once to read them).

    Raises:
        InvalidInputError: (at ``("body", "env_id")``) when the id is not registered or its spaces are
            not one-dimensional boxes.
    """
    _ensure_registered()
    loc = ("body", "env_id")
    if env_id not in gym.registry:
        raise InvalidInputError(loc, f"{env_id!r} is not a registered gymnasium environment")
    try:
        env = gym.make(env_id)
    except Exception as exc:  # a registered env whose dependencies are missing, or that fails to build
        raise InvalidInputError(loc, f"{env_id!r} could not be created: {type(exc).__name__}: {exc}") from None
    try:
        obs_space, act_space = env.observation_space, env.action_space
    finally:
        env.close()
    for what, space in (("observation", obs_space), ("action", act_space)):
        if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
            raise InvalidInputError(loc, f"{env_id!r} has an unsupported {what} space {space} (a flat Box is required)")
    return obs_space, act_space


def env_dims(env_id: str) -> tuple[int, int]:
    """``(obs_dim, act_dim)`` of a registered gymnasium env with flat ``Box`` spaces (see :func:`env_spaces`).

    Raises:
        InvalidInputError: (at ``("body", "env_id")``) when the id is not registered or its spaces are
            not one-dimensional boxes.
    """
    obs_space, act_space = env_spaces(env_id)
    return int(obs_space.shape[0]), int(act_space.shape[0])
