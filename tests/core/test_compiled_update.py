"""core.compiled_update: the updates compiled whole follow the eager ones; a failed compile falls back."""

from __future__ import annotations

import io
import warnings

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from core.config import COMPILE_UPDATE_MIN_STEPS, TrainConfig
from core.learning.steve import SteveLearner
from core.models.dynamics import DynamicsEnsemble
from core.models.normalizer import Normalizer
from core import ahead_of_time

OBS, ACT, BATCH = 6, 2, 32
SIZES = dict(n_transition=3, n_reward=2, n_termination=2, hidden=16, n_layers=1, transition_hidden=16, transition_layers=2)


def batches(n: int, seed: int = 0) -> list[dict[str, torch.Tensor]]:
    """Replay-like batches; a fifth of the rows are not model rows (blocked proposals)."""
    g = torch.Generator().manual_seed(seed)
    return [
        dict(
            s=torch.randn(BATCH, OBS, generator=g), a=torch.rand(BATCH, ACT, generator=g) * 2 - 1,
            s_next=torch.randn(BATCH, OBS, generator=g), r=torch.randn(BATCH, generator=g),
            d=torch.rand(BATCH, generator=g) < 0.1, w=torch.rand(BATCH, generator=g) + 0.5,
            model=torch.rand(BATCH, generator=g) < 0.8,
        )
        for _ in range(n)
    ]


def models(compile_update: bool, horizon: int) -> tuple[DynamicsEnsemble | None, SteveLearner]:
    torch.manual_seed(0)
    dynamics = DynamicsEnsemble(OBS, ACT, **SIZES, lr=1e-3, compile_update=compile_update) if horizon else None
    learner = SteveLearner(
        OBS, ACT, n_q=2 if horizon else 1, hidden=16, n_layers=1, lr=1e-3, gamma=0.95, tau=0.05, horizon=horizon,
        action_l2=0.5, compile_update=compile_update,
    )
    return dynamics, learner


def train(dynamics, learner, data) -> list[dict[str, float]]:
    stats = []
    for batch in data:
        row = dynamics.update(batch) if dynamics is not None else {}
        stats.append({**row, **learner.update(batch, batch["r"], dynamics)})
    return stats


def states(dynamics, learner) -> dict[str, torch.Tensor]:
    tensors = {f"learner.{k}": v for k, v in learner.state_dict().items()}
    for name, optimizer in (("q", learner.q_optimizer), ("actor", learner.actor_optimizer)) + (
        (("dynamics", dynamics.optimizer),) if dynamics is not None else ()
    ):
        for index, state in optimizer.state_dict()["state"].items():
            tensors.update({f"{name}_optim.{index}.{k}": v for k, v in state.items()})
    if dynamics is not None:
        tensors.update({f"dynamics.{k}": v for k, v in dynamics.state_dict().items()})
    return tensors


# Two AOTInductor programs, about a minute to build on a cold cache: with -m slow (DDPG, H = 0, another
# program of the same code, too). The fallback's test below runs by default.
@pytest.mark.slow
@pytest.mark.parametrize("horizon", [1, 0], ids=["steve", "ddpg"])
def test_the_compiled_update_follows_the_eager_one(horizon):
    """Twenty updates of the dynamics (Eq. 2) and of STEVE (Eq. 5-6; DDPG at H = 0) from the same
    initial weights: the same losses and, at the end, the same weights, normalisers and Adam moments,
    up to the order of float summation."""
    data = batches(20)
    eager, compiled = models(False, horizon), models(True, horizon)
    eager_stats, compiled_stats = train(*eager, data), train(*compiled, data)
    assert compiled[1]._step.compiled and (horizon == 0 or compiled[0]._step.compiled)  # no fallback
    for want, got in zip(eager_stats, compiled_stats):
        assert got == pytest.approx(want, rel=1e-3, abs=1e-5)
    want, got = states(*eager), states(*compiled)
    assert want.keys() == got.keys()
    for key in want:
        torch.testing.assert_close(got[key], want[key], rtol=1e-3, atol=1e-5, msg=key)
    assert eager_stats[0] != eager_stats[-1]  # it learned: the comparison is not between two idle models
    # a FLOP counter (a dispatch mode, which a compiled program would hide) sees an eager update, and
    # the update stays compiled after it
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with FlopCounterMode(display=False) as counter:
            train(*compiled, data[:1])
    assert counter.get_total_flops() > 0 and compiled[1]._step.compiled


