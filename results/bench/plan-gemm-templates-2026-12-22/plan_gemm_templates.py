"""The cpu-preset Grad+CEM plan (PuckWorld-L's sizes, `random_models("cpu")`, one thread) compiled with
inductor's defaults or with its C++ GEMM templates (`max_autotune`, CPP backend, no epilogue fusion), each
against the eager plan in the same process, 7 interleaved rounds of 3 plans, medians (ms). One process
per variant, each with its own inductor cache (a second run of a variant loads its programs):

    for v in default cpp_gemm default cpp_gemm; do
        TORCHINDUCTOR_CACHE_DIR=/tmp/ind_$v python plan_gemm_templates.py $v; done
"""
import time, statistics, sys, json
import torch
import torch._inductor.config as ic
from benchmarks.planning import random_models
from core.config import HyperParams, preset_values
from core.safety.interceptor import Interceptor, InterceptorConfig
from core.settings import project
torch.set_num_threads(1)
variant = sys.argv[1]
patch = {"default": {}, "cpp_gemm": dict(max_autotune=True, max_autotune_gemm_backends="CPP", epilogue_fusion=False)}[variant]
dynamics, blocker, actor, unsafe = random_models("cpu")
hp = HyperParams(**preset_values("cpu", "mbhi/PuckWorld-L-v0", "mbhi"))
eager = Interceptor(dynamics, blocker, unsafe, project(InterceptorConfig, hp, compile_check=False, compile_plan=False))
compiled = Interceptor(dynamics, blocker, unsafe, project(InterceptorConfig, hp, compile_check=False, compile_plan=True))
t = time.perf_counter()
with ic.patch(patch):
    compiled.plan(unsafe[0])
first = time.perf_counter() - t
eager.plan(unsafe[0])
times = {"eager": [], variant: []}
for r in range(7):
    for k, p in (("eager", eager), (variant, compiled)):
        t = time.perf_counter()
        for _ in range(3): p.plan(unsafe[0])
        times[k].append((time.perf_counter() - t) / 3 * 1e3)
med = {k: statistics.median(v) for k, v in times.items()}
print(json.dumps({"variant": variant, "first_plan_s": round(first, 1), **{k: round(v, 1) for k, v in med.items()},
                  "eager_over_compiled": round(med["eager"] / med[variant], 2)}), flush=True)
