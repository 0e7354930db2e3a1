"""Issue 15's last lever, estimated before it is built: several seeds as one batched update.

S seeds batched would run each update once on S replay batches through S weight sets: the same FLOPs as
one seed's update on a batch S times as large (an ensemble of E members per seed becomes S * E members,
one bmm per layer either way; no STEVE product grows, since each seed's targets combine only its own
members). What stays per seed: act (the Eq. 11 check), the env step, storing the transition.

So, per env step of S batched seeds:  (S * (step - update(B)) + update(S * B)) / S.
Measured here with one torch thread, the compiled updates (what runs of >= 20k steps use), MBHI and STEVE
at the cpu preset on PuckWorld-H, interleaved rounds, medians.

Run: OMP_NUM_THREADS=1 python results/bench/seed-batching-proxy-2026-12-20/proxy.py
"""

import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import envs
from core.config import TrainConfig, preset_values
from benchmarks.training import ENV_ID, random_blocker
from core.learning.agents import Decision, build_agent

torch.set_num_threads(1)
envs.register_envs()
SEEDS = (1, 2, 3, 5)
ROUNDS, STEPS = 9, 40


class Stepper:
    def __init__(self, algo, batch_size, blocker, out_dir):
        config = TrainConfig(
            env_id=ENV_ID, algo=algo, preset="cpu", steps=1, seed=0, out_dir=out_dir,
            blocker_path=blocker if algo == "mbhi" else None,
            overrides={"compile_update": True, "compile_check": False, "batch_size": batch_size},
        )
        self.env = gym.make(ENV_ID)
        self.agent = build_agent(config, 6, 2, "cpu")
        self.obs, _ = self.env.reset(seed=0)
        rng = np.random.default_rng(0)
        for _ in range(2 * batch_size):  # a replay with enough rows to draw batches from
            a = rng.uniform(-1, 1, size=2).astype(np.float32)
            self._store(Decision(a, a))

    def _store(self, decision):
        nxt, r, term, trunc, info = self.env.step(decision.action)
        self.agent.observe(self.obs, decision, float(r), nxt, term, trunc, info)
        self.obs = self.env.reset()[0] if term or trunc else nxt

    def time(self, n):
        act = upd = 0.0
        for _ in range(n):
            t0 = time.perf_counter()
            self._store(self.agent.act(self.obs))
            t1 = time.perf_counter()
            self.agent.update()
            t2 = time.perf_counter()
            act += t1 - t0
            upd += t2 - t1
        return act / n, upd / n


def main():
    out = {"torch_threads": torch.get_num_threads(), "rounds": ROUNDS, "steps_per_round": STEPS}
    with tempfile.TemporaryDirectory() as tmp:
        blocker = random_blocker(Path(tmp) / "b.pt", hidden=128, n_layers=4)
        for algo in ("mbhi", "steve"):
            base = preset_values("cpu", ENV_ID, algo)["batch_size"]
            steppers = {s: Stepper(algo, s * base, blocker, Path(tmp) / f"{algo}{s}") for s in SEEDS}
            for st in steppers.values():
                st.time(3)  # compile
            times = {s: [] for s in SEEDS}
            for _ in range(ROUNDS):
                for s, st in steppers.items():
                    times[s].append(st.time(STEPS))
            act = statistics.median(a for a, _ in times[1])
            upd = {s: statistics.median(u for _, u in times[s]) for s in SEEDS}
            one = act + upd[1]
            out[algo] = {
                "batch_size": base,
                "act_store_ms": 1e3 * act,
                "update_ms": {s: 1e3 * u for s, u in upd.items()},
                "update_cost_vs_one_seed": {s: upd[s] / upd[1] for s in SEEDS},
                "env_steps_per_s_one_seed": 1 / one,
                "env_steps_per_s_batched_estimate": {s: s / (s * act + upd[s]) for s in SEEDS},
                "speedup_estimate": {s: one * s / (s * act + upd[s]) for s in SEEDS},
            }
            print(algo, json.dumps(out[algo], indent=1), flush=True)
    json.dump(out, sys.stdout, indent=1)


if __name__ == "__main__":
    main()
