import sys, time, tempfile, os
sys.path.insert(0, os.getcwd())
from pathlib import Path
from server.db import Database
from server.schemas import ProjectCreate
from server.run_schemas import SweepLaunch
from server.services import projects, sweeps
t = Path(tempfile.mkdtemp()); db = Database(f"sqlite:///{t}/x.db"); db.upgrade()
with db.session() as s:
    pid = projects.create_project(s, None, ProjectCreate(name="p", env_id="mbhi/PuckWorld-L-v0")).id
body = SweepLaunch(algos=["ppo"], seeds=list(range(500)))
for _ in range(2):
    t0 = time.perf_counter()
    with db.session() as s:
        d = sweeps.launch_sweep(s, None, pid, body, t / "data")
    print("500-run sweep launched in", round(time.perf_counter() - t0, 2), "s;", len(d.runs), "runs; code", d.runs[0].model_dump().get("code_version", "?") if hasattr(d.runs[0], "model_dump") else "")
