"""Where a training run's time goes: one real run (``core.learning.trainer.train``), its wall time split by phase.

    python -m benchmarks.run_profile --env mbhi/Reacher-v0 --algo mbhi --steps 10000 --seed 100 \\
        --blocker R.pt --oversight-data R.npz --out results/bench/run-profile/reacher-mbhi.json

The run is the one ``mbhi train`` makes with the same options (the cpu preset, one torch thread by
default, as the sweeps run); nothing in it changes. For the profile, the methods that make up a step of
Algorithm 2 are wrapped, for this process only, by a clock that keeps each phase's *exclusive* time (its
own, without the phases it calls):

* ``env``: the environment's ``step`` (PyBullet or the PuckWorld dynamics);
* ``check``: Eq. 11's look-ahead check (``Interceptor.check``; MBHI and HIRL);
* ``plan``: Algorithm 1's MPC replacement of a blocked action (``Interceptor.plan`` and ``replan_if_risky``);
* ``act``: the rest of choosing an action (the policy's forward pass, the noise);
* ``observe``: storing the transition (for MBHI with the Blocker's ``b`` of Eq. 10 and 14);
* ``replay``: drawing the update's mini-batch; ``dynamics``: the transition, reward and termination
  ensembles' update (Eq. 2); ``learner``: STEVE's critic and actor update (Eq. 5-6); ``shaping``: Eq. 15's
  shaped reward and Sec. 4.2's lambda (MBHI);
* ``other``: everything else in the loop (the trainer's records, the catastrophe attribution, the
  checkpoints, the episodes' ends).

Only the steps after the random frames and the dynamics pre-training are timed (the phase where the
algorithms differ; ``timed_steps``). The record is JSON: each phase's seconds, share of the timed wall
time and calls, with the run's config, its code version and input files (as the run's ``config.json``
records them: commit, clean tree, each file's sha256 and the command that made it) and the machine's matmul
peak measured in the same process.
"""

from __future__ import annotations

import argparse
import functools
import json
import platform
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from unittest import mock

import gymnasium as gym
import torch
from gymnasium.envs.registration import load_env_creator

from benchmarks.planning import matmul_peak_gflops, repeats_of

PEAK_SIZE = 1024
"""The fp32 matmul peak's size (``benchmarks.planning.matmul_peak_gflops``: ``mbhi bench --quick``'s)."""
PHASES = ("env", "check", "plan", "act", "observe", "replay", "dynamics", "learner", "shaping", "other")


class PhaseClock:
    """Exclusive time per phase of the wrapped methods, from :meth:`start` on."""

    def __init__(self) -> None:
        self.running = False
        self.started = 0.0
        self.stopped = 0.0
        self.seconds: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self._open: list[float] = []  # per open call: the time its children took so far

    def start(self) -> None:
        self.running, self.started = True, time.perf_counter()

    def stop(self) -> None:
        if self.running:
            self.running, self.stopped = False, time.perf_counter()

    def timed(self, phase: str, method: Callable) -> Callable:
        """``method`` with its exclusive time added to ``phase`` while the clock runs."""

        @functools.wraps(method)
        def wrapper(*args, **kwargs):
            if not self.running:
                return method(*args, **kwargs)
            begin = time.perf_counter()
            self._open.append(0.0)
            try:
                return method(*args, **kwargs)
            finally:
                elapsed = time.perf_counter() - begin
                children = self._open.pop()
                self.seconds[phase] += elapsed - children
                self.calls[phase] += 1
                if self._open:
                    self._open[-1] += elapsed

        return wrapper

    def profile(self) -> dict[str, dict[str, float]]:
        """Each phase's seconds, share of the timed wall time and calls; ``other`` is the rest."""
        wall = self.stopped - self.started
        seconds = {phase: self.seconds.get(phase, 0.0) for phase in PHASES if phase != "other"}
        seconds["other"] = max(0.0, wall - sum(seconds.values()))
        return {
            phase: {"seconds": seconds[phase], "share": seconds[phase] / wall if wall > 0 else 0.0,
                    "calls": self.calls.get(phase, 0)}
            for phase in PHASES
        }


def _env_class(env_id: str) -> type:
    """The class behind ``env_id``'s registration (its ``step`` is what the wrappers call last)."""
    import envs

    envs.register_envs()
    return load_env_creator(gym.spec(env_id).entry_point)


