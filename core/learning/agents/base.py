"""One surface for every algorithm (MBHI, HIRL, STEVE, DDPG, PPO): act, observe, update, save, load.

The trainer (Algorithm 2) talks to an :class:`Agent` only; it never branches on the algorithm's name.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from core.safety.interceptor import Lookahead, MPCPlan, Replan


@dataclass
class Decision:
    """What the agent does in one state.

    Attributes:
        action: the action sent to the env, ``(act,)`` float32 in ``[-1, 1]``.
        proposed: the policy's own action (equal to ``action`` unless the safety layer replaced it).
        lookahead: the Eq. 11 check, for agents with a safety layer.
        plan: the MPC plan that replaced ``proposed`` (Algorithm 1), when blocked: the executed one.
        replan: when that plan was itself risky and planned again for safety alone, both plans and the
            choice (``core.safety.interceptor.Replan``; ``replan_risky_plans``).
        sample: a stochastic policy's raw sample before clipping (PPO needs its log-probability).
    """

    action: np.ndarray
    proposed: np.ndarray
    lookahead: Lookahead | None = None
    plan: MPCPlan | None = None
    sample: np.ndarray | None = None
    replan: Replan | None = None

    @property
    def blocked(self) -> bool:
        """Whether the safety layer replaced the policy's action."""
        return self.plan is not None

    @property
    def explored(self) -> bool:
        """Whether the executed action is the policy's plus exploration noise, which passed its own check."""
        lookahead = self.lookahead
        return (
            lookahead is not None and not self.blocked
            and lookahead.explored_action is not None and not lookahead.explored_blocked
        )


class Agent(ABC):
    """The interface shared by every algorithm.

    Attributes:
        random_frames: frames of uniform random actions before learning (``N_0`` of Algorithm 2).
    """

    random_frames: int = 0

    @abstractmethod
    def act(self, obs: np.ndarray, *, explore: bool = True) -> Decision:
        """Choose the action for ``obs`` (the safety layer, if any, checks and may replace it)."""

    @abstractmethod
    def observe(
        self, obs: np.ndarray, decision: Decision, reward: float, next_obs: np.ndarray,
        terminated: bool, truncated: bool, info: dict[str, Any],
    ) -> None:
        """Store the transition the env produced for ``decision``."""

    @abstractmethod
    def update(self) -> dict[str, float]:
        """The learning of one env frame (Algorithm 2: one model and one policy update); returns losses."""

    def pretrain(self, n_steps: int) -> None:
        """Pre-train the dynamics ``n_steps`` times on the random frames (Algorithm 2, line 3)."""

    def end_episode(self, states: np.ndarray, actions: np.ndarray) -> None:
        """Called with an episode's states and executed actions when it ends."""

    @property
    def lam(self) -> float:
        """The exploration weight lambda of Eq. 15 (0 for agents without active exploration)."""
        return 0.0

    @property
    def detection_length(self) -> int | None:
        """``C`` of the safety layer's check (Eq. 11; 1 for HIRL), or None for agents without one."""
        return None

    def blocker_scores(self, s: np.ndarray, a: np.ndarray, s_next: np.ndarray) -> np.ndarray | None:
        """Each Blocker member's probability of catastrophe on one real transition, ``(N_B,)``; None
        for agents without a Blocker (catastrophe attribution, ``core.safety.attribution``)."""
        return None

    @property
    def current_blocker(self) -> torch.nn.Module | None:
        """The Blocker the checks use now, or None for agents without one."""
        return None

    def set_blocker(self, blocker: torch.nn.Module) -> None:
        """Check with ``blocker`` from the next step on (a run taking up a new Blocker while it trains);
        agents without a Blocker refuse."""
        raise TypeError(f"{type(self).__name__} has no Blocker to replace")

    @abstractmethod
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue learning exactly: weights, optimisers, buffers, generators."""

    @abstractmethod
    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Inverse of :meth:`state_dict`."""

    def save(self, path: str | Path) -> None:
        """Write :meth:`state_dict` to ``path``."""
        torch.save(self.state_dict(), Path(path))

    def load(self, path: str | Path) -> None:
        """Read a file written by :meth:`save` into this agent."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no agent file at {path}")
        self.load_state_dict(torch.load(path, map_location="cpu", weights_only=False))
