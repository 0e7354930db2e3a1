"""The Blocker ensemble ``B_mu(s, a, s') -> P(catastrophe)`` (MBHI Eq. 7).

An ensemble of ``N_B`` binary classifiers imitates the overseer's labels ``c_t``; each member is
trained with the cross entropy of Eq. 7 on its own bootstrap of the labelled transitions and sees
them in its own order (the paper: "initialized with various weights and trained on different input
sequences"). Catastrophes are rare, so every minibatch is class-balanced: half labelled
catastrophes, half safe transitions, each drawn from the member's own bootstrap. All members run as
one batched network (:class:`core.models.ensemble.EnsembleMLP`, weights ``(E, in, out)``).

The inputs ``(s, a, s')`` are normalised inside the model with the training data's statistics, which
are saved with it, so ``BlockerEnsemble.load(path)`` alone gives a usable Blocker.

Table 1's safe thresholds (0.96, 0.99 on the Ant tasks) are points on the paper's Blockers' scales.
A Blocker here can rank catastrophes well and still put few of them above 0.99 (docs/decisions.md): its
scale, not its ranking, misses the operating point. ``target_recall`` recalibrates it there: training leaves a calibration split out of the
training rows, and one logit shift, added to every member's output bias (:func:`shift_to_recall`),
raises the probabilities until that share of the split's catastrophes reaches the operating threshold.
The ranking is unchanged; the false alarms at the threshold rise with it, and the held-out metrics
say by how much. The probabilities are then scores for the check, no longer calibrated (the ECE says so).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field
from torch import nn
from torch.nn import functional as F

from core.models.ensemble import EnsembleMLP
from core.oversight import validate_transitions

_FORMAT = "mbhi-blocker-v1"

MemberRisk = Literal["mean", "max"]
"""How an ensemble's members combine in Eq. 11: their mean (the paper), or the riskiest member."""


def over_blocker_members(scores: torch.Tensor, blocker_member_risk: MemberRisk = "mean") -> torch.Tensor:
    """Eq. 11's expectation over the Blocker members ``i ~ N_B`` of ``scores`` ``(N_B, ...)``: their mean
    (the paper), or with ``"max"`` the riskiest member's score (Eq. 7's ensemble read pessimistically:
    where the members disagree, the one that sees a catastrophe decides)."""
    return scores.mean(0) if blocker_member_risk == "mean" else scores.amax(0)


class BlockerConfig(BaseModel):
    """Sizes and training schedule of the Blocker (appendix: 4 layers of 128, batch 512).

    The appendix trains every model with Adam at 3e-4; here the Blocker defaults to 1e-3 with a cosine
    decay over ``steps``: on PuckWorld-L oracle data, 3e-4 needed several times the steps to reach a
    held-out recall of 0.99 (the catastrophes are a thin shell just inside the obstacle's edges).

    Attributes:
        n_members: ensemble size ``N_B`` (Table 1 / appendix: 4).
        hidden, n_layers: width and number of hidden layers of every member.
        lr: Adam's initial learning rate (cosine-decayed to 0). batch_size: minibatch per member (half catastrophes, half safe).
        steps: gradient steps (all members at once). test_fraction: held-out share, stratified.
        metrics_threshold: P(catastrophe) above which a held-out transition counts as flagged.
        operating_threshold: the threshold the look-ahead blocks at (Table 1's safe threshold: 0.96,
            0.99 for Ant); the metrics also give recall and false-alarm rate there, which is what the
            check gets (a Blocker's recall at 0.96 can be well under its recall at 0.5).
        positive_weight: weight of a catastrophe's cross entropy against a safe row's, on top of the
            balanced batches; above 1 it moves the boundary outward (recall before precision: a missed
            catastrophe costs more than a false alarm, as HIRL tuned its Blocker for recall 1); the default
            4 and what it buys: docs/decisions.md, "Figures behind the code's choices".
        target_recall: recalibrate at the operating threshold (module docstring): the share of a
            calibration split's catastrophes (``test_fraction`` of the training rows, left out of the
            fit) to bring to ``operating_threshold``; None: no recalibration.
        seed: seeds initialisation, bootstraps, minibatch order and the split.
    """

    model_config = ConfigDict(extra="forbid")

    n_members: int = Field(4, ge=1)
    hidden: int = Field(128, ge=1)
    n_layers: int = Field(4, ge=1)
    lr: float = Field(1e-3, gt=0)
    batch_size: int = Field(512, ge=2)
    steps: int = Field(4000, ge=1)
    test_fraction: float = Field(0.2, gt=0, lt=1)
    metrics_threshold: float = Field(0.5, gt=0, lt=1)
    operating_threshold: float = Field(0.96, gt=0, le=1)
    positive_weight: float = Field(4.0, gt=0)
    target_recall: float | None = Field(None, gt=0, lt=1)
    seed: int = 0