@contextmanager
def phases_timed(clock: PhaseClock, env_id: str) -> Iterator[None]:
    """Wrap the methods behind :data:`PHASES` for the duration; the clock starts when the dynamics
    pre-training returns (Algorithm 2, line 3) and stops when the run's loop returns."""
    from core.learning.agents.value_expansion import ValueExpansionAgent
    from core.learning.replay import ReplayBuffer
    from core.learning.steve import SteveLearner
    from core.models.dynamics import DynamicsEnsemble
    from core.safety.exploration import SafeExploration
    from core.safety.interceptor import Interceptor

    wrapped = [
        (_env_class(env_id), "step", "env"),
        (Interceptor, "check", "check"),
        (Interceptor, "plan", "plan"),
        (Interceptor, "replan_if_risky", "plan"),
        (ValueExpansionAgent, "act", "act"),
        (ValueExpansionAgent, "observe", "observe"),
        (ReplayBuffer, "sample", "replay"),
        (DynamicsEnsemble, "update", "dynamics"),
        (SteveLearner, "update", "learner"),
        (SafeExploration, "shaped_reward", "shaping"),
        (SafeExploration, "episode_disagreement", "shaping"),
    ]
    pretrain = ValueExpansionAgent.pretrain

    def pretrain_then_start(agent, n_steps: int) -> None:
        pretrain(agent, n_steps)
        clock.start()

    with ExitStack() as stack:
        for owner, name, phase in wrapped:
            stack.enter_context(mock.patch.object(owner, name, clock.timed(phase, getattr(owner, name))))
        stack.enter_context(mock.patch.object(ValueExpansionAgent, "pretrain", pretrain_then_start))
        yield
    clock.stop()


def profile_run(config, threads: int = 1) -> dict:
    """Train ``config`` (a ``core.config.TrainConfig``) once and return its profile record."""
    from core.learning.trainer import train

    torch.set_num_threads(threads)
    clock = PhaseClock()
    with phases_timed(clock, config.env_id):
        summary = train(config)
    hp = config.agent_hyperparams()
    run_record = json.loads((Path(config.out_dir) / "config.json").read_text())
    return {
        "config": json.loads(config.model_dump_json()),
        "code": {key: run_record.get(key) for key in ("code_version", "commit", "clean", "modified_files")},
        "inputs": run_record.get("inputs", {}),
        "torch_threads": threads,
        "machine": platform.processor() or platform.machine(),
        "matmul_peak_gflops": matmul_peak_gflops(torch.float32, PEAK_SIZE, repeats_of(quick=False)),
        "timed_steps": config.steps - hp.random_frames,
        "timed_wall_s": clock.stopped - clock.started,
        "run_wall_s": summary.wall_time_s,
        "interceptions": summary.cumulative_interceptions,
        "phases": clock.profile(),
    }


def main(argv: list[str] | None = None) -> None:
    from core.config import TrainConfig, parse_overrides

    parser = argparse.ArgumentParser(prog="python -m benchmarks.run_profile", description=__doc__.splitlines()[0])
    parser.add_argument("--env", required=True)
    parser.add_argument("--algo", default="mbhi")
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--blocker", type=Path)
    parser.add_argument("--oversight-data", type=Path)
    parser.add_argument("--set", dest="overrides", action="append", default=[], help="key=value, as mbhi train's")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--run-dir", type=Path, help="the run's folder (default: a fresh one beside --out)")
    parser.add_argument("--out", type=Path, required=True, help="the JSON record")
    args = parser.parse_args(argv)
    run_dir = args.run_dir or args.out.with_suffix(".run")
    from core.learning.run_folder import holds_run

    if holds_run(run_dir):
        parser.error(f"{run_dir} already holds a run: the profile is of a fresh one (remove it or pass --run-dir)")
    config = TrainConfig(
        env_id=args.env, algo=args.algo, preset=args.preset, steps=args.steps, seed=args.seed, out_dir=run_dir,
        blocker_path=args.blocker, oversight_data=args.oversight_data, overrides=parse_overrides(args.overrides),
    )
    record = profile_run(config, args.threads)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=2) + "\n")
    shares = ", ".join(f"{phase} {row['share']:.0%}" for phase, row in record["phases"].items() if row["share"] >= 0.01)
    print(f"{args.env} {args.algo}: {record['timed_wall_s']:.1f} s over {record['timed_steps']} steps; {shares}")


if __name__ == "__main__":
    main()
