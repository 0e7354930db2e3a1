"""The cpu-preset dynamics and STEVE update programs built with inductor's defaults (aten bmm) and with
its C++ GEMM templates (max_autotune; backends the first argument, default CPP), timed interleaved in one
process. NOEPI=1: without epilogue fusion (with it the build fails); RAISE=1: a failed build raises.

    NOEPI=1 RAISE=1 OMP_NUM_THREADS=1 python results/bench/aot-updates-2026-12-22/scripts/cpu_preset_learners.py CPP,ATEN
"""
import json, sys, time, traceback, statistics
import torch
from core.config import TrainConfig
from core.models.dynamics import DynamicsEnsemble
from core.learning.steve import SteveLearner
from core.compiled_update import AheadOfTimeUpdate
torch.set_num_threads(1)
import os
if os.environ.get("RAISE"):  # a failed build raises instead of falling back
    AheadOfTimeUpdate.__call__ = lambda self, *a: self._run(*a)
hp = TrainConfig(env_id="mbhi/PuckWorld-H-v0", algo="steve", steps=30000, out_dir="/tmp/x").agent_hyperparams()
B = hp.batch_size
g = torch.Generator().manual_seed(0)
def batch():
    return dict(s=torch.randn(B, 6, generator=g), a=torch.rand(B, 2, generator=g) * 2 - 1, s_next=torch.randn(B, 6, generator=g),
                r=torch.randn(B, generator=g), d=torch.rand(B, generator=g) < 0.05, w=torch.rand(B, generator=g) + 0.5,
                model=torch.ones(B, dtype=torch.bool))
def make():
    torch.manual_seed(0)
    d = DynamicsEnsemble.from_hyperparams(6, 2, hp)
    l = SteveLearner(6, 2, n_q=hp.n_q, hidden=hp.hidden, n_layers=hp.n_layers, lr=hp.lr, gamma=hp.gamma, tau=hp.tau,
                     horizon=hp.steve_horizon, action_l2=hp.action_l2, compile_update=True)
    return d, l
variants = {"aten": {}, "cpp_gemm": dict(max_autotune=True, max_autotune_gemm_backends=sys.argv[1] if len(sys.argv) > 1 else "CPP",
                                          **({"epilogue_fusion": False} if os.environ.get("NOEPI") else {}))}
pairs = {}
out = {}
for name, patch in variants.items():
    d, l = make()
    b = batch()
    t0 = time.perf_counter()
    with torch._inductor.config.patch(patch):
        try:
            d.update(b); l.update(b, b["r"], d)
        except Exception:
            traceback.print_exc()
    out[f"build s {name}"] = round(time.perf_counter() - t0, 1)
    out[f"compiled {name}"] = [d._step.compiled, l._step.compiled]
    pairs[name] = (d, l)
data = [batch() for _ in range(20)]
times = {f"{n} {part}": [] for n in pairs for part in ("dynamics", "steve")}
for _ in range(15):
    for n, (d, l) in pairs.items():
        t0 = time.perf_counter()
        for b in data: d.update(b)
        t1 = time.perf_counter()
        for b in data: l.update(b, b["r"], d)
        t2 = time.perf_counter()
        times[f"{n} dynamics"].append((t1 - t0) / len(data)); times[f"{n} steve"].append((t2 - t1) / len(data))
out.update({k: round(1e3 * statistics.median(v), 3) for k, v in times.items()})
print(json.dumps(out))
