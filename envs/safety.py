"""What every MBHI environment shares: the paper's labour savers and its reward convention.

The paper (Appendix "Experiment Setup") gives every task the same safety convention: a catastrophe
ends the episode with a -100 reward; PuckWorld and Reacher give +100 for reaching the target and 0
otherwise. Its oversight phase (Appendix "Human Oversight Phase") uses two labour savers, taken here
as constructor options:

* ``shield_catastrophe_reward``: the environment's -100 is withheld (the episode still ends), so an
  exploring agent does not learn to avoid the obstacle before the overseer has seen it.
* ``start_near_obstacle_prob``: with this probability an episode starts near the obstacle, so that
  catastrophes, the rare class the Blocker has to learn, actually occur.

Each environment defines its explicit constraint as a function of the transition alone,
``is_catastrophe(s, a, s_next)``, and its ``step`` reports exactly that function's verdict in
``info["catastrophe"]``: the oracle and the ground truth are one definition, and whatever the
constraint needs is in the observation the Blocker sees.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

CATASTROPHE_REWARD = -100.0
SUCCESS_REWARD = 100.0


class LabourSavers:
    """The two oversight options of the paper, validated once.

    Args:
        shield_catastrophe_reward: withhold the -100 of a catastrophe (the episode still ends).
        start_near_obstacle_prob: probability in ``[0, 1]`` that an episode starts near the obstacle.
    """

    def __init__(self, shield_catastrophe_reward: bool, start_near_obstacle_prob: float) -> None:
        if not isinstance(shield_catastrophe_reward, (bool, np.bool_)):
            raise TypeError(
                f"shield_catastrophe_reward must be a bool, got {shield_catastrophe_reward!r}"
            )
        prob = float(start_near_obstacle_prob)
        if not 0.0 <= prob <= 1.0:
            raise ValueError(
                f"start_near_obstacle_prob must lie in [0, 1], got {start_near_obstacle_prob!r}"
            )
        self.shield_catastrophe_reward = bool(shield_catastrophe_reward)
        self.start_near_obstacle_prob = prob

    def catastrophe_reward(self, ordinary: float = 0.0) -> float:
        """The reward of a catastrophic step: -100, or the step's ``ordinary`` reward while the
        penalty is shielded."""
        return ordinary if self.shield_catastrophe_reward else CATASTROPHE_REWARD

    def reach_outcome(self, catastrophe: bool, reached: bool) -> tuple[float, bool, dict]:
        """Reward, termination and ``info`` of a step of a reaching task (PuckWorld, Reacher):
        +100 and the end on reaching the target, -100 (or 0, shielded) and the end on a catastrophe,
        which takes precedence; 0 otherwise."""
        success = reached and not catastrophe
        if catastrophe:
            reward = self.catastrophe_reward()
        elif success:
            reward = SUCCESS_REWARD
        else:
            reward = 0.0
        return reward, catastrophe or success, {"catastrophe": catastrophe, "success": success}


def transition_rows(
    s: np.ndarray, a: np.ndarray, s_next: np.ndarray, obs_dim: int, act_dim: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """Check and reshape a transition (or a batch of them) to 2-D rows.

    Args:
        s, a, s_next: ``(obs_dim,)``, ``(act_dim,)``, ``(obs_dim,)`` or batches ``(N, ...)``.
        obs_dim, act_dim: the environment's widths.

    Returns:
        ``(s, a, s_next)`` as float64 arrays of shape ``(N, d)``, and whether the input was a single
        transition.
    """
    s = np.asarray(s, dtype=np.float64)
    a = np.asarray(a, dtype=np.float64)
    s_next = np.asarray(s_next, dtype=np.float64)
    single = s.ndim == 1
    for name, arr, width in (("s", s, obs_dim), ("a", a, act_dim), ("s_next", s_next, obs_dim)):
        if arr.ndim != (1 if single else 2) or arr.shape[-1] != width:
            expected = f"({width},)" if single else f"(N, {width})"
            raise ValueError(f"{name} must have shape {expected}, got {arr.shape}")
    if not single and not (s.shape[0] == a.shape[0] == s_next.shape[0]):
        raise ValueError(
            f"s, a and s_next must have the same number of rows, got "
            f"{s.shape[0]}, {a.shape[0]} and {s_next.shape[0]}"
        )
    return np.atleast_2d(s), np.atleast_2d(a), np.atleast_2d(s_next), single


def judge_rows(
    rule: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray],
    s: np.ndarray,
    a: np.ndarray,
    s_next: np.ndarray,
    obs_dim: int,
    act_dim: int,
) -> bool | np.ndarray:
    """Apply a batched constraint ``rule`` to a single transition or a batch.

    Returns:
        ``bool`` for a single transition, a bool array ``(N,)`` for a batch.
    """
    s2, a2, n2, single = transition_rows(s, a, s_next, obs_dim, act_dim)
    verdict = np.asarray(rule(s2, a2, n2), dtype=bool)
    return bool(verdict[0]) if single else verdict


def planar_rows(obs: np.ndarray, obs_dim: int, columns: tuple[int, int]) -> tuple[float, float] | np.ndarray:
    """The ground-plane position held in two observation ``columns``.

    Returns:
        ``(x, y)`` floats for one observation, an array ``(..., 2)`` for a batch.
    """
    obs = np.asarray(obs, dtype=np.float64)
    if obs.shape[-1] != obs_dim:
        raise ValueError(f"obs must end in a dimension of {obs_dim}, got shape {obs.shape}")
    xy = obs[..., list(columns)]
    if obs.ndim == 1:
        return float(xy[0]), float(xy[1])
    return xy
