"""One MBHI agent (cpu preset, PuckWorld-H, a random Blocker), copied: the copy's two training updates run
as the AOTInductor programs, the original's eagerly. Both then make the same updates on the same replay
(the replay's generator copied too): the largest relative differences, per update, of the dynamics'
batch disagreement (sigma^2 of Eq. 10), the shaped reward of Eq. 15 (lambda set to 0.3 so that Eq. 10's
term counts) and the losses. Equal up to float summation order is ~1e-6 at the first update, growing
slowly as the two drift; a systematic difference would show at the first.

    OMP_NUM_THREADS=1 python results/bench/aot-results-2026-12-22/scripts/agent_updates.py 200
"""
import copy, json, sys, tempfile
from pathlib import Path
import torch
import benchmarks.training as bench
from core.compiled_update import AheadOfTimeUpdate

torch.set_num_threads(1)
n = int(sys.argv[1]) if len(sys.argv) > 1 else 100
bench.ENV_ID = "mbhi/PuckWorld-H-v0"
with tempfile.TemporaryDirectory() as tmp:
    blocker = bench._random_blocker(Path(tmp) / "blocker.pt", hidden=128, n_layers=4)
    eager = bench._Stepper("mbhi", "cpu", blocker, Path(tmp) / "e", compile_update=False).agent
    compiled = copy.deepcopy(eager)
    for owner, name in ((compiled.dynamics, "dynamics update"), (compiled.learner, "STEVE update")):
        owner._step = AheadOfTimeUpdate(owner._functional_step, owner._eager_step, name, owner)
    for agent in (eager, compiled):
        agent.exploration.lam = 0.3

    def one_update(agent):
        batch = agent.replay.sample(agent.hp.batch_size, agent.device)
        stats = agent.dynamics.update(batch)
        reward = agent.exploration.shaped_reward(batch, agent.dynamics.batch_disagreement, batch["b"])
        stats.update(agent.learner.update(batch, reward, agent.dynamics))
        return stats, agent.dynamics.batch_disagreement.clone(), reward.clone()

    def rel(x, y):
        return float((x - y).abs().max() / y.abs().max().clamp_min(1e-12))

    rows = []
    for i in range(n):
        (sc, dc, rc), (se, de, re) = one_update(compiled), one_update(eager)
        rows.append({"disagreement": rel(dc, de), "shaped_reward": rel(rc, re),
                     "stats": max(abs(sc[k] - se[k]) / max(abs(se[k]), 1e-9) for k in se)})
    out = {"updates": n}
    for k in rows[0]:
        out[k] = {"first": f"{rows[0][k]:.1e}", "worst_first_10": f"{max(r[k] for r in rows[:10]):.1e}",
                  "worst": f"{max(r[k] for r in rows):.1e}"}
    out["mean_disagreement_ratio_compiled_over_eager_last"] = round(float(dc.mean() / de.mean()), 6)
    print(json.dumps(out, indent=1))
