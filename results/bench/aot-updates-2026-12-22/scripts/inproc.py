"""In one process, interleaved: the cpu-preset step with the updates as torch.compile programs (the code
before) and as AOTInductor programs (now). Medians, ms a step."""
import json, sys, tempfile, time
from pathlib import Path
import torch
import benchmarks.training as bench
from core.compiled_update import CompiledUpdate
torch.set_num_threads(1)
env_id, algo = sys.argv[1], sys.argv[2]
rounds = int(sys.argv[3]) if len(sys.argv) > 3 else 8
bench.ENV_ID = env_id
out = {"env": env_id, "algo": algo}
with tempfile.TemporaryDirectory() as tmp:
    blocker = bench._random_blocker(Path(tmp) / "blocker.pt", hidden=128, n_layers=4)
    steppers = {}
    for name in ("torch_compile", "aoti"):
        s = bench._Stepper(algo, "cpu", blocker, Path(tmp) / name, compile_update=True, compile_check=algo == "mbhi")
        if name == "torch_compile":
            for owner in (s.agent.dynamics, s.agent.learner):
                if owner is not None:
                    owner._step = CompiledUpdate(owner._functional_step, owner._eager_step, "x")
        start = time.perf_counter()
        s.time_steps(3)
        out[f"first steps s {name}"] = round(time.perf_counter() - start, 1)
        steppers[name] = s
    medians = bench._interleaved_medians(steppers, rounds=rounds, steps_per_round=60)
    out.update({name: round(1e3 * v, 3) for name, v in medians.items()})
print(json.dumps(out))
