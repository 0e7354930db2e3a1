"""The compiled cpu-preset step of one algorithm on PuckWorld-H (bench_training's stepper, a random Blocker,
one thread), run long enough to profile: 50 warm-up steps, then STEPS steps; while those run, the file
READY holds the process id (so that a profiler attaches after the programs are loaded).

    python results/bench/aot-results-2026-12-22/scripts/step_prof.py mbhi 1500 /tmp/ready &
    while [ ! -f /tmp/ready ]; do sleep 1; done
    py-spy record --pid $(cat /tmp/ready) --rate 500 --nonblocking -d 12 --format raw -o step.raw
"""
import os
import sys
import tempfile
from pathlib import Path

import torch

import benchmarks.training as bench

torch.set_num_threads(1)
algo, steps, ready = sys.argv[1], int(sys.argv[2]), Path(sys.argv[3])
bench.ENV_ID = "mbhi/PuckWorld-H-v0"
with tempfile.TemporaryDirectory() as tmp:
    blocker = bench.random_blocker(Path(tmp) / "blocker.pt", hidden=128, n_layers=4)
    stepper = bench.Stepper(algo, "cpu", blocker, Path(tmp) / "run", compile_update=True, compile_check=algo == "mbhi")
    stepper.time_steps(50)
    ready.write_text(str(os.getpid()))
    try:
        print(f"{1e3 * stepper.time_steps(steps):.2f} ms a step")
    finally:
        ready.unlink()
