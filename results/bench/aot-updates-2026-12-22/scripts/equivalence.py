"""cpu-preset sizes: 30 updates of eager, torch.compile and AOTInductor learners from one init on the same
batches; the largest relative difference of every state tensor and of the losses against eager."""
import torch, warnings
exec(open(__file__.replace("equivalence.py", "cpu_preset_learners.py")).read().split("variants =")[0])
from core.compiled_update import CompiledUpdate
def make_kind(kind):
    torch.manual_seed(0)
    from core.models.dynamics import DynamicsEnsemble
    from core.learning.steve import SteveLearner
    hp2 = hp.model_copy(update={"compile_update": kind != "eager"})
    d = DynamicsEnsemble.from_hyperparams(6, 2, hp2)
    l = SteveLearner(6, 2, n_q=hp.n_q, hidden=hp.hidden, n_layers=hp.n_layers, lr=hp.lr, gamma=hp.gamma, tau=hp.tau,
                     horizon=hp.steve_horizon, action_l2=hp.action_l2, compile_update=kind != "eager")
    if kind == "torch_compile":
        for o in (d, l): o._step = CompiledUpdate(o._functional_step, o._eager_step, "x")
    return d, l
data = [batch() for _ in range(30)]
runs = {}
for kind in ("eager", "torch_compile", "aoti"):
    d, l = make_kind(kind)
    stats = []
    for b in data:
        stats.append({**d.update(b), **l.update(b, b["r"], d)})
    state = {**{f"l.{k}": v for k, v in l.state_dict().items()}, **{f"d.{k}": v for k, v in d.state_dict().items()}}
    for name, opt in (("q", l.q_optimizer), ("a", l.actor_optimizer), ("d", d.optimizer)):
        for i, st in opt.state_dict()["state"].items():
            state.update({f"{name}.{i}.{k}": v for k, v in st.items()})
    runs[kind] = (stats, state)
ref_stats, ref_state = runs["eager"]
for kind in ("torch_compile", "aoti"):
    stats, state = runs[kind]
    worst = max(((k, ((state[k].float() - ref_state[k].float()).abs().max() / ref_state[k].float().abs().max().clamp_min(1e-12)).item()) for k in ref_state), key=lambda kv: kv[1])
    loss_worst = max(abs(s[k] - r[k]) / max(abs(r[k]), 1e-9) for s, r in zip(stats, ref_stats) for k in r)
    print(kind, "worst state rel diff", worst, "worst stat rel diff", round(loss_worst, 6))
    print("   last stats", {k: round(v, 5) for k, v in stats[-1].items()})
print("eager last", {k: round(v, 5) for k, v in ref_stats[-1].items()})
a, b = runs["torch_compile"][1], runs["aoti"][1]
print("torch_compile == aoti bitwise:", all(torch.equal(a[k], b[k]) for k in a), "stats equal:", runs["torch_compile"][0] == runs["aoti"][0])
