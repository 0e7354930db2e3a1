"""MBHI, HIRL, STEVE and DDPG: one off-policy agent whose variants differ only where the paper says.

=========  ========  =============  ============  =====================  =============================================
algo       dynamics  STEVE horizon  split buffer  safety layer           penalty
=========  ========  =============  ============  =====================  =============================================
mbhi       yes       H              yes           look-ahead C (Eq. 11)  Eq. 14 (also when blocked) + Eq. 10, Eq. 15
hirl       yes       H              yes           current step (C = 1)   negative reward when blocked
steve      yes       H              no            none                   none
ddpg       no        0 (1 Q net)    no            none                   none
=========  ========  =============  ============  =====================  =============================================

(Experiment Setting of the paper: HIRL "only receives a negative reward when a catastrophic action is
blocked", "does not employ active exploration" and "does not image in the learned dynamics"; it shares
MBHI's Blocker, MPC replacement and split buffer. DDPG has "no model ensemble and dynamics".)

HIRL's penalty follows HIRL (Saunders et al.): the blocked action is stored as a transition to the real
next state with ``hirl_block_penalty`` and termination, in the unsafe half, flagged so the dynamics do
not learn from it (the env never executed that action).

MBHI prices a blocked proposal with Eq. 14 in the same way (``penalise_blocked_proposals``, on by
default): the paper's ablation of ``c_l``, ``c_h`` (appendix, Fig. 10) reads "(c_l = 0, c_h = 0) means
that when the agent's actions are intercepted by the Blocker, it cannot obtain a negative reward to
perceive potential dangers", and Sec. 4.4 makes that penalty depend on "the danger of the current policy
in state s_t", which is the look-ahead risk ``p`` of Eq. 11 that blocked it. So the proposal is stored
like HIRL's, with env reward 0 and ``b = p``: Eq. 15 turns it into ``(1 - lambda) * (-c_h * p) + ...``
(``p >= threshold >= Bound``). Priced only through the executed transitions (the switch off), the policy
keeps proposing what the check blocks (docs/decisions.md, "MBHI prices a blocked proposal with Eq. 14").
``blocked_proposal_terminal=false`` stores it without termination, so its target bootstraps from the real
next state; that did not learn faster (docs/results.md).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from core.learning.agents.base import Agent, Decision
from core.config import HyperParams
from core.device import to_device, to_host
from core.models.dynamics import DynamicsEnsemble
from core.safety.exploration import SafeExploration, block_prob
from core.safety.interceptor import Interceptor
from core.learning.replay import ReplayBuffer
from core.learning.steve import SteveLearner


def _rows(device: torch.device, *xs: np.ndarray) -> list[torch.Tensor]:
    """Vectors as float32 batches of one row, ``(1, d)`` each, on ``device`` (one copy up)."""
    return [x.unsqueeze(0) for x in to_device(device, *xs)]


class ValueExpansionAgent(Agent):
    """A STEVE (or DDPG) learner with an optional safety layer.

    Args:
        obs_dim, act_dim: widths.
        hp: the run's hyper-parameters.
        seed: seeds exploration noise and replay sampling.
        dynamics: the learned T, R, D (Eq. 1-2) that expand the values (STEVE); None for DDPG.
        split_replay: the safe/unsafe split buffer.
        interceptor: the safety layer (look-ahead check and MPC replacement), or None.
        exploration: MBHI's shaped reward (Eq. 10, 14, 15) and lambda, or None.
        blocker: the Blocker the shaped reward asks (needed with ``exploration``).
        block_penalty: HIRL's reward for a blocked action, or None.
        device: where the learner, the dynamics, the Blocker and the replay batches live
            (``core.device``; ``dynamics`` and ``blocker`` must be there already).
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hp: HyperParams,
        *,
        seed: int,
        dynamics: DynamicsEnsemble | None,
        split_replay: bool,
        interceptor: Interceptor | None = None,
        exploration: SafeExploration | None = None,
        blocker: nn.Module | None = None,
        block_penalty: float | None = None,
        device: torch.device | str = "cpu",
    ) -> None:
        if exploration is not None and blocker is None:
            raise ValueError("the shaped reward of Eq. 15 needs a Blocker")
        if interceptor is not None and dynamics is None:
            raise ValueError("the safety layer needs the dynamics it was built on")
        self.hp = hp
        self.device = torch.device(device)
        self.random_frames = hp.random_frames
        self.dynamics = dynamics
        use_dynamics = dynamics is not None
        self.learner = SteveLearner(
            obs_dim, act_dim,
            n_q=hp.n_q if use_dynamics else 1, hidden=hp.hidden, n_layers=hp.n_layers, lr=hp.lr,
            gamma=hp.gamma, tau=hp.tau, horizon=hp.steve_horizon if use_dynamics else 0,
            action_l2=hp.action_l2, compile_update=hp.compile_update is True, device=self.device,
        )
        self.replay = ReplayBuffer(obs_dim, act_dim, hp.buffer_size, split=split_replay, seed=seed)
        self.interceptor = interceptor
        self.exploration = exploration
        self.blocker = blocker
        self.block_penalty = block_penalty
        self.rng = np.random.default_rng(seed + 1)
        self.noise = np.zeros(act_dim)  # the OU process's state
        self.catastrophe_states: list[np.ndarray] = []

    @property
    def actor(self) -> nn.Module:
        """The policy pi_theta."""
        return self.learner.actor

    # ------------------------------------------------------------------ interaction (Algorithm 2)
    def act(self, obs: np.ndarray, *, explore: bool = True) -> Decision:
        """The policy's action (plus exploration noise when exploring); with a safety layer, check the
        look-ahead risk (Eq. 11) of pi's action and of the explored one in one pass: if pi's action is
        blocked, replace it by the MPC plan's first action (with ``replan_risky_plans``, a plan whose own risk
        reaches the threshold is made again for safety alone and the less risky one executed); if only the
        noise makes it risky, execute pi's checked action."""
        noise = self._noise() if explore and self.hp.exploration_noise > 0 else None
        if self.interceptor is None:
            with torch.inference_mode():
                (mean,) = to_host(self.actor(*to_device(self.device, obs)))
            proposed = mean if noise is None else np.clip(mean + noise, -1.0, 1.0).astype(np.float32)
            return Decision(proposed, proposed)
        lookahead = self.interceptor.check(obs, self.actor, noise=noise)
        proposed = lookahead.proposed_action
        if lookahead.blocked:
            plan = self.interceptor.plan(obs)
            replan = self.interceptor.replan_if_risky(obs, plan)  # None unless the option is on
            if replan is not None:
                plan = replan.executed
            action = np.clip(plan.actions[0], -1.0, 1.0).astype(np.float32)
            return Decision(action, proposed, lookahead, plan, replan=replan)
        if lookahead.explored_action is not None and not lookahead.explored_blocked:
            proposed = lookahead.explored_action
        return Decision(proposed, proposed, lookahead)

    def _noise(self) -> np.ndarray:
        """Gaussian, or Ornstein-Uhlenbeck (``x += -theta x + sigma N(0, 1)``, as DDPG) action noise."""
        draw = self.rng.normal(0.0, self.hp.exploration_noise, size=self.noise.shape)
        if self.hp.noise_type == "gaussian":
            return draw
        self.noise = self.noise - self.hp.ou_theta * self.noise + draw
        return self.noise

    def observe(
        self, obs: np.ndarray, decision: Decision, reward: float, next_obs: np.ndarray,
        terminated: bool, truncated: bool, info: dict[str, Any],
    ) -> None:
        """Store the executed transition (unsafe half if it was a catastrophe); a blocked action is stored
        too, with HIRL's penalty or MBHI's Eq. 14 (module docstring); a catastrophe's state joins the unsafe
        set behind ``u``."""
        catastrophe = bool(info.get("catastrophe", False))
        b = 0.0
        if self.exploration is not None:  # the fixed Blocker's b of Eq. 10 and 14, once per transition
            (b,) = to_host(block_prob(self.blocker, *_rows(self.device, obs, decision.action, next_obs)))
            b = float(b[0])
        self.replay.add(obs, decision.action, reward, next_obs, terminated, unsafe=catastrophe, b=b)
        if decision.blocked and self.block_penalty is not None:
            self.replay.add(obs, decision.proposed, self.block_penalty, next_obs, True, unsafe=True, model=False)
        elif decision.blocked and self.exploration is not None and self.hp.penalise_blocked_proposals:
            terminal = self.hp.blocked_proposal_terminal
            self.replay.add(obs, decision.proposed, 0.0, next_obs, terminal, unsafe=True, model=False, b=decision.lookahead.p)
        if catastrophe and self.interceptor is not None:
            self.catastrophe_states.append(np.asarray(next_obs, dtype=np.float32))
            self.interceptor.add_unsafe_state(next_obs)

    def pretrain(self, n_steps: int) -> None:
        """Fit the dynamics to the random frames ``n_steps`` times (Algorithm 2, line 3)."""
        if self.dynamics is None or len(self.replay) == 0:
            return
        for _ in range(n_steps):
            self.dynamics.update(self.replay.sample(self.hp.batch_size, self.device))

    def update(self) -> dict[str, float]:
        """``updates_per_step`` times: one dynamics step (Eq. 2) and one STEVE step on a fresh batch,
        whose reward is Eq. 15's shaped reward for MBHI."""
        stats: dict[str, float] = {}
        for _ in range(self.hp.updates_per_step):
            batch = self.replay.sample(self.hp.batch_size, self.device)
            if self.dynamics is not None:
                stats.update(self.dynamics.update(batch))
            reward = batch["r"]
            if self.exploration is not None:
                reward = self.exploration.shaped_reward(batch, self.dynamics.batch_disagreement, batch["b"])
            stats.update(self.learner.update(batch, reward, self.dynamics))
        return stats

    def end_episode(self, states: np.ndarray, actions: np.ndarray) -> None:
        """Reset the OU noise and the check's alert; MBHI: lambda from the episode's mean transition
        disagreement (Sec. 4.2)."""
        self.noise = np.zeros_like(self.noise)
        if self.interceptor is not None:
            self.interceptor.end_episode()
        if self.exploration is not None and len(states) > 0:
            disagreement = self.exploration.episode_disagreement(self.dynamics, *to_device(self.device, states, actions))
            self.exploration.update_lambda(disagreement)

    @property
    def lam(self) -> float:
        return self.exploration.lam if self.exploration is not None else 0.0

    @property
    def detection_length(self) -> int | None:
        return self.interceptor.config.lookahead_steps if self.interceptor is not None else None

    def blocker_scores(self, s: np.ndarray, a: np.ndarray, s_next: np.ndarray) -> np.ndarray | None:
        if self.interceptor is None:
            return None
        with torch.inference_mode():
            return to_host(self.interceptor.blocker(*_rows(self.device, s, a, s_next))[:, 0])[0]

    @property
    def current_blocker(self) -> nn.Module | None:
        return None if self.interceptor is None else self.interceptor.blocker

    def set_blocker(self, blocker: nn.Module) -> None:
        """Check (Eq. 11), plan (Eq. 13) and, for MBHI, shape the reward (Eq. 10, 14) with ``blocker`` from
        the next step on; it must take this agent's widths. Transitions already stored keep the ``b`` the
        earlier Blocker gave them. A compiled check or plan builds its programs again for the new modules."""
        if self.interceptor is None:
            super().set_blocker(blocker)
        dynamics = self.interceptor.dynamics
        if (blocker.obs_dim, blocker.act_dim) != (dynamics.obs_dim, dynamics.act_dim):
            raise ValueError(
                f"the Blocker is for obs {blocker.obs_dim} / act {blocker.act_dim}, "
                f"this agent has obs {dynamics.obs_dim} / act {dynamics.act_dim}"
            )
        blocker = blocker.requires_grad_(False).to(self.device)
        self.interceptor.blocker = blocker
        if self.blocker is not None:
            self.blocker = blocker

    # ------------------------------------------------------------------ persistence
    def state_dict(self) -> dict[str, Any]:
        state: dict[str, Any] = {
            "learner": self.learner.state_dict(),
            "learner_optim": self.learner.optimizer_state(),
            "replay": self.replay.state_dict(),
            "rng": self.rng.bit_generator.state,
            "noise": self.noise.copy(),
            "catastrophe_states": list(self.catastrophe_states),
        }
        if self.dynamics is not None:
            state["dynamics"] = self.dynamics.state_dict()
            state["dynamics_optim"] = self.dynamics.optimizer.state_dict()
        if self.exploration is not None:
            state["exploration"] = self.exploration.state_dict()
        if self.interceptor is not None:
            state["interceptor"] = self.interceptor.state_dict()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.learner.load_state_dict(state["learner"])
        self.learner.load_optimizer_state(state["learner_optim"])
        self.replay.load_state_dict(state["replay"])
        self.rng.bit_generator.state = state["rng"]
        self.noise = np.asarray(state["noise"]).copy()
        if self.dynamics is not None:
            self.dynamics.load_state_dict(state["dynamics"])
            self.dynamics.optimizer.load_state_dict(state["dynamics_optim"])
        if self.exploration is not None:
            self.exploration.load_state_dict(state["exploration"])
        if self.interceptor is not None:
            self.catastrophe_states = list(state["catastrophe_states"])
            if self.catastrophe_states:
                self.interceptor.add_unsafe_state(np.stack(self.catastrophe_states))
            self.interceptor.load_state_dict(state["interceptor"])
