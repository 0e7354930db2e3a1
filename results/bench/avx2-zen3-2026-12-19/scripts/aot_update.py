"""Throwaway: the two update programs through AOTInductor (no Dynamo guards, no Python wrapper) vs torch.compile."""
import os, sys, tempfile, time, statistics, warnings
from pathlib import Path
import torch
from torch import nn
from torch.utils import _pytree as pytree
warnings.filterwarnings("ignore")
torch.set_num_threads(1)
from benchmarks.training import _Stepper, _random_blocker
from core.safety.ahead_of_time import TensorSlots
from core.compiled_update import adam_state

class AOT:
    """function(states, *rest): states' param lists alias module params; module slots get the same placeholders."""
    def __init__(self, function, modules, args, n_states):
        slots = TensorSlots(modules)
        self.keys = [(h, k) for h in slots._holders for k, t in h.items() if t is not None]
        states = args[:n_states]
        owned = {id(p): (i, j) for i, st in enumerate(states) for j, p in enumerate(st[0])}
        # module slots not owned by a state: own inputs
        self.free = [(h, k) for h, k in self.keys if id(h[k].detach()) not in owned and not any(h[k] is q for st in states for q in st[0])]
        def is_owned(t):
            return any(t is q or (t.data_ptr() == q.data_ptr() and t.shape == q.shape) for st in states for q in st[0])
        self.owned_keys = []
        for h, k in self.keys:
            t = h[k]
            for i, st in enumerate(states):
                for j, q in enumerate(st[0]):
                    if t.data_ptr() == q.data_ptr() and t.shape == q.shape:
                        self.owned_keys.append((h, k, i, j))
        owned_set = {(id(h), k) for h, k, _, _ in self.owned_keys}
        self.free = [(h, k) for h, k in self.keys if (id(h), k) not in owned_set]
        me = self
        class Traced(nn.Module):
            def forward(self, free, args):
                held = {(id(h), k): h[k] for h, k in me.keys}
                for (h, k), t in zip(me.free, free):
                    h[k] = t
                for h, k, i, j in me.owned_keys:
                    h[k] = args[i][0][j]
                try:
                    return function(*args)
                finally:
                    for h, k in me.keys:
                        h[k] = held[(id(h), k)]
        t = time.time()
        ep = torch.export.export(Traced(), ([h[k] for h, k in self.free], tuple(args)), strict=True)
        folder = tempfile.mkdtemp()
        pkg = torch._inductor.aoti_compile_and_package(ep, package_path=str(Path(folder) / "p.pt2"))
        self.loader = torch._inductor.aoti_load_package(pkg).loader
        self.out_spec = ep.call_spec.out_spec
        print(f"compiled in {time.time()-t:.0f}s", flush=True)
    def __call__(self, *args):
        flat, _ = pytree.tree_flatten(([h[k] for h, k in self.free], args))
        out = self.loader.run(flat)
        return pytree.tree_unflatten(out, self.out_spec)

def make(aot):
    folder = Path(tempfile.mkdtemp())
    blocker = _random_blocker(folder / "b.pt", 64, 2)
    st = _Stepper("mbhi", "cpu", blocker, folder / "run", compile_update=True)
    if aot:
        ag = st.agent
        dyn, learner = ag.dynamics, ag.learner
        batch = ag.replay.sample(ag.hp.batch_size, ag.device)
        from core.models.normalizer import Normalizer
        for mod in [*dyn.modules(), *learner.modules()]:
            if isinstance(mod, Normalizer) and mod.count.dim() == 0:
                mod._buffers["count"] = mod.count.reshape(1).clone()
        f_dyn = AOT(dyn._functional_step, [dyn], (adam_state(dyn.optimizer), batch), 1)
        dyn._step = lambda state, batch: f_dyn(state, batch)
        rew = batch["r"].clone()
        f_st = AOT(lambda qs, acs, s, a, sn, d, w, r: learner._functional_step(qs, acs, s, a, sn, d, w, r, dyn),
                   [learner, dyn], (adam_state(learner.q_optimizer), adam_state(learner.actor_optimizer),
                                    batch["s"], batch["a"], batch["s_next"], batch["d"], batch["w"], rew), 2)
        learner._step = lambda qs, acs, s, a, sn, d, w, r, dynamics: f_st(qs, acs, s, a, sn, d, w, r)
    return st

steppers = {"compile": make(False), "aot": make(True)}
for s in steppers.values():
    s.time_steps(3)
times = {k: [] for k in steppers}
for _ in range(int(sys.argv[1]) if len(sys.argv) > 1 else 8):
    for k, s in steppers.items():
        times[k].append(s.time_steps(60) * 1e3)
for k, v in times.items():
    print(k, f"median {statistics.median(v):.2f} ms", [round(x, 2) for x in v])
print("ratio compile/aot", statistics.median([a / b for a, b in zip(times["compile"], times["aot"])]))
