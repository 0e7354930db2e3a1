"""Throwaway: where a compiled cpu-preset Grad+CEM plan's time goes (one thread)."""
import time, statistics, warnings
import torch
warnings.filterwarnings("ignore")
torch.set_num_threads(1)
from core.config import HyperParams, preset_values
from benchmarks.planning import random_models
from core.safety.interceptor import Interceptor, InterceptorConfig
from core.planning import plan_program, mpc

dyn, blk, actor, unsafe = random_models("cpu")
hp = HyperParams(**preset_values("cpu", "mbhi/PuckWorld-L-v0", "mbhi"))
res = {}
for comp in (False, True):
    cfg = InterceptorConfig.from_hyperparams(hp, compile_plan=comp)
    it = Interceptor(dyn, blk, unsafe, cfg)
    it.plan(unsafe[0]); it.plan(unsafe[0])
    # wrap program calls
    acc = {"value": [0.0, 0], "gradient": [0.0, 0]}
    if comp:
        prog = next(iter(it._plan_programs.values()))
        for name in ("_value", "_gradient"):
            f = getattr(prog, name)
            def timed(*a, _f=f, _n=name.strip("_")):
                t = time.perf_counter(); r = _f(*a); acc[_n][0] += time.perf_counter() - t; acc[_n][1] += 1; return r
            setattr(prog, name, timed)
    orig_opt = it._optimizer.optimize
    opt_t = [0.0]
    def opt(*a, **k):
        t = time.perf_counter(); r = orig_opt(*a, **k); opt_t[0] += time.perf_counter() - t; return r
    it._optimizer.optimize = opt
    n = 10
    t = time.perf_counter()
    for _ in range(n):
        it.plan(unsafe[0])
    total = (time.perf_counter() - t) / n * 1e3
    print("compiled" if comp else "eager", f"plan {total:.1f} ms; optimize {opt_t[0]/n*1e3:.1f} ms;",
          {k: (round(v[0] / n * 1e3, 1), v[1] // n) for k, v in acc.items()})
