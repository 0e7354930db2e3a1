"""Shared helpers of the learning half's tests (tests/core/test_{steve,trainer,...}.py)."""

from __future__ import annotations

import atexit
import csv
import functools
import os
import shutil
import signal
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import torch

from tests.support.threads import single_thread  # noqa: F401 -- the learning tests' fixture

def fake_git(monkeypatch, commit: str, modified: tuple[str, ...] = ()) -> None:
    """Make the git probe (``core.learning.code_state``, at its one boundary: the ``git`` call) see a
    checkout at ``commit`` with ``modified`` files changed, so that a test says the same on any tree."""
    from core.learning import code_state

    def git(root, *args):
        out = commit if args[0] == "rev-parse" else "".join(f" M {path}\n" for path in modified)
        return subprocess.CompletedProcess(["git", *args], 0, out, "")

    monkeypatch.setattr(code_state, "_git", git)


TINY = dict(
    random_frames=150, pretrain_steps=20, batch_size=32, hidden=16, n_layers=1,
    transition_hidden=16, transition_layers=1, steve_horizon=1, n_transition=2, n_reward=2,
    n_termination=2, n_q=2, mpc_candidates=16, mpc_iterations=1, mpc_gradient_steps=1, mpc_horizon=3,
    checkpoint_every=100_000, buffer_size=5_000,
)
# Nothing compiled: an agent built at TrainConfig's default 20,000 steps compiles its updates and plans
# ("auto"), and PuckWorld-L's MBHI its check (the cpu preset), a minute of gcc on a cold cache for tests
# that are not about compiling (tests/core/test_compiled_update.py, test_plan_program.py and
# test_interceptor.py are)
EAGER = dict(compile_check=False, compile_update=False, compile_plan=False)


def write_tiny_sweep(folder: Path, algos: str = '["steve", "ddpg"]', steps: int = 400, extra: str = "",
                     task: str = "") -> Path:
    """A sweep spec ``folder/sweep.toml`` of TINY runs on PuckWorld-H, seed 3, in ``folder/runs``:
    ``algos`` and ``extra`` are TOML, ``task`` the task table's lines."""
    path = folder / "sweep.toml"
    tiny = "\n".join(f"{key} = {value}" for key, value in TINY.items())
    path.write_text(f"""
out = "runs"
algos = {algos}
seeds = [3]
steps = {steps}
{extra}
[tasks."mbhi/PuckWorld-H-v0"]
{task}
[overrides]
{tiny}
""")
    return path


def oracle_blocker(path: Path, env_id: str = "mbhi/PuckWorld-H-v0", n_transitions: int = 4000, steps: int = 300,
                   seed: int = 0, hidden: int = 32, n_layers: int = 2) -> tuple[Path, Path]:
    """Train a Blocker on oracle-labelled exploration data of ``env_id`` (most episodes start near the
    obstacle, so catastrophes are plentiful); returns the (blocker, data) paths."""
    from core.models.blocker import BlockerConfig, train_blocker
    from core.oversight import collect_episodes, save_transitions, stack_episodes

    data = stack_episodes(collect_episodes(env_id, n_transitions, seed, start_near_obstacle_prob=0.8))
    config = BlockerConfig(hidden=hidden, n_layers=n_layers, steps=steps, batch_size=128, lr=1e-3, seed=seed)
    blocker, _ = train_blocker(data, config)
    blocker_path, data_path = path / "blocker.pt", path / "oversight.npz"
    blocker.save(blocker_path)
    save_transitions(data_path, data)
    assert np.asarray(data["c"]).sum() >= 2
    return blocker_path, data_path


@functools.lru_cache(maxsize=None)
def shared_oracle_blocker() -> tuple[Path, Path]:
    """One small oracle-trained PuckWorld-H Blocker (and its data) per test process, for the tests that
    need a Blocker but not a good one (both PuckWorlds share the obstacle, so it serves -L too); the
    folder goes when the process ends."""
    folder = Path(tempfile.mkdtemp(prefix="mbhi-blocker-"))
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    return oracle_blocker(folder, n_transitions=2000, steps=150)


def metrics_rows(path) -> list[dict[str, str]]:
    """The rows of a run's ``metrics.csv``."""
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _without_wall_time(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows]


def _agent_tensors(path) -> dict:
    state = torch.load(path, weights_only=False)["agent"]
    return {**{"l." + k: v for k, v in state["learner"].items()},
            **{"d." + k: v for k, v in state.get("dynamics", {}).items()}}


def assert_same_run(a: Path, b: Path) -> None:
    """The run folders ``a`` and ``b`` hold the same run: metrics (but the wall time) and final weights."""
    assert _without_wall_time(metrics_rows(a / "metrics.csv")) == _without_wall_time(metrics_rows(b / "metrics.csv"))
    ta, tb = _agent_tensors(a / "checkpoint.pt"), _agent_tensors(b / "checkpoint.pt")
    assert ta.keys() == tb.keys()
    for key in ta:
        assert torch.equal(ta[key], tb[key]), key


def kill_at_first_checkpoint(pid_of, killed: list[int], timeout_s: float = 300):
    """An ``on_start`` for ``run_sweep`` that SIGKILLs, once, the process ``pid_of(started)`` names (the
    run's trainer, or the Ray worker that runs it) as soon as the run's first checkpoint is written, and
    appends its pid to ``killed``. Only that pid is signalled: other trainers on the machine are left alone."""

    def on_start(run, started) -> None:
        def watch() -> None:
            checkpoint, deadline = run.config.out_dir / "checkpoint.pt", time.monotonic() + timeout_s
            while not killed and time.monotonic() < deadline:
                if checkpoint.is_file():
                    os.kill(pid_of(started), signal.SIGKILL)
                    killed.append(pid_of(started))
                time.sleep(0.05)

        if not killed:
            threading.Thread(target=watch, daemon=True).start()

    return on_start


def pinned_agent(device: str | torch.device = "cpu"):
    """tests/core/test_learning_pins.py's agent: a cpu-preset STEVE learner on ``device`` with a seeded
    replay of 400 rows (the pins' twenty updates are drawn from it; tests/core/test_cuda.py repeats them)."""
    from core.config import HyperParams, preset_values
    from core.learning.agents.value_expansion import ValueExpansionAgent
    from core.models.dynamics import DynamicsEnsemble

    hp = HyperParams(**preset_values("cpu", "mbhi/PuckWorld-H-v0"))
    torch.manual_seed(0)
    dynamics = DynamicsEnsemble.from_hyperparams(6, 2, hp, device)
    agent = ValueExpansionAgent(6, 2, hp, seed=0, dynamics=dynamics, split_replay=False, device=device)
    rng = np.random.default_rng(0)
    for _ in range(400):
        s = rng.uniform(0, 1, 6).astype(np.float32)
        a = rng.uniform(-1, 1, 2).astype(np.float32)
        r = float(rng.choice([0.0, 100.0, -100.0], p=[0.9, 0.05, 0.05]))
        agent.replay.add(s, a, r, (s + 0.01 * rng.normal(size=6)).astype(np.float32), bool(rng.random() < 0.05))
    return agent
