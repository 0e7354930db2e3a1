"""The cpu-preset MBHI training step with its look-ahead check eager and compiled ahead of time, on each
PuckWorld (C = 10 on -L, 1 on -H): benchmarks.training's stepper, interleaved rounds, medians.

    OMP_NUM_THREADS=1 python results/bench/check-cache-2026-12-20/steps.py
"""
import json
import sys
import tempfile
import time
from pathlib import Path

import torch

import benchmarks.training as bench

torch.set_num_threads(1)
out = {}
with tempfile.TemporaryDirectory() as tmp:
    blocker = bench.random_blocker(Path(tmp) / "blocker.pt", hidden=128, n_layers=4)
    for env_id in ("mbhi/PuckWorld-L-v0", "mbhi/PuckWorld-H-v0"):
        bench.ENV_ID = env_id
        steppers = {}
        for check in (False, True):
            start = time.perf_counter()
            steppers[f"check_{'compiled' if check else 'eager'}"] = stepper = bench.Stepper(
                "mbhi", "cpu", blocker, Path(tmp) / f"{env_id[5:]}-{check}", compile_update=True, compile_check=check)
            stepper.time_steps(2)  # compiles the updates (and the check, or loads it from the cache)
            out[f"{env_id} first steps s, check {'compiled' if check else 'eager'}"] = round(time.perf_counter() - start, 2)
        medians = bench.interleaved_medians(steppers, rounds=8, steps_per_round=60)
        out[env_id] = {name: round(1e3 * s, 3) for name, s in medians.items()}
        out[env_id]["env_steps_per_s"] = {name: round(1 / s, 1) for name, s in medians.items()}
json.dump(out, sys.stdout, indent=1)
print()
