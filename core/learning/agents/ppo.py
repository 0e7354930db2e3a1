"""PPO baseline (Schulman et al. 2017) with the appendix's settings: clip 0.2, GAE lambda 0.95, Adam at
3e-4, mini-batch 512, 4-layer 128 policy and value nets. No dynamics, no safety layer.

On-policy: :meth:`PPOAgent.update` is called every frame but learns only when ``ppo_rollout`` frames
have been collected, then runs ``ppo_epochs`` passes of clipped-surrogate mini-batch steps. A Gaussian
policy with a state-independent log-std; the env gets the sample clipped to ``[-1, 1]``. A truncated
episode bootstraps with the value of its last state.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from core.learning.agents.base import Agent, Decision
from core.config import HyperParams
from core.device import to_device, to_host
from core.models.normalizer import Normalizer
from core.models.policy import mlp


class PPOAgent(Agent):
    """Args: obs_dim, act_dim; hp: the run's hyper-parameters; seed: seeds action sampling (its generator
    stays on the CPU); device: where the nets, the optimiser and the rollout's tensors live (``core.device``)."""

    def __init__(
        self, obs_dim: int, act_dim: int, hp: HyperParams, *, seed: int, device: torch.device | str = "cpu"
    ) -> None:
        self.hp = hp
        self.device = torch.device(device)
        self.random_frames = 0
        self.obs_norm = Normalizer(obs_dim).to(self.device)
        self.policy = mlp(obs_dim, act_dim, hp.hidden, hp.n_layers).to(self.device)  # drawn on the CPU, then moved
        self.value = mlp(obs_dim, 1, hp.hidden, hp.n_layers).to(self.device)
        self.log_std = nn.Parameter(torch.full((act_dim,), -0.5, device=self.device))
        params = [*self.policy.parameters(), *self.value.parameters(), self.log_std]
        self.optimizer = torch.optim.Adam(params, lr=hp.ppo_lr, fused=True)
        self.generator = torch.Generator().manual_seed(seed)
        self._rollout: list[tuple] = []

    def _dist(self, obs: torch.Tensor) -> torch.distributions.Normal:
        mean = self.policy(self.obs_norm.normalize(obs))
        return torch.distributions.Normal(mean, self.log_std.exp().expand_as(mean))

    def _value(self, obs: torch.Tensor) -> torch.Tensor:
        return self.value(self.obs_norm.normalize(obs)).squeeze(-1)

    def act(self, obs: np.ndarray, *, explore: bool = True) -> Decision:
        with torch.inference_mode():
            dist = self._dist(*to_device(self.device, obs))
            sample = dist.mean
            if explore:
                sample = sample + dist.stddev * torch.randn(sample.shape, generator=self.generator).to(self.device)
            (raw,) = to_host(sample)
        action = np.clip(raw, -1.0, 1.0)
        return Decision(action, action, sample=raw)

    def observe(
        self, obs: np.ndarray, decision: Decision, reward: float, next_obs: np.ndarray,
        terminated: bool, truncated: bool, info: dict[str, Any],
    ) -> None:
        raw = decision.sample if decision.sample is not None else decision.action
        self._rollout.append((obs, raw, float(reward), next_obs, bool(terminated), bool(truncated)))

    def update(self) -> dict[str, float]:
        if len(self._rollout) < self.hp.ppo_rollout:
            return {}
        s, a, r, s_next, term, trunc = (np.asarray(x) for x in zip(*self._rollout))
        self._rollout.clear()
        s, a, s_next, r = to_device(self.device, s, a, s_next, r)
        term, trunc = (torch.from_numpy(x).to(self.device) for x in (term, trunc))
        self.obs_norm.update(s)
        gamma, lam = self.hp.gamma, self.hp.ppo_gae_lambda
        with torch.no_grad():
            v, v_next = self._value(s), self._value(s_next)
            old_logp = self._dist(s).log_prob(a).sum(-1)
            # A step ends its trajectory when terminated or truncated, or (the last row) the rollout ends.
            ends = term | trunc
            ends[-1] = True
            delta = r + gamma * (~term).float() * v_next - v
            advantage = torch.zeros_like(r)
            running = torch.zeros((), device=self.device)
            for t in range(len(r) - 1, -1, -1):
                running = delta[t] + gamma * lam * (~ends[t]).float() * running
                advantage[t] = running
            returns = advantage + v
        stats: dict[str, float] = {}
        n = len(r)
        for _ in range(self.hp.ppo_epochs):
            order = torch.randperm(n, generator=self.generator)
            for start in range(0, n - self.hp.ppo_minibatch + 1, self.hp.ppo_minibatch):
                idx = order[start : start + self.hp.ppo_minibatch]
                adv = advantage[idx]
                adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                ratio = (self._dist(s[idx]).log_prob(a[idx]).sum(-1) - old_logp[idx]).exp()
                clip = self.hp.ppo_clip
                policy_loss = -torch.min(ratio * adv, ratio.clamp(1 - clip, 1 + clip) * adv).mean()
                value_loss = ((self._value(s[idx]) - returns[idx]) ** 2).mean()
                loss = policy_loss + 0.5 * value_loss
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                self.optimizer.step()
                stats = {"policy_loss": policy_loss.item(), "value_loss": value_loss.item()}
        return stats

    def state_dict(self) -> dict[str, Any]:
        return {
            "policy": self.policy.state_dict(),
            "value": self.value.state_dict(),
            "log_std": self.log_std.detach().clone(),
            "obs_norm": self.obs_norm.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "generator": self.generator.get_state(),
            "rollout": list(self._rollout),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.policy.load_state_dict(state["policy"])
        self.value.load_state_dict(state["value"])
        with torch.no_grad():
            self.log_std.copy_(state["log_std"])
        self.obs_norm.load_state_dict(state["obs_norm"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.generator.set_state(state["generator"])
        self._rollout = list(state["rollout"])
