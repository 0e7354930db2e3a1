"""The first compiled check (a build, or a load of the program an earlier process kept), then the eager
and the compiled check in interleaved rounds: cpu-preset sizes, C = 10 (PuckWorld-L), with the explored
action, one thread. Run it twice: the first run builds (after `rm -rf $TORCHINDUCTOR_CACHE_DIR/mbhi-aoti`,
by default /tmp/torchinductor_$USER/mbhi-aoti), the second loads.

    python results/bench/check-cache-2026-12-20/build_or_load.py
"""
import time, numpy as np, torch
torch.set_num_threads(1)
from benchmarks.planning import random_models, ACT_DIM, OBS_DIM
from core.safety.interceptor import Interceptor, InterceptorConfig
dynamics, blocker, actor, unsafe = random_models("cpu")
state, noise = unsafe[3], np.array([0.4, -0.7], dtype=np.float32)
t0 = time.perf_counter()
compiled = Interceptor(dynamics, blocker, unsafe, InterceptorConfig(lookahead_steps=10, compile_check=True))
compiled.check(state, actor, noise=noise)
print(f"first compiled check (build or load): {time.perf_counter() - t0:.2f} s")
eager = Interceptor(dynamics, blocker, unsafe, InterceptorConfig(lookahead_steps=10))
for rnd in range(5):
    for name, it in (("eager", eager), ("compiled", compiled)):
        t = time.perf_counter()
        for _ in range(200):
            it.check(state, actor, noise=noise)
        print(rnd, name, f"{(time.perf_counter() - t) / 200 * 1e3:.3f} ms")
