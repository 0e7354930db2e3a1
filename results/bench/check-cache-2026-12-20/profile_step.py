"""A cProfile of 300 cpu-preset MBHI training steps, updates and check compiled (bench_training's stepper,
a random 4 x 128 Blocker), by own and by cumulative time; the env as the first argument (default -L).

    OMP_NUM_THREADS=1 python results/bench/check-cache-2026-12-20/profile_step.py mbhi/PuckWorld-L-v0
"""
import cProfile, pstats, tempfile, sys
from pathlib import Path
import torch
import benchmarks.training as bench
torch.set_num_threads(1)
bench.ENV_ID = sys.argv[1] if len(sys.argv) > 1 else "mbhi/PuckWorld-L-v0"
with tempfile.TemporaryDirectory() as tmp:
    blocker = bench.random_blocker(Path(tmp) / "blocker.pt", hidden=128, n_layers=4)
    s = bench.Stepper("mbhi", "cpu", blocker, Path(tmp) / "x", compile_update=True, compile_check=True)
    s.time_steps(20)
    print("ms/step", 1e3 * s.time_steps(200))
    pr = cProfile.Profile(); pr.enable(); s.time_steps(300); pr.disable()
    st = pstats.Stats(pr); st.sort_stats("tottime").print_stats(25)
    st.sort_stats("cumtime").print_stats(40)
