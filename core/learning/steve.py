"""STEVE (Buckman et al. 2018), the learner under MBHI: a Q ensemble trained on value-expansion targets.

For a batch of real transitions ``(s_t, a_t, r_t, s_{t+1}, d_t)`` the candidate targets of Eq. 5 are

    T_h = r_t + sum_{i=1..h} gamma^i D_{i-1} R(s_{t+i}, a_{t+i}, s_{t+i+1}) + gamma^{h+1} D_h Q^-(s_{t+h+1}, pi(s_{t+h+1}))

for ``h = 0..H``, with ``s_{t+1}`` the real next state, ``s_{t+i+1} = T(s_{t+i}, pi(s_{t+i}))`` imagined,
``D_0 = 1 - d_t`` and ``D_i = D_{i-1} (1 - E[D_psi](s_{t+i}, a_{t+i}, s_{t+i+1}))`` the probability of not
having terminated (the paper prints ``d_t`` for ``1 - d_t``). As in STEVE, every combination of
transition member (its own imagined trajectory), reward member and Q member gives one sample of ``T_h``;
the termination ensemble enters through its mean. Eq. 6 mixes the per-horizon sample means with weights
proportional to the inverse sample variances. ``T_0`` is the TD target of Eq. 3, so with ``H = 0`` and one
Q member (the DDPG baseline, ``core.learning.agents``) this is plain DDPG.

The bootstrap action is ``pi_theta`` (Eq. 3) and ``Q^-`` a soft-updated target copy (the appendix).
"""

from __future__ import annotations

import copy

import torch
from torch import nn

from core.compiled_update import AheadOfTimeUpdate, ParameterGradient, adam_hyperparameters, adam_state, adam_step_
from core.models.dynamics import DynamicsEnsemble
from core.models.ensemble import EnsembleMLP
from core.models.policy import Actor

VARIANCE_EPS = 1e-6


def inverse_variance_mix(candidates: torch.Tensor) -> torch.Tensor:
    """Eq. 6: ``candidates`` ``(H + 1, M, B)`` (``M`` samples of each ``T_h``) -> ``(B,)``.

    The mean of each ``T_h`` over its samples, weighted by ``1 / (variance + eps)`` normalised over ``h``.
    """
    mean = candidates.mean(1)
    variance = candidates.var(1, unbiased=False)
    weight = 1.0 / (variance + VARIANCE_EPS)
    return (weight * mean).sum(0) / weight.sum(0)


