import time, warnings, torch
warnings.filterwarnings("ignore")
torch.set_num_threads(1)
import torch._inductor.config as icfg
icfg.cpp.enable_kernel_profile = True
from core.config import HyperParams, preset_values
from benchmarks.planning import random_models
from core.safety.interceptor import Interceptor, InterceptorConfig
from core.settings import project
dyn, blk, actor, unsafe = random_models("cpu")
hp = HyperParams(**preset_values("cpu", "mbhi/PuckWorld-L-v0", "mbhi"))
it = Interceptor(dyn, blk, unsafe, project(InterceptorConfig, hp, compile_check=False, compile_plan=True))
it.plan(unsafe[0]); it.plan(unsafe[0])
with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
    for _ in range(3):
        it.plan(unsafe[0])
print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=40))
