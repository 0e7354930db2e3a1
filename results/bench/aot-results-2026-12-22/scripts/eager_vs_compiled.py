"""The cpu-preset MBHI step on PuckWorld-H (bench_training's stepper, a random Blocker, one thread) with
compiled updates and check against the eager step, in one process, 7 interleaved rounds of 150 steps;
the medians in ms:

    python results/bench/aot-results-2026-12-22/scripts/eager_vs_compiled.py
"""
import tempfile
from pathlib import Path
import torch
import benchmarks.training as bench
torch.set_num_threads(1)
bench.ENV_ID = "mbhi/PuckWorld-H-v0"
with tempfile.TemporaryDirectory() as tmp:
    blocker = bench.random_blocker(Path(tmp) / "blocker.pt", hidden=128, n_layers=4)
    st = {"compiled": bench.Stepper("mbhi", "cpu", blocker, Path(tmp) / "c", compile_update=True, compile_check=True),
          "eager": bench.Stepper("mbhi", "cpu", blocker, Path(tmp) / "e", compile_update=False, compile_check=False)}
    print({k: round(1e3 * v, 2) for k, v in bench.interleaved_medians(st, rounds=7, steps_per_round=150).items()})
