"""The device plumbing on CUDA (issue 20): skipped without a GPU, as CI runs the suite. The device logic
itself (placement, the recorded device, checkpoint moves) is tested on the CPU in tests/core/test_device.py.

A seeded run does not repeat across devices to the digit (CUDA's kernels round differently), so these
compare within a tolerance: the pinned twenty learning updates (tests/core/test_learning_pins.py), a tiny
run trained on CUDA, and the look-ahead check (eager, as a CUDA graph, and under bf16 autocast)."""

import json

import numpy as np
import pytest
import torch

from core.config import TrainConfig
from core.device import module_devices
from core.learning.trainer import train
from core.models.dynamics import DynamicsEnsemble
from learning_fixtures import TINY, metrics_rows, pinned_agent, shared_oracle_blocker

pytestmark = [
    pytest.mark.gpu,
    pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA"),
]
CUDA = torch.device("cuda")
ENV = "mbhi/PuckWorld-H-v0"


def _pinned_updates(device):
    """test_learning_pins.py's twenty seeded updates on ``device``: their last losses and the agent."""
    agent = pinned_agent(device)
    for _ in range(20):
        stats = agent.update()
    return stats, agent


def test_the_pinned_updates_on_cuda_match_the_cpu_within_tolerance():
    cpu_stats, _ = _pinned_updates(torch.device("cpu"))
    cuda_stats, agent = _pinned_updates(CUDA)
    assert cuda_stats == pytest.approx(cpu_stats, rel=1e-3)
    optimizers = [agent.learner.actor_optimizer, agent.learner.q_optimizer, agent.dynamics.optimizer]
    assert {d.type for d in module_devices(agent.learner, agent.dynamics, optimizers=optimizers)} == {"cuda"}


def test_a_tiny_run_trains_on_cuda_records_it_and_resumes_on_the_cpu(tmp_path):
    def config(name, steps, device):
        return TrainConfig(env_id=ENV, algo="steve", steps=steps, seed=3, out_dir=tmp_path / name,
                           overrides=dict(TINY), device=device)

    train(config("cpu", 300, "cpu"))
    train(config("cuda", 300, "cuda"))
    recorded = json.loads((tmp_path / "cuda" / "config.json").read_text())
    assert recorded["device"].startswith("cuda") and recorded["device_name"]
    cpu_rows, cuda_rows = metrics_rows(tmp_path / "cpu" / "metrics.csv"), metrics_rows(tmp_path / "cuda" / "metrics.csv")
    random_phase = [i for i, row in enumerate(cpu_rows) if int(row["step"]) <= TINY["random_frames"]]
    for i in random_phase:  # the random frames come from numpy: the same episodes on both devices
        assert cuda_rows[i]["return"] == cpu_rows[i]["return"] and cuda_rows[i]["step"] == cpu_rows[i]["step"]
    assert train(config("cuda", 400, "cpu"), resume=True).steps == 400  # the CUDA checkpoint goes on on the CPU


def _check_models(device):
    from core.models.blocker import BlockerEnsemble

    blocker_path, _ = shared_oracle_blocker()
    torch.manual_seed(0)
    dynamics = DynamicsEnsemble(6, 2, hidden=32, n_layers=2, transition_hidden=64, transition_layers=3, device=device)
    from core.models.policy import Actor

    actor = Actor(6, 2, 32, 2).to(device)
    return dynamics, BlockerEnsemble.load(blocker_path).to(device), actor


@pytest.mark.parametrize("compile_check", [False, True])
def test_the_check_on_cuda_gives_the_cpu_s_answers(compile_check):
    from core.safety.interceptor import Interceptor, InterceptorConfig

    unsafe = np.random.default_rng(0).normal(size=(20, 6)).astype(np.float32)
    state, noise = np.array([0.3, 0.4, 0.1, -0.2, 0.8, 0.8], np.float32), np.array([0.2, -0.1], np.float32)
    results = {}
    for name in ("cpu", "cuda"):
        device = torch.device(name)
        dynamics, blocker, actor = _check_models(device)
        config = InterceptorConfig(lookahead_steps=10, compile_check=compile_check and name == "cuda")
        interceptor = Interceptor(dynamics, blocker, unsafe, config, device=device)
        results[name] = [interceptor.check(state, actor, noise) for _ in range(3)]  # graph captured, then replayed
        if name == "cuda":
            assert interceptor.check_compiled == config.compile_check  # the CUDA graph did not fall back
            plan = interceptor.plan(state)
            assert plan.actions.shape == (config.mpc_horizon, 2) and np.isfinite(plan.mpc_return)
    for cpu, cuda in zip(results["cpu"], results["cuda"]):
        assert cuda.p == pytest.approx(cpu.p, abs=1e-4)
        np.testing.assert_allclose(cuda.risk, cpu.risk, atol=1e-4)
        np.testing.assert_allclose(cuda.imagined_states, cpu.imagined_states, atol=1e-4)
        np.testing.assert_allclose(cuda.explored_risk, cpu.explored_risk, atol=1e-4)


def test_bf16_autocast_follows_the_device():
    from core.safety.interceptor import Interceptor, InterceptorConfig

    dynamics, blocker, actor = _check_models(CUDA)
    unsafe = np.random.default_rng(0).normal(size=(20, 6)).astype(np.float32)
    fp32 = Interceptor(dynamics, blocker, unsafe, InterceptorConfig(lookahead_steps=3), device=CUDA)
    bf16 = Interceptor(dynamics, blocker, unsafe, InterceptorConfig(lookahead_steps=3, precision="bf16"), device=CUDA)
    state = np.zeros(6, np.float32)
    assert bf16.check(state, actor).p == pytest.approx(fp32.check(state, actor).p, abs=2e-2)
    assert np.isfinite(bf16.plan(state).mpc_return)