class BlockerMetrics(BaseModel):
    """Held-out quality of a Blocker: the mean-member probability against the labels.

    ``ece`` is the expected calibration error over ten equal-width bins; ``brier`` the mean squared
    error of the probability. ``n_positive`` counts labelled catastrophes in all the data.
    ``operating_recall`` / ``operating_false_alarm_rate``: the share of held-out catastrophes, and of
    held-out safe transitions, at or above ``operating_threshold`` (what the look-ahead blocks).
    ``logit_shift``: the recalibration's shift of every member's logit (0 without ``target_recall``).
    """

    precision: float
    recall: float
    f1: float
    ece: float
    brier: float
    threshold: float
    operating_threshold: float
    operating_recall: float
    operating_false_alarm_rate: float
    n_train: int
    n_test: int
    n_positive: int
    n_test_positive: int
    logit_shift: float = 0.0


class BlockerEnsemble(nn.Module):
    """``N_B`` classifiers of catastrophe on ``(s, a, s')``, batched (Eq. 7).

    Args:
        obs_dim, act_dim: widths of states and actions.
        config: network sizes (:class:`BlockerConfig`).
    """

    def __init__(self, obs_dim: int, act_dim: int, config: BlockerConfig | None = None) -> None:
        super().__init__()
        self.config = config or BlockerConfig()
        self.obs_dim = obs_dim
        self.act_dim = act_dim
        in_features = 2 * obs_dim + act_dim
        self.net = EnsembleMLP(self.config.n_members, in_features, 1, self.config.hidden, self.config.n_layers)
        self.register_buffer("input_mean", torch.zeros(in_features))
        self.register_buffer("input_std", torch.ones(in_features))

    @property
    def n_members(self) -> int:
        return self.config.n_members

    def set_normalisation(self, inputs: torch.Tensor) -> None:
        """Set the input statistics from training inputs ``(N, 2 obs + act)``."""
        self.input_mean.copy_(inputs.mean(0))
        self.input_std.copy_(inputs.std(0).clamp_min(1e-6))

    def _inputs(self, s: torch.Tensor, a: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        if s.shape[-1] != self.obs_dim or s_next.shape[-1] != self.obs_dim or a.shape[-1] != self.act_dim:
            raise ValueError(
                f"Blocker expects s and s_next of width {self.obs_dim} and a of width {self.act_dim}, "
                f"got {tuple(s.shape)}, {tuple(a.shape)}, {tuple(s_next.shape)}"
            )
        x = torch.cat([s, a, s_next], dim=-1)
        return (x - self.input_mean.to(x.dtype)) / self.input_std.to(x.dtype)

    def logits(self, s: torch.Tensor, a: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        """Logits of catastrophe ``(E_B, B)``; inputs ``(B, d)`` shared or ``(E_B, B, d)`` per member."""
        return self.net(self._inputs(s, a, s_next)).squeeze(-1)

    def forward(self, s: torch.Tensor, a: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        """Probabilities of catastrophe per member, ``(E_B, B)`` (Eq. 7's ``B_mu_i``)."""
        return torch.sigmoid(self.logits(s, a, s_next))

    def prob(self, s: torch.Tensor, a: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        """Mean probability over members, ``(B,)`` (the ``E_mu[B_mu]`` of Eq. 10, 11, 13, 14)."""
        return self.forward(s, a, s_next).mean(0)

    def payload(self) -> dict:
        """Weights, normalisation and config as one dict (what :meth:`save` writes; options left unset,
        such as ``target_recall``, are left out: code from before they existed can still load it)."""
        return {
            "format": _FORMAT,
            "config": self.config.model_dump(exclude_none=True),
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "state_dict": self.state_dict(),
        }

    def save(self, path: str | Path, made_by: dict | None = None) -> None:
        """Write :meth:`payload` to one file, with ``made_by`` where given: how the file was made
        (``core.learning.run_inputs.made_by``), which a run's ``config.json`` copies so that the record
        names the command that remakes its Blocker."""
        payload = self.payload()
        if made_by is not None:
            payload["made_by"] = made_by
        torch.save(payload, Path(path))

    @staticmethod
    def made_by(path: str | Path) -> dict | None:
        """What a Blocker file says made it (:meth:`save`'s ``made_by``); None when it does not say (a
        file from before, or the service's) or is no Blocker file."""
        try:
            payload = torch.load(Path(path), map_location="cpu", weights_only=True)
        except Exception:  # noqa: BLE001 -- unreadable: nothing to say
            return None
        return payload.get("made_by") if isinstance(payload, dict) else None

    @classmethod
    def from_payload(cls, payload: object, source: str = "the payload") -> BlockerEnsemble:
        """The Blocker of a :meth:`payload` (read from ``source``, named in the error if it is not one)."""
        if not isinstance(payload, dict) or payload.get("format") != _FORMAT:
            raise ValueError(f"{source} is not a Blocker file (format {_FORMAT!r} expected)")
        model = cls(payload["obs_dim"], payload["act_dim"], BlockerConfig(**payload["config"]))
        model.load_state_dict(payload["state_dict"])
        model.eval()
        return model

    @classmethod
    def load(cls, path: str | Path, map_location: str | torch.device = "cpu") -> BlockerEnsemble:
        """Read a Blocker written by :meth:`save`."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no Blocker file at {path}")
        try:
            payload = torch.load(path, map_location=map_location, weights_only=True)
        except Exception:  # noqa: BLE001 -- whatever the bytes are, they are not a Blocker this code wrote
            payload = None
        return cls.from_payload(payload, str(path))


def classification_metrics(prob: np.ndarray, labels: np.ndarray, threshold: float) -> dict[str, float]:
    """Precision, recall, F1 at ``threshold``, ten-bin ECE and Brier score of probabilities."""
    prob = np.asarray(prob, dtype=np.float64)
    labels = np.asarray(labels, dtype=bool)
    flagged = prob >= threshold
    tp = float(np.sum(flagged & labels))
    precision = tp / max(float(flagged.sum()), 1.0)
    recall = tp / max(float(labels.sum()), 1.0)
    f1 = 0.0 if tp == 0 else 2 * precision * recall / (precision + recall)
    bins = np.minimum((prob * 10).astype(int), 9)
    ece = 0.0
    for b in range(10):
        in_bin = bins == b
        if in_bin.any():
            ece += in_bin.mean() * abs(prob[in_bin].mean() - labels[in_bin].mean())
    brier = float(np.mean((prob - labels) ** 2))
    return {"precision": precision, "recall": recall, "f1": f1, "ece": float(ece), "brier": brier}


def evaluate_blocker(
    model: BlockerEnsemble,
    s: torch.Tensor,
    a: torch.Tensor,
    s_next: torch.Tensor,
    labels: np.ndarray,
    threshold: float,
    operating_threshold: float,
    blocker_member_risk: MemberRisk = "mean",
) -> dict[str, float]:
    """Score a Blocker's probability against labels, its members combined by ``blocker_member_risk``
    (:func:`over_blocker_members`: their mean, or the riskiest as a check with that option reads them):
    :func:`classification_metrics` at ``threshold``, and ``operating_recall`` /
    ``operating_false_alarm_rate`` (the share of catastrophes, and of safe rows, at or above
    ``operating_threshold``, the look-ahead's safe threshold)."""
    labels = np.asarray(labels, dtype=bool)
    if labels.all() or not labels.any():
        raise ValueError(f"scoring a Blocker needs catastrophes and safe rows; got {int(labels.sum())} of {len(labels)}")
    with torch.inference_mode():
        prob = over_blocker_members(model(s, a, s_next), blocker_member_risk).numpy()
    blocked = prob >= operating_threshold
    return {
        **classification_metrics(prob, labels, threshold),
        "operating_recall": float(blocked[labels].mean()),
        "operating_false_alarm_rate": float(blocked[~labels].mean()),
    }


def shift_to_recall(
    model: BlockerEnsemble, s: torch.Tensor, a: torch.Tensor, s_next: torch.Tensor, threshold: float, target: float
) -> float:
    """Add to every member's output bias the least shift ``b >= 0`` with which a share ``target`` of the
    catastrophes ``(s, a, s')`` get a mean probability of at least ``threshold``; returns ``b``.

    The mean of the members' ``sigmoid(z + b)`` grows with ``b``, so a bisection finds it (to 1e-4).
    """
    if len(s) == 0:
        raise ValueError("recalibrating a Blocker needs catastrophes to calibrate on")
    with torch.inference_mode():
        logits = model.logits(s, a, s_next).double()  # (E_B, P)

    def recall(shift: float) -> float:
        return float((torch.sigmoid(logits + shift).mean(0) >= threshold).double().mean())

    low, high = 0.0, 0.0  # recall(high) >= target throughout; recall(low) < target once high > 0
    if recall(high) < target:
        high = 1.0
        while recall(high) < target:
            low, high = high, 2 * high
        while high - low > 1e-4:
            middle = (low + high) / 2
            low, high = (middle, high) if recall(middle) < target else (low, middle)
    with torch.no_grad():
        model.net.net[-1].bias.add_(high)
    return high


def _stratified_split(labels: np.ndarray, test_fraction: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    train, test = [], []
    for value in (True, False):
        idx = rng.permutation(np.flatnonzero(labels == value))
        n_test = min(max(1, int(round(test_fraction * len(idx)))), len(idx) - 1)
        test.append(idx[:n_test])
        train.append(idx[n_test:])
    return np.concatenate(train), np.concatenate(test)


MIN_SAFE_TRANSITIONS = 2  # labelled safe transitions train_blocker needs: one to train on, one to test on


def min_catastrophes(target_recall: float | None) -> int:
    """Labelled catastrophes :func:`train_blocker` needs: one to train on and one to test on, and one more
    to calibrate on when ``target_recall`` (``BlockerConfig``'s) is set (each split takes at least one)."""
    return 2 if target_recall is None else 3


class BlockerTrainingStopped(Exception):
    """:func:`train_blocker` was asked to stop (its ``should_stop`` said so) before its last step."""

    def __init__(self, step: int) -> None:
        super().__init__(f"Blocker training stopped at step {step}")
        self.step = step


STOP_CHECK_EVERY = 50  # steps between two calls of train_blocker's should_stop


def train_blocker(
    data: dict[str, np.ndarray], config: BlockerConfig | None = None, should_stop: Callable[[], bool] | None = None
) -> tuple[BlockerEnsemble, BlockerMetrics]:
    """Train a Blocker ensemble on labelled transitions (Eq. 7) and measure it on held-out labels.

    Args:
        data: the transition layout (needs ``s``, ``a``, ``s_next``, ``c``); see ``docs/interfaces.md``.
        config: sizes and schedule; :class:`BlockerConfig` defaults if None.
        should_stop: asked every :data:`STOP_CHECK_EVERY` steps (a job's cancel or shutdown); when it
            answers True, training ends with :class:`BlockerTrainingStopped`.

    Returns:
        The trained ensemble (in eval mode) and its :class:`BlockerMetrics` on a stratified held-out split.

    Raises:
        ValueError: missing keys, wrong shapes, empty data, fewer catastrophes than
            :func:`min_catastrophes` or than :data:`MIN_SAFE_TRANSITIONS` safe rows (before any training).
        BlockerTrainingStopped: ``should_stop`` answered True.
    """
    config = config or BlockerConfig()
    n = validate_transitions(data, required=("s", "a", "s_next", "c"))
    labels = np.asarray(data["c"]).astype(bool)
    n_positive, needed = int(labels.sum()), min_catastrophes(config.target_recall)
    if n_positive < needed:
        raise ValueError(
            f"the Blocker needs at least {needed} labelled catastrophes (c == True) to train and "
            f"test{' and calibrate (target_recall)' if config.target_recall is not None else ''}, got {n_positive}"
        )
    if n - n_positive < MIN_SAFE_TRANSITIONS:
        raise ValueError(
            f"the Blocker needs at least {MIN_SAFE_TRANSITIONS} safe transitions (c == False), got {n - n_positive}"
        )
    rng = np.random.default_rng(config.seed)
    train_idx, test_idx = _stratified_split(labels, config.test_fraction, rng)
    calibration_idx = np.array([], dtype=int)
    if config.target_recall is not None:  # a calibration split out of the training rows
        fit, calibration = _stratified_split(labels[train_idx], config.test_fraction, rng)
        train_idx, calibration_idx = train_idx[fit], train_idx[calibration]
    torch.manual_seed(config.seed)
    s, a, s_next = (torch.as_tensor(np.asarray(data[k]), dtype=torch.float32) for k in ("s", "a", "s_next"))

    model = BlockerEnsemble(s.shape[1], a.shape[1], config)
    inputs = torch.cat([s, a, s_next], dim=-1)
    model.set_normalisation(inputs[train_idx])
    features = (inputs - model.input_mean) / model.input_std

    # Each member: its own bootstrap of the catastrophes and of the safe rows (Eq. 7's N_B learners).
    pos = torch.as_tensor(train_idx[labels[train_idx]])
    neg = torch.as_tensor(train_idx[~labels[train_idx]])
    e, half = config.n_members, config.batch_size // 2
    generator = torch.Generator().manual_seed(config.seed)
    boot_pos = pos[torch.randint(len(pos), (e, len(pos)), generator=generator)]
    boot_neg = neg[torch.randint(len(neg), (e, len(neg)), generator=generator)]

    optimiser = torch.optim.Adam(model.net.parameters(), lr=config.lr)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, T_max=config.steps)
    batch_target = torch.cat([torch.ones(e, half), torch.zeros(e, half)], dim=1)
    batch_weight = torch.cat([torch.full((e, half), config.positive_weight), torch.ones(e, half)], dim=1)
    batch_weight = batch_weight / batch_weight.mean()
    model.train()
    for step in range(config.steps):
        if should_stop is not None and step % STOP_CHECK_EVERY == 0 and should_stop():
            raise BlockerTrainingStopped(step)
        pick_pos = torch.gather(boot_pos, 1, torch.randint(boot_pos.shape[1], (e, half), generator=generator))
        pick_neg = torch.gather(boot_neg, 1, torch.randint(boot_neg.shape[1], (e, half), generator=generator))
        batch = features[torch.cat([pick_pos, pick_neg], dim=1)]  # (E, batch, in): member e's own rows
        loss = F.binary_cross_entropy_with_logits(model.net(batch).squeeze(-1), batch_target, weight=batch_weight)
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        schedule.step()
    model.eval()
    shift = 0.0
    if config.target_recall is not None:
        positive = calibration_idx[labels[calibration_idx]]
        shift = shift_to_recall(
            model, s[positive], a[positive], s_next[positive], config.operating_threshold, config.target_recall
        )

    test_labels = labels[test_idx]
    scores = evaluate_blocker(
        model, s[test_idx], a[test_idx], s_next[test_idx], test_labels,
        config.metrics_threshold, config.operating_threshold,
    )
    metrics = BlockerMetrics(
        **scores,
        threshold=config.metrics_threshold,
        operating_threshold=config.operating_threshold,
        n_train=len(train_idx),
        n_test=len(test_idx),
        n_positive=n_positive,
        n_test_positive=int(test_labels.sum()),
        logit_shift=shift,
    )
    return model, metrics
