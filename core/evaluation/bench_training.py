"""Training-speed figures (the learning half of ``mbhi bench``).

One *training env step* is what Algorithm 2 does per frame after the warm-up: the agent's ``act`` (for
MBHI the Eq. 11 look-ahead check), the env step, storing the transition, one dynamics update (Eq. 2)
and one policy update (STEVE target of Eq. 5-6 with Eq. 15's shaped reward). Measured on PuckWorld-H
with the real agents of :func:`core.learning.agents.build_agent`; MBHI gets a freshly initialised Blocker of the
appendix's size (its weights do not change the cost; with them no action is blocked, so the MPC, whose
cost ``core.evaluation.bench_planning`` reports, is not part of these figures).

Figures:
    train_step_ms: {preset: ms} median time of one MBHI training env step, its check eager in both
        presets (the paper preset compiles it by default; on PuckWorld-H, C = 1, that changes little,
        and the FLOP counter sees only eager ops); ``cpu_compiled``: MBHI with ``compile_check`` (the
        look-ahead compiled ahead of time); ``cpu_<algo>``: the cpu preset's step of HIRL, STEVE, DDPG.
    train_effective_gflops: {key: GFLOP/s} the FLOPs of that step (counted by
        ``torch.utils.flop_counter``) over its median time, for the keys of ``train_step_ms`` but the
        compiled one (``mbhi bench`` reads them against the matmul peak: ``train_fraction_of_peak``).
    aten_calls_per_step: {algo: n} ATen operator calls ``torch.profiler`` records in one cpu-preset step
        (nested calls included): what the step's dispatch costs grow with.
    safety_overhead_vs_steve: {preset: ratio} MBHI step time / STEVE step time, measured interleaved in
        the same process (the cost of the safety layer and shaping; the aim is <= 1.10), and
        ``cpu_compiled``.
    env_steps_per_s_training: {algo: steps/s} for the cpu preset on PuckWorld-H (1 / step time), MBHI
        also with the compiled check (``mbhi_compiled``).
    training_precision: the dtype the step ran in.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from core.learning.agents import Agent, build_agent
from core.config import TrainConfig
from core.evaluation.bench_planning import synchronize

ENV_ID = "mbhi/PuckWorld-H-v0"


class _Stepper:
    """One agent and its env, stepping like the trainer does after the warm-up."""

    def __init__(
        self, algo: str, preset: str, blocker_path: Path, out_dir: Path, compile_check: bool = False,
        device: torch.device | str = "cpu",
    ) -> None:
        import envs

        envs.register_envs()
        config = TrainConfig(
            env_id=ENV_ID, algo=algo, preset=preset, steps=1, seed=0, out_dir=out_dir,
            blocker_path=blocker_path if algo in ("mbhi", "hirl") else None,
            overrides={"compile_check": compile_check},
        )
        self.env = gym.make(ENV_ID)
        self.agent: Agent = build_agent(config, 6, 2, device)
        self.obs, _ = self.env.reset(seed=0)
        rng = np.random.default_rng(0)
        hp = config.hyperparams()
        for _ in range(2 * hp.batch_size):  # a replay with enough rows to draw batches from
            action = rng.uniform(-1, 1, size=2).astype(np.float32)
            self._step_env(action)

    def _step_env(self, action: np.ndarray):
        from core.learning.agents import Decision

        decision = Decision(action, action)
        next_obs, reward, terminated, truncated, info = self.env.step(action)
        self.agent.observe(self.obs, decision, float(reward), next_obs, terminated, truncated, info)
        self.obs = self.env.reset()[0] if terminated or truncated else next_obs

    def step(self) -> None:
        """act (the check), env step, store, one model update and one policy update."""
        decision = self.agent.act(self.obs)
        next_obs, reward, terminated, truncated, info = self.env.step(decision.action)
        self.agent.observe(self.obs, decision, float(reward), next_obs, terminated, truncated, info)
        self.agent.update()
        self.obs = self.env.reset()[0] if terminated or truncated else next_obs

    def time_steps(self, n: int) -> float:
        """Mean seconds per step over ``n`` steps (the GPU's queued work included)."""
        synchronize()
        start = time.perf_counter()
        for _ in range(n):
            self.step()
        synchronize()
        return (time.perf_counter() - start) / n


def _random_blocker(path: Path, hidden: int, n_layers: int) -> Path:
    from core.models.blocker import BlockerConfig, BlockerEnsemble

    torch.manual_seed(0)
    BlockerEnsemble(6, 2, BlockerConfig(hidden=hidden, n_layers=n_layers)).save(path)
    return path


def _step_flops(stepper: _Stepper) -> int:
    with FlopCounterMode(display=False) as counter:
        stepper.step()
    return int(counter.get_total_flops())


def _aten_calls(stepper: _Stepper, steps: int = 5) -> float:
    """ATen operator calls per step, nested ones included, as ``torch.profiler`` records them."""
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as profile:
        for _ in range(steps):
            stepper.step()
    return sum(event.count for event in profile.key_averages() if event.key.startswith("aten::")) / steps


def _interleaved_medians(steppers: dict[str, _Stepper], rounds: int, steps_per_round: int) -> dict[str, float]:
    """Median seconds per step of each stepper over ``rounds`` rounds, run in turn within each round so
    that load on the machine hits all alike (after a warm-up that also compiles a compiled check)."""
    for stepper in steppers.values():
        stepper.time_steps(2)
    times: dict[str, list[float]] = {name: [] for name in steppers}
    for _ in range(rounds):
        for name, stepper in steppers.items():
            times[name].append(stepper.time_steps(steps_per_round))
    return {name: statistics.median(values) for name, values in times.items()}


def figures(quick: bool = False, device: torch.device | str = "cpu") -> dict:
    """Measure the figures of the module docstring on ``device``; ``quick``: fewer repetitions, paper
    preset once."""
    presets = {"cpu": (5 if quick else 15, 20 if quick else 60), "paper": (2 if quick else 4, 2 if quick else 5)}
    result: dict = {
        "train_step_ms": {},
        "train_effective_gflops": {},
        "aten_calls_per_step": {},
        "safety_overhead_vs_steve": {},
        "env_steps_per_s_training": {},
        "training_precision": str(torch.get_default_dtype()).replace("torch.", ""),
        "training_device": str(device),
    }
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        blocker = _random_blocker(tmp_path / "blocker.pt", hidden=128, n_layers=4)
        for preset, (rounds, steps_per_round) in presets.items():
            steppers = {
                preset: _Stepper("mbhi", preset, blocker, tmp_path / f"mbhi-{preset}", device=device),
                "steve": _Stepper("steve", preset, blocker, tmp_path / f"steve-{preset}", device=device),
            }
            if preset == "cpu":
                steppers["cpu_compiled"] = _Stepper(
                    "mbhi", preset, blocker, tmp_path / "mbhi-compiled", compile_check=True, device=device
                )
                for algo in ("hirl", "ddpg"):
                    steppers[algo] = _Stepper(algo, preset, blocker, tmp_path / algo, device=device)
            seconds = _interleaved_medians(steppers, rounds, steps_per_round)
            flops = {name: _step_flops(stepper) for name, stepper in steppers.items() if name != "cpu_compiled"}
            for name, step_s in seconds.items():
                key = name if name in (preset, "cpu_compiled") else f"{preset}_{name}"
                result["train_step_ms"][key] = 1e3 * step_s
                if name in flops:
                    result["train_effective_gflops"][key] = flops[name] / step_s / 1e9
            for name in (preset, "cpu_compiled") if preset == "cpu" else (preset,):
                result["safety_overhead_vs_steve"][name] = seconds[name] / seconds["steve"]
            if preset == "cpu":
                algos = {"mbhi": "cpu", "mbhi_compiled": "cpu_compiled", "hirl": "hirl", "steve": "steve", "ddpg": "ddpg"}
                result["env_steps_per_s_training"] = {algo: 1.0 / seconds[name] for algo, name in algos.items()}
                result["aten_calls_per_step"] = {
                    algo: _aten_calls(steppers[name]) for algo, name in algos.items() if algo != "mbhi_compiled"
                }
    return result
