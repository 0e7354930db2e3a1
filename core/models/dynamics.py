"""The learned dynamics of STEVE and MBHI: transition, reward and termination ensembles (Eq. 1-2).

* Transition ensemble ``T_xi`` (``N_T`` members): ``(s, a) -> s'``; each member predicts the normalised
  state change, so ``s' = s + denormalise(net(normalise(s), a))``.
* Reward ensemble ``R_phi`` (``N_R`` members): ``(s, a, s') -> r``, fitted to normalised rewards.
* Termination ensemble ``D_psi`` (``N_D`` members): ``(s, a, s') -> P(d)``, fitted with cross-entropy.

All three are :class:`core.models.ensemble.EnsembleMLP` (one batched matmul per layer for all members). The
methods are differentiable (the MPC's gradient steps and u need it); callers that need no gradient wrap
them in ``torch.inference_mode``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from core.compiled_update import AheadOfTimeUpdate, ParameterGradient, adam_hyperparameters, adam_state, adam_step_
from core.models.ensemble import EnsembleMLP, WeightStorage
from core.models.normalizer import Normalizer

LOSS_NAMES = ("transition_loss", "reward_loss", "termination_loss")


class DynamicsEnsemble(nn.Module):
    """Transition, reward and termination ensembles with their normalisers and one Adam optimiser.

    Args:
        obs_dim: observation width.
        act_dim: action width (actions are in ``[-1, 1]``, so they are not normalised).
        n_transition, n_reward, n_termination: ``N_T``, ``N_R``, ``N_D``.
        hidden, n_layers: size of the reward and termination nets.
        transition_hidden, transition_layers: size of the transition nets.
        transition_storage: weight layout of the transition nets (``core.models.ensemble``: ``out_in`` makes
            the compiled look-ahead of Eq. 11 stream the paper's 512-wide weights at memory speed).
        lr: Adam learning rate.
        compile_update: run :meth:`update`'s loss, gradient and Adam step as one compiled program
            (``core.compiled_update``; equal up to float summation order).
        device: where the nets, normalisers and optimiser live (``core.device``); the weights are drawn
            on the CPU first, so a seed gives the same initial model on every device.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        *,
        n_transition: int = 4,
        n_reward: int = 4,
        n_termination: int = 4,
        hidden: int = 128,
        n_layers: int = 4,
        transition_hidden: int = 512,
        transition_layers: int = 8,
        transition_storage: WeightStorage = "out_in",
        lr: float = 3e-4,
        compile_update: bool = False,
        device: torch.device | str = "cpu",
    ) -> None:
        super().__init__()
        self.obs_dim = obs_dim
        self.act_dim = act_dim
        self.transition_net = EnsembleMLP(
            n_transition, obs_dim + act_dim, obs_dim, transition_hidden, transition_layers,
            storage=transition_storage,
        )
        self.reward_net = EnsembleMLP(n_reward, 2 * obs_dim + act_dim, 1, hidden, n_layers)
        self.termination_net = EnsembleMLP(n_termination, 2 * obs_dim + act_dim, 1, hidden, n_layers)
        self.state_norm = Normalizer(obs_dim)
        self.delta_norm = Normalizer(obs_dim)
        self.reward_norm = Normalizer(1)
        self.to(device)
        self.optimizer = torch.optim.Adam(self.parameters(), lr=lr, fused=True)  # one kernel per step
        self.batch_disagreement: torch.Tensor | None = None
        self._step = (
            AheadOfTimeUpdate(self._functional_step, self._eager_step, "dynamics update", self) if compile_update else None
        )
        self._gradient = ParameterGradient(self, DynamicsEnsemble.loss_terms, self)
        self._adam_hyper = adam_hyperparameters(self.optimizer)

    @classmethod
    def from_hyperparams(cls, obs_dim: int, act_dim: int, hp, device: torch.device | str = "cpu") -> "DynamicsEnsemble":
        """Sizes and learning rate from a run's ``core.config.HyperParams``, on ``device``."""
        return cls(
            obs_dim, act_dim,
            n_transition=hp.n_transition, n_reward=hp.n_reward, n_termination=hp.n_termination,
            hidden=hp.hidden, n_layers=hp.n_layers,
            transition_hidden=hp.transition_hidden, transition_layers=hp.transition_layers,
            transition_storage=hp.transition_storage, lr=hp.lr, compile_update=hp.compile_update is True, device=device,
        )

    @property
    def n_members(self) -> int:
        """``N_T``, the number of transition members (the look-ahead rolls out each of them)."""
        return self.transition_net.n_members

    def transition(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """Next states of every transition member, ``(E_T, B, obs)``.

        ``s``/``a`` are ``(B, .)`` (shared by all members) or ``(E_T, B, .)`` (member ``e`` gets slice ``e``).
        """
        delta = self.transition_net(torch.cat([self.state_norm.normalize(s), a], dim=-1))
        return s + self.delta_norm.denormalize(delta)

    def _pair_features(self, s: torch.Tensor, a: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        return torch.cat([self.state_norm.normalize(s), a, self.state_norm.normalize(s_next)], dim=-1)

    def reward(self, s: torch.Tensor, a: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        """Predicted reward of every reward member, ``(E_R, B)`` (inputs as in :meth:`transition`)."""
        return self._reward_of(self._pair_features(s, a, s_next))

    def _reward_of(self, features: torch.Tensor) -> torch.Tensor:
        z = self.reward_net(features).squeeze(-1)
        return self.reward_norm.denormalize(z.unsqueeze(-1)).squeeze(-1)

    def reward_and_termination(
        self, s: torch.Tensor, a: torch.Tensor, s_next: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`reward` ``(E_R, B)`` and :meth:`termination_prob` ``(E_D, B)`` from one set of input
        features (the value expansion of Eq. 5 needs both at every imagined step)."""
        features = self._pair_features(s, a, s_next)
        return self._reward_of(features), torch.sigmoid(self.termination_net(features).squeeze(-1))

    def termination_logit(self, s: torch.Tensor, a: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        """Logit of the termination probability of every termination member, ``(E_D, B)``."""
        return self.termination_net(self._pair_features(s, a, s_next)).squeeze(-1)

    def termination_prob(self, s: torch.Tensor, a: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        """Termination probability of every termination member, ``(E_D, B)``."""
        return torch.sigmoid(self.termination_logit(s, a, s_next))

    def loss_terms(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """Eq. 2 on a batch: squared error of the normalised state change and reward, plus the
        cross-entropy of termination, summed over members and averaged over the batch with the
        importance weights ``batch["w"]`` (rows with ``batch["model"]`` false carry weight 0).

        Returns:
            the scalar loss and, as its aux, its three parts ``(3,)`` (transition, reward, termination)
            and the members' predicted normalised state changes ``(E_T, B, obs)`` (detached).
        """
        s, a, s_next = batch["s"], batch["a"], batch["s_next"]
        weight = batch["w"] * batch["model"].to(batch["w"].dtype)
        weight = weight / weight.sum().clamp_min(1e-8)
        target_delta = self.delta_norm.normalize(s_next - s)
        pred_delta = self.transition_net(torch.cat([self.state_norm.normalize(s), a], dim=-1))
        transition_err = ((pred_delta - target_delta) ** 2).mean(-1)  # (E_T, B)
        target_r = self.reward_norm.normalize(batch["r"].unsqueeze(-1)).squeeze(-1)
        features = self._pair_features(s, a, s_next)
        reward_err = (self.reward_net(features).squeeze(-1) - target_r) ** 2  # (E_R, B)
        logits = self.termination_net(features).squeeze(-1)
        termination_err = F.binary_cross_entropy_with_logits(
            logits, batch["d"].to(logits.dtype).expand_as(logits), reduction="none"
        )  # (E_D, B)
        parts = [(err.sum(0) * weight).sum() for err in (transition_err, reward_err, termination_err)]
        total = parts[0] + parts[1] + parts[2]
        return total, (torch.stack(parts).detach(), pred_delta.detach())

    def loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float], torch.Tensor]:
        """:meth:`loss_terms` with its parts named, as floats (for logging)."""
        total, (parts, pred_delta) = self.loss_terms(batch)
        return total, dict(zip(LOSS_NAMES, parts.tolist())), pred_delta

    def disagreement_from_deltas(self, pred_delta: torch.Tensor) -> torch.Tensor:
        """``sigma^2(T_xi(s, a))`` of Eq. 10 from predicted normalised changes ``(E_T, B, obs)`` -> ``(B,)``:
        the variance over members of the predicted next state, averaged over its dimensions."""
        return (pred_delta.var(0, unbiased=False) * self.delta_norm.std**2).mean(-1)

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """One optimiser step of Eq. 2 on ``batch``; the normalisers first absorb its model rows.

        ``batch`` holds ``s, a, s_next, r, d, w, model`` (see :class:`core.learning.replay.ReplayBuffer`).
        Afterwards ``batch_disagreement`` holds ``sigma^2(T_xi(s, a))`` ``(B,)`` for the batch's rows as
        the model saw them when the batch was drawn (the forward pass of the loss, reused for Eq. 10).
        """
        if self._step is None:
            parts, self.batch_disagreement = self._eager_step(None, batch)
        else:
            parts, self.batch_disagreement = self._step(adam_state(self.optimizer), batch)
        return dict(zip(LOSS_NAMES, parts.tolist()))

    def _eager_step(self, _state, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """The normalisers' update, the loss, backward and ``torch.optim.Adam``'s step; the loss's parts
        and Eq. 10's disagreement."""
        rows = batch["model"]
        if bool(rows.any()):
            self.state_norm.update(batch["s"][rows])
            self.delta_norm.update((batch["s_next"] - batch["s"])[rows])
            self.reward_norm.update(batch["r"][rows].unsqueeze(-1))
        total, (parts, pred_delta) = self.loss_terms(batch)
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        self.optimizer.step()
        return parts, self.disagreement_from_deltas(pred_delta)

    def _functional_step(self, state, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`_eager_step` as a pure function of the parameters and Adam's moments ``state``
        (``core.compiled_update.adam_state``), which it updates in place with the parameters; the
        normalisers read the model rows through a mask (static shapes)."""
        rows = batch["model"]
        self.state_norm.update(batch["s"], rows)
        self.delta_norm.update(batch["s_next"] - batch["s"], rows)
        self.reward_norm.update(batch["r"].unsqueeze(-1), rows)
        params = list(self.parameters())
        grads, (_, (parts, pred_delta)) = self._gradient(params, batch)
        adam_step_(params, state, grads, self._adam_hyper)
        return parts, self.disagreement_from_deltas(pred_delta)