class SteveLearner(nn.Module):
    """Actor, Q ensemble, target Q and their optimisers; :meth:`update` is one policy update.

    Args:
        obs_dim, act_dim: widths.
        n_q: size of the Q ensemble.
        hidden, n_layers: size of the actor and Q nets.
        lr: Adam learning rate of both.
        gamma: discount.
        tau: soft target update rate.
        horizon: STEVE's ``H`` (0: no value expansion).
        action_l2: weight of ``|a|^2`` (batch mean) in the actor's loss (HER's ``action_l2``,
            Andrychowicz et al. 2017): a prior toward small actions, which keeps the tanh head out of
            saturation, where its gradient vanishes and the policy stays pinned at the action bounds
            (pressed into a wall, on PuckWorld). 0: plain DDPG/STEVE.
        compile_update: run :meth:`update` (target, both gradient steps, the target update) as one
            compiled program (``core.compiled_update``; equal up to float summation order).
        device: where the nets and optimisers live (``core.device``; initialised on the CPU first).
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        *,
        n_q: int = 4,
        hidden: int = 128,
        n_layers: int = 4,
        lr: float = 3e-4,
        gamma: float = 0.99,
        tau: float = 0.005,
        horizon: int = 3,
        action_l2: float = 0.0,
        compile_update: bool = False,
        device: torch.device | str = "cpu",
    ) -> None:
        super().__init__()
        self.gamma = gamma
        self.tau = tau
        self.horizon = horizon
        self.action_l2 = action_l2
        self.actor = Actor(obs_dim, act_dim, hidden, n_layers)
        self.q = EnsembleMLP(n_q, obs_dim + act_dim, 1, hidden, n_layers, activation=nn.ReLU)
        self.q_target = copy.deepcopy(self.q).requires_grad_(False)
        self.to(device)
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=lr, fused=True)
        self.q_optimizer = torch.optim.Adam(self.q.parameters(), lr=lr, fused=True)
        self._q_gradient = ParameterGradient(self, SteveLearner.critic_loss, self.q)
        self._actor_gradient = ParameterGradient(self, SteveLearner.actor_loss, self.actor)
        self._adam_hyper = adam_hyperparameters(self.q_optimizer), adam_hyperparameters(self.actor_optimizer)
        self._step = (
            AheadOfTimeUpdate(self._functional_step, self._eager_step, "STEVE update", self) if compile_update else None
        )

    def q_values(self, net: EnsembleMLP, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """Q of every member of ``net`` at ``(s, a)`` ``(N, .)`` -> ``(E_Q, N)`` (normalised inside)."""
        return net(torch.cat([self.actor.obs_norm.normalize(s), a], dim=-1)).squeeze(-1)

    def candidate_targets(
        self,
        r: torch.Tensor,
        s_next: torch.Tensor,
        done: torch.Tensor,
        dynamics: DynamicsEnsemble | None,
    ) -> torch.Tensor:
        """Eq. 5: every sample of ``T_0..T_H``, ``(H + 1, E_Q * E_R * E_T, B)``.

        Args:
            r: ``(B,)`` the (shaped) reward of the real step.
            s_next: ``(B, obs)`` the real next state.
            done: ``(B,)`` bool, the real termination flag.
            dynamics: the learned model; ``None`` allows only ``H = 0``.
        """
        if self.horizon > 0 and dynamics is None:
            raise ValueError("a STEVE horizon > 0 needs a dynamics model")
        n_q = self.q_target.n_members
        n_t = dynamics.n_members if dynamics is not None else 1
        n_r = dynamics.reward_net.n_members if dynamics is not None else 1
        batch, obs_dim = s_next.shape
        # At h = 0 every trajectory is at the real next state: pi and Q^- run once on (B, obs), and the
        # transition members start their own trajectories from it; from h = 1 on, x is (E_T, B, obs).
        x = s_next
        alive = 1.0 - done.to(r.dtype)  # D_h: (B,), then (E_T, B)
        imagined = r.new_zeros(1, 1, batch)  # discounted imagined rewards: then (E_R, E_T, B)
        targets = []
        for h in range(self.horizon + 1):
            a = self.actor(x)
            q = self.q_values(self.q_target, x.reshape(-1, obs_dim), a.reshape(-1, a.shape[-1]))
            q = q.reshape(n_q, 1, -1, batch)  # (E_Q, 1, E_T or 1, B)
            discount = self.gamma ** (h + 1)
            t_h = r + imagined.unsqueeze(0) + discount * alive * q
            targets.append(t_h.expand(n_q, n_r, n_t, batch).reshape(-1, batch))
            if h == self.horizon:
                break
            x_next = dynamics.transition(x, a)  # (E_T, B, obs): trajectory j follows member j
            flat = (
                x.expand(n_t, batch, obs_dim).reshape(n_t * batch, -1),
                a.expand(n_t, batch, -1).reshape(n_t * batch, -1),
                x_next.reshape(n_t * batch, -1),
            )
            r_hat, p_done = dynamics.reward_and_termination(*flat)
            r_hat = r_hat.reshape(-1, n_t, batch)  # (E_R, E_T, B)
            p_done = p_done.mean(0).reshape(n_t, batch)
            imagined = imagined + discount * alive * r_hat
            alive = alive * (1.0 - p_done)
            x = x_next
        return torch.stack(targets)

    def target(
        self, r: torch.Tensor, s_next: torch.Tensor, done: torch.Tensor, dynamics: DynamicsEnsemble | None
    ) -> torch.Tensor:
        """The STEVE target of Eq. 6, ``(B,)``, without gradient."""
        with torch.no_grad():
            return inverse_variance_mix(self.candidate_targets(r, s_next, done, dynamics))

    def critic_loss(self, s: torch.Tensor, a: torch.Tensor, y: torch.Tensor, weight: torch.Tensor) -> tuple[torch.Tensor, tuple]:
        """The Q ensemble's weighted squared error to the target ``y`` (Eq. 3 with Eq. 6's target)."""
        q = self.q_values(self.q, s, a)
        return (((q - y) ** 2).sum(0) * weight).sum(), ()

    def actor_loss(self, s: torch.Tensor, weight: torch.Tensor) -> tuple[torch.Tensor, tuple]:
        """DDPG's actor loss, ``-mean_e Q_e(s, pi(s))`` plus the ``action_l2`` prior, weighted."""
        action = self.actor(s)
        q_pi = self.q_values(self.q, s, action).mean(0)
        return ((self.action_l2 * action.pow(2).sum(-1) - q_pi) * weight).sum(), ()

    def update(
        self, batch: dict[str, torch.Tensor], reward: torch.Tensor, dynamics: DynamicsEnsemble | None
    ) -> dict[str, float]:
        """One critic step on the STEVE target, one actor step, one soft target update.

        Args:
            batch: ``s, a, s_next, d, w`` from the replay buffer (``w``: importance weights).
            reward: ``(B,)`` the reward to learn from (Eq. 15's shaped reward for MBHI).
            dynamics: the learned model (``None`` for DDPG).
        """
        inputs = (batch["s"], batch["a"], batch["s_next"], batch["d"], batch["w"], reward, dynamics)
        if self._step is None:
            stats = self._eager_step(None, None, *inputs)
        else:
            stats = self._step(adam_state(self.q_optimizer), adam_state(self.actor_optimizer), *inputs)
        return dict(zip(("q_loss", "actor_loss", "target_mean"), stats.tolist()))

    def _eager_step(self, _q_state, _actor_state, s, a, s_next, d, w, reward, dynamics) -> torch.Tensor:
        """The update with autograd and ``torch.optim.Adam``; ``(q_loss, actor_loss, target_mean)``."""
        self.actor.obs_norm.update(s)
        weight = w / w.sum().clamp_min(1e-8)
        y = self.target(reward, s_next, d, dynamics)
        q_loss, _ = self.critic_loss(s, a, y, weight)
        self.q_optimizer.zero_grad(set_to_none=True)
        q_loss.backward()
        self.q_optimizer.step()

        self.q.requires_grad_(False)
        actor_loss, _ = self.actor_loss(s, weight)
        self.actor_optimizer.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_optimizer.step()
        self.q.requires_grad_(True)
        self._update_target()
        return torch.stack([q_loss.detach(), actor_loss.detach(), y.mean()])

    def _functional_step(self, q_state, actor_state, s, a, s_next, d, w, reward, dynamics) -> torch.Tensor:
        """:meth:`_eager_step` as a pure function of the parameters and Adam's moments (``q_state``,
        ``actor_state``: ``core.compiled_update.adam_state``), updated in place with the parameters. The actor's
        step reads the critic after its step, as the eager update does."""
        self.actor.obs_norm.update(s)
        weight = w / w.sum().clamp_min(1e-8)
        y = self.target(reward, s_next, d, dynamics)
        q_params, actor_params = list(self.q.parameters()), list(self.actor.parameters())
        grads, (q_loss, _) = self._q_gradient(q_params, s, a, y, weight)
        adam_step_(q_params, q_state, grads, self._adam_hyper[0])
        grads, (actor_loss, _) = self._actor_gradient(actor_params, s, weight)
        adam_step_(actor_params, actor_state, grads, self._adam_hyper[1])
        self._update_target()
        return torch.stack([q_loss, actor_loss, y.mean()])

    def _update_target(self) -> None:
        """The soft target update ``Q^- <- Q^- + tau (Q - Q^-)``, one ``foreach`` lerp."""
        with torch.no_grad():
            torch._foreach_lerp_(list(self.q_target.parameters()), list(self.q.parameters()), self.tau)

    def optimizer_state(self) -> dict:
        """Both optimisers' states (checkpoints)."""
        return {"actor": self.actor_optimizer.state_dict(), "q": self.q_optimizer.state_dict()}

    def load_optimizer_state(self, state: dict) -> None:
        """Inverse of :meth:`optimizer_state`."""
        self.actor_optimizer.load_state_dict(state["actor"])
        self.q_optimizer.load_state_dict(state["q"])
