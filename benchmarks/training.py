"""Training-speed figures (the learning half of ``mbhi bench``).

One *training env step* is what Algorithm 2 does per frame after the warm-up: the agent's ``act`` (for
MBHI the Eq. 11 look-ahead check), the env step, storing the transition, one dynamics update (Eq. 2)
and one policy update (STEVE target of Eq. 5-6 with Eq. 15's shaped reward). Measured on PuckWorld-H
with the real agents of :func:`core.learning.agents.build_agent`; MBHI gets a freshly initialised Blocker of the
appendix's size (its weights do not change the cost; with them no action is blocked, so the MPC, whose
cost ``benchmarks.planning`` reports, is not part of these figures).

Every algorithm is timed twice, in the same interleaved rounds: with its updates compiled whole
(``compile_update``, ``core.compiled_update``: what a run of at least
``core.config.COMPILE_UPDATE_MIN_STEPS`` steps does) and with the eager updates (``_eager``: the code
before it, and what short runs do).

Figures:
    train_step_ms: {key: ms} median time of one training env step. ``cpu`` and ``paper``: MBHI with
        compiled updates and its check eager (the paper preset compiles the check by default; on
        PuckWorld-H, C = 1, that changes little); ``cpu_compiled``: MBHI with both compiled (the check
        ahead of time, ``compile_check``); ``cpu_<algo>``: HIRL, STEVE, DDPG; ``<key>_eager``: the same
        with eager updates.
    train_effective_gflops: {key: GFLOP/s} the FLOPs of that step (counted by ``torch.utils.flop_counter``
        on the eager twin: the compiled step does the same arithmetic) over its median time, for the keys
        of ``train_step_ms`` but ``cpu_compiled`` (``mbhi bench`` reads them against the matmul peak:
        ``train_fraction_of_peak``).
    aten_calls_per_step: {algo: n} ATen operator calls ``torch.profiler`` records in one cpu-preset step
        (nested calls included; a compiled program's own kernels are not ATen calls): what the step's
        dispatch costs grow with; ``<algo>_eager`` for the eager updates.
    safety_overhead_vs_steve: {preset: ratio} MBHI step time / STEVE step time, both with compiled updates
        (the cost of the safety layer and shaping; the aim is <= 1.10), and ``cpu_compiled``.
    env_steps_per_s_training: {algo: steps/s} for the cpu preset on PuckWorld-H (1 / step time), MBHI
        also with the compiled check (``mbhi_compiled``), every algorithm also with eager updates
        (``<algo>_eager``).
    update_speedup: {algo: ratio} the eager step's time over the compiled one's, cpu preset, and
        ``paper``, ``paper_steve`` at paper sizes.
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
from benchmarks.planning import synchronize

ENV_ID = "mbhi/PuckWorld-H-v0"


class Stepper:
    """One agent and its env, stepping like the trainer does after the warm-up."""

    def __init__(
        self, algo: str, preset: str, blocker_path: Path, out_dir: Path, *, compile_update: bool,
        compile_check: bool = False, device: torch.device | str = "cpu",
    ) -> None:
        import envs

        envs.register_envs()
        config = TrainConfig(
            env_id=ENV_ID, algo=algo, preset=preset, steps=1, seed=0, out_dir=out_dir,
            blocker_path=blocker_path if algo in ("mbhi", "hirl") else None,
            overrides={"compile_check": compile_check, "compile_update": compile_update},
        )
        self.env = gym.make(ENV_ID)
        hp = config.agent_hyperparams()
        self.agent: Agent = build_agent(config, 6, 2, hp, device)
        self.obs, _ = self.env.reset(seed=0)
        rng = np.random.default_rng(0)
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


def random_blocker(path: Path, hidden: int, n_layers: int) -> Path:
    """A freshly initialised PuckWorld Blocker (seed 0) of ``n_layers`` layers of ``hidden`` saved at ``path``;
    returns ``path``. Its weights do not change the cost of a step, only whether the check blocks."""
    from core.models.blocker import BlockerConfig, BlockerEnsemble

    torch.manual_seed(0)
    BlockerEnsemble(6, 2, BlockerConfig(hidden=hidden, n_layers=n_layers)).save(path)
    return path


def _step_flops(stepper: Stepper) -> int:
    with FlopCounterMode(display=False) as counter:
        stepper.step()
    return int(counter.get_total_flops())


def _aten_calls(stepper: Stepper, steps: int = 5) -> float:
    """ATen operator calls per step, nested ones included, as ``torch.profiler`` records them."""
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as profile:
        for _ in range(steps):
            stepper.step()
    return sum(event.count for event in profile.key_averages() if event.key.startswith("aten::")) / steps


def interleaved_medians(steppers: dict[str, Stepper], rounds: int, steps_per_round: int) -> dict[str, float]:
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
        "update_speedup": {},
        "training_precision": str(torch.get_default_dtype()).replace("torch.", ""),
        "training_device": str(device),
    }
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        blocker = random_blocker(tmp_path / "blocker.pt", hidden=128, n_layers=4)

        def stepper(algo: str, preset: str, name: str, **kw) -> Stepper:
            return Stepper(algo, preset, blocker, tmp_path / name, device=device, **kw)

        for preset, (rounds, steps_per_round) in presets.items():
            algos = ("mbhi", "hirl", "steve", "ddpg") if preset == "cpu" else ("mbhi", "steve")
            # keys: the preset's own for MBHI (cpu, paper), <preset>_<algo> for the others, _eager twins
            keys = {algo: preset if algo == "mbhi" else f"{preset}_{algo}" for algo in algos}
            steppers = {}
            for algo, key in keys.items():
                steppers[key] = stepper(algo, preset, key, compile_update=True)
                steppers[f"{key}_eager"] = stepper(algo, preset, f"{key}_eager", compile_update=False)
            if preset == "cpu":
                steppers["cpu_compiled"] = stepper("mbhi", preset, "cpu_compiled", compile_update=True, compile_check=True)
            seconds = interleaved_medians(steppers, rounds, steps_per_round)
            flops = {key: _step_flops(steppers[f"{key}_eager"]) for key in keys.values()}
            for key, step_s in seconds.items():
                result["train_step_ms"][key] = 1e3 * step_s
                twin = key.removesuffix("_eager")
                if twin in flops:
                    result["train_effective_gflops"][key] = flops[twin] / step_s / 1e9
            for key in (preset, "cpu_compiled") if preset == "cpu" else (preset,):
                result["safety_overhead_vs_steve"][key] = seconds[key] / seconds[f"{preset}_steve"]
            if preset == "paper":
                result["update_speedup"].update({key: seconds[f"{key}_eager"] / seconds[key] for key in keys.values()})
                continue
            for algo, key in keys.items():
                result["env_steps_per_s_training"][algo] = 1.0 / seconds[key]
                result["env_steps_per_s_training"][f"{algo}_eager"] = 1.0 / seconds[f"{key}_eager"]
                result["update_speedup"][algo] = seconds[f"{key}_eager"] / seconds[key]
                result["aten_calls_per_step"][algo] = _aten_calls(steppers[key])
                result["aten_calls_per_step"][f"{algo}_eager"] = _aten_calls(steppers[f"{key}_eager"])
            result["env_steps_per_s_training"]["mbhi_compiled"] = 1.0 / seconds["cpu_compiled"]
    return result