def test_a_failed_compile_warns_once_and_the_update_is_the_eager_one(monkeypatch):
    """A machine where inductor cannot build (no C++ compiler): the update warns once and is then
    exactly the eager update."""

    def broken_build(program, path):
        raise RuntimeError("no C++ compiler")

    data = batches(4)
    eager = models(False, 1)
    monkeypatch.setattr(ahead_of_time, "_kept_or_built", broken_build)
    fallback = models(True, 1)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fallback_stats = train(*fallback, data)
    messages = [str(w.message) for w in caught if "running it eagerly" in str(w.message)]
    assert len(messages) == 2 and "dynamics update" in messages[0] and "STEVE update" in messages[1]
    assert "no C++ compiler" in messages[0]
    assert fallback_stats == train(*eager, data)


def test_a_masked_normaliser_update_equals_the_update_on_the_rows_it_keeps():
    x = torch.randn(50, 3)
    mask = torch.rand(50) < 0.6
    indexed, masked = Normalizer(3), Normalizer(3)
    for _ in range(2):
        indexed.update(x[mask] * 2 + 1)
        masked.update(x * 2 + 1, mask)
    for name in ("count", "mean", "m2", "std"):
        torch.testing.assert_close(getattr(masked, name), getattr(indexed, name), rtol=1e-5, atol=1e-6)
    before = {name: getattr(masked, name).clone() for name in ("count", "mean", "m2", "std")}
    masked.update(x, torch.zeros(50, dtype=torch.bool))  # no row: nothing changes
    fresh = Normalizer(3)
    fresh.update(x, torch.zeros(50, dtype=torch.bool))  # not even the first time (std stays 1)
    assert all(torch.equal(getattr(masked, name), before[name]) for name in before)
    assert torch.equal(fresh.std, torch.ones(3)) and fresh.count == 0


@pytest.mark.parametrize("key", ["compile_update", "compile_plan"])
def test_auto_compiles_the_updates_and_plans_of_long_runs_only(tmp_path, key):
    def config(steps: int, **overrides) -> TrainConfig:
        return TrainConfig(env_id="mbhi/PuckWorld-H-v0", algo="steve", steps=steps, out_dir=tmp_path, overrides=overrides)

    assert getattr(config(COMPILE_UPDATE_MIN_STEPS).hyperparams(), key) == "auto"  # what config.json keeps
    assert getattr(config(COMPILE_UPDATE_MIN_STEPS).agent_hyperparams(), key) is True
    assert getattr(config(COMPILE_UPDATE_MIN_STEPS - 1).agent_hyperparams(), key) is False
    assert getattr(config(500, **{key: True}).agent_hyperparams(), key) is True
    assert getattr(config(10**6, **{key: False}).agent_hyperparams(), key) is False
    with pytest.raises(ValueError, match=key):
        config(500, **{key: "sometimes"}).hyperparams()


def test_learners_of_the_same_sizes_share_their_kept_programs(monkeypatch):
    """The program a run builds is under a key of what it computes, so the next learner of the same
    sizes (the next run, another process) loads it: the key holds no trace of the process, such as the
    counter in the names of make_fx's generated code. Traced only, not built."""
    paths = []

    def record(program, path):
        paths.append(path.name)
        raise RuntimeError("traced, not built")

    monkeypatch.setattr(ahead_of_time, "_kept_or_built", record)
    for _ in range(2):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # each update warns that it runs eagerly
            train(*models(True, 1), batches(1))
    assert len(paths) == 4 and len(set(paths[:2])) == 2  # the dynamics update, the STEVE update
    assert paths[2:] == paths[:2]


@pytest.mark.slow
def test_a_compiled_learner_resumed_from_a_checkpoint_continues_as_the_first():
    """A checkpoint's weights and Adam state loaded into a new compiled learner (a resumed run): its
    programs (loaded from the kept ones) read the loaded tensors, so its next updates are the first
    learner's next updates."""
    data = batches(6)
    first = models(True, 1)
    train(*first, data[:3])
    checkpoint = io.BytesIO()  # through a file's bytes, as a run's checkpoint: no tensor shared with the first
    torch.save({"dynamics": first[0].state_dict(), "dynamics_optim": first[0].optimizer.state_dict(),
                "learner": first[1].state_dict(), "learner_optim": first[1].optimizer_state()}, checkpoint)
    checkpoint.seek(0)
    saved = torch.load(checkpoint)
    resumed = models(True, 1)
    resumed[0].load_state_dict(saved["dynamics"])
    resumed[0].optimizer.load_state_dict(saved["dynamics_optim"])
    resumed[1].load_state_dict(saved["learner"])
    resumed[1].load_optimizer_state(saved["learner_optim"])
    assert train(*resumed, data[3:]) == train(*first, data[3:])
    assert resumed[1]._step.compiled and resumed[0]._step.compiled
    want, got = states(*first), states(*resumed)
    assert all(torch.equal(want[key], got[key]) for key in want)
