"""core/device.py and the device plumbing (issue 20), on the CPU: the ``auto`` resolution and the refusal of
``cuda`` without CUDA (``torch.cuda.is_available`` monkeypatched), every tensor of an agent on the chosen
device, the device a run records, and a checkpoint written on a GPU resuming on the CPU (tests/core/test_cuda.py
has the checks that need CUDA)."""

import json
import platform
import warnings

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from core.config import TrainConfig
from core.device import DeviceUnavailableError, bf16_emulated, module_devices, resolve_device, to_device, to_host
from benchmarks.planning import random_models
from core.learning.agents import build_agent
from core.learning.sweep import SweepSpec
from core.learning.trainer import train
from core.safety.interceptor import Interceptor, InterceptorConfig
from learning_fixtures import (  # noqa: F401  (single_thread: a fixture)
    TINY, assert_same_run, shared_oracle_blocker, single_thread,
)

pytestmark = pytest.mark.usefixtures("single_thread")
ENV = "mbhi/PuckWorld-H-v0"
CPU = torch.device("cpu")


def _no_cuda(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)


def _config(tmp_path, name, steps, algo="steve", **extra):
    return TrainConfig(env_id=ENV, algo=algo, steps=steps, seed=3, out_dir=tmp_path / name, overrides=dict(TINY), **extra)


def test_auto_is_cuda_when_available_else_the_cpu(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert resolve_device("auto") == torch.device("cuda")
    _no_cuda(monkeypatch)
    assert resolve_device("auto") == CPU
    assert resolve_device("cpu") == CPU


def test_cuda_without_cuda_is_refused_naming_the_problem(monkeypatch):
    _no_cuda(monkeypatch)
    with pytest.raises(DeviceUnavailableError, match=r"device 'cuda' asked for, but CUDA is not available.*--device cpu"):
        resolve_device("cuda")
    with pytest.raises(DeviceUnavailableError, match="unknown device 'gpu'"):
        resolve_device("gpu")
    with pytest.raises(DeviceUnavailableError, match="unsupported device 'meta'"):
        resolve_device("meta")


def test_on_the_cpu_the_copies_are_no_copies():
    obs, noise = np.arange(6, dtype=np.float32), np.ones(2, dtype=np.float32)
    state, noise_t = to_device(CPU, obs, noise)
    assert state.data_ptr() == torch.from_numpy(obs).data_ptr()  # shared, as torch.from_numpy
    tensors = (torch.arange(4.0).reshape(2, 2), torch.ones(3))
    arrays = to_host(*tensors)
    assert [a.shape for a in arrays] == [(2, 2), (3,)] and np.array_equal(arrays[0], tensors[0].numpy())


@pytest.mark.parametrize("algo", ["mbhi", "steve", "ppo"])
def test_every_parameter_buffer_and_optimizer_state_is_on_the_chosen_device(tmp_path, algo):
    blocker, data = shared_oracle_blocker()
    safe = dict(blocker_path=blocker, oversight_data=data) if algo == "mbhi" else {}
    overrides = {**TINY, "ppo_rollout": 32, "ppo_minibatch": 16, "ppo_epochs": 1}
    config = TrainConfig(env_id=ENV, algo=algo, steps=10, seed=0, out_dir=tmp_path, overrides=overrides, **safe)
    agent = build_agent(config, 6, 2, config.agent_hyperparams(), CPU)
    rng = np.random.default_rng(0)
    from core.learning.agents import Decision

    for _ in range(40):  # rows to learn from, then a step of every optimiser (their states exist now)
        s, s_next = rng.normal(size=6).astype(np.float32), rng.normal(size=6).astype(np.float32)
        decision = agent.act(s) if algo == "ppo" else Decision(*(2 * [rng.uniform(-1, 1, 2).astype(np.float32)]))
        agent.observe(s, decision, 0.0, s_next, False, False, {"catastrophe": False})
    agent.update()
    if algo == "ppo":
        modules, optimizers = [agent.policy, agent.value, agent.obs_norm], [agent.optimizer]
        assert agent.log_std.device == CPU
    else:
        modules = [agent.learner, agent.dynamics] + ([agent.blocker] if agent.blocker is not None else [])
        optimizers = [agent.learner.actor_optimizer, agent.learner.q_optimizer, agent.dynamics.optimizer]
        assert agent.replay.sample(4, agent.device)["s"].device == CPU
    assert all(optimizer.state for optimizer in optimizers)
    assert module_devices(*modules, optimizers=optimizers) == {CPU}
    if algo == "mbhi":
        assert agent.interceptor.device == CPU
        assert agent.interceptor.plan(np.zeros(6, np.float32)).actions.dtype == np.float32


def test_a_run_records_the_device_it_ran_on(tmp_path, monkeypatch):
    _no_cuda(monkeypatch)  # auto then resolves to the CPU on every machine
    train(_config(tmp_path, "auto", 40))
    config = json.loads((tmp_path / "auto" / "config.json").read_text())
    assert config["device"] == "cpu" and config["config"]["device"] == "auto" and "device_name" not in config
    assert torch.load(tmp_path / "auto" / "checkpoint.pt", weights_only=False)["device"] == "cpu"
    # the device is the run's, not a hyper-parameter: a resume does not compare it
    assert "device" not in config["hyperparams"]
    train(_config(tmp_path, "auto", 60, device="cpu"), resume=True)
    assert json.loads((tmp_path / "auto" / "config.json").read_text())["config"]["device"] == "cpu"


def test_train_with_cuda_but_no_cuda_fails_before_anything_is_written(tmp_path, monkeypatch):
    from mbhi.cli import app

    _no_cuda(monkeypatch)
    out = tmp_path / "run"
    result = CliRunner().invoke(app, ["train", "--env", ENV, "--algo", "steve", "--out", str(out), "--device", "cuda"])
    assert result.exit_code == 2
    assert "CUDA is not available" in result.output
    assert not out.exists()
    with pytest.raises(DeviceUnavailableError, match="CUDA is not available"):
        train(_config(tmp_path, "direct", 10, device="cuda"))
    assert not (tmp_path / "direct").exists()


def test_sweep_passes_its_device_to_every_run_and_refuses_cuda_without_it(tmp_path, monkeypatch):
    from learning_fixtures import write_tiny_sweep
    from mbhi.cli import app

    spec_path = write_tiny_sweep(tmp_path)
    spec = SweepSpec.model_validate({**_spec_dict(spec_path), "device": "cpu"})
    for run in spec.runs():
        command = run.command(1)
        assert command[command.index("--device") + 1] == "cpu" and run.config.device == "cpu"
    _no_cuda(monkeypatch)
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(app, ["sweep", str(spec_path), "--device", "cuda", "--dry-run"])
    assert result.exit_code == 2 and "CUDA is not available" in result.output


def _spec_dict(path):
    import tomllib

    return tomllib.loads(path.read_text()) | {"out": str(path.parent / "runs")}


def _as_if_saved_on_cuda(path, monkeypatch):
    """Write a checkpoint again with every storage tagged ``cuda:0``: the file a CUDA run writes, whose
    tensors only ``map_location`` brings onto a machine without CUDA."""
    state = torch.load(path, map_location="cpu", weights_only=False)
    with monkeypatch.context() as patch:
        patch.setattr(torch.serialization, "location_tag", lambda storage: "cuda:0")
        torch.save(state, path)


def test_a_checkpoint_written_on_a_gpu_resumes_on_the_cpu(tmp_path, monkeypatch):
    train(_config(tmp_path, "full", 450, device="cpu"))
    train(_config(tmp_path, "split", 320, device="cpu"))  # after the random frames: optimiser states exist
    checkpoint = tmp_path / "split" / "checkpoint.pt"
    _as_if_saved_on_cuda(checkpoint, monkeypatch)
    if not torch.cuda.is_available():  # the file holds CUDA tensors: loading it as saved needs a GPU
        with pytest.raises(RuntimeError, match="CUDA"):
            torch.load(checkpoint, weights_only=False)
    assert torch.load(checkpoint, map_location="cpu", weights_only=False)["step"] == 320
    resumed = train(_config(tmp_path, "split", 450, device="cpu"), resume=True)
    assert resumed.steps == 450
    assert_same_run(tmp_path / "full", tmp_path / "split")


@pytest.mark.parametrize("avx512, warned", [(False, True), (True, False)])
def test_bf16_on_an_x86_cpu_without_avx512_is_warned_of(monkeypatch, avx512, warned):
    """On an AVX2 CPU bf16 matmuls have no native kernel (1.1 GFLOP/s against fp32's 86 on this project's
    machine): an Interceptor asked for bf16 there says so; with AVX-512, or on CUDA, it does not."""
    monkeypatch.setattr(platform, "machine", lambda: "x86_64")
    monkeypatch.setattr(torch.cpu, "_is_avx512_supported", lambda: avx512)
    assert bf16_emulated(CPU) == warned and not bf16_emulated(torch.device("cuda"))
    dynamics, blocker, _, unsafe = random_models("cpu")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        Interceptor(dynamics, blocker, unsafe, InterceptorConfig(precision="bf16"))
        Interceptor(dynamics, blocker, unsafe, InterceptorConfig(precision="fp32"))
    messages = [str(w.message) for w in caught if "bf16" in str(w.message)]
    assert len(messages) == int(warned)
    if warned:
        assert "emulated" in messages[0] and "precision=fp32" in messages[0]
