"""In-process server (pinned) on a throwaway PostgreSQL, 8 overseers for 60 rounds: the CPU a pair of the
API process, of PostgreSQL's processes and of the overseers' process."""
import os, time, tempfile, json, sys
from pathlib import Path
import numpy as np
sys.path.insert(0, os.path.dirname(__file__))
from server.app import create_app
from server.db import Database
from benchmarks.server import seed_project, overseer_tokens, in_own_process, p95_ms, running_server, postgres_database

def pg_cpu():
    total = 0.0; tick = os.sysconf("SC_CLK_TCK")
    for pid in os.listdir("/proc"):
        if not pid.isdigit(): continue
        try:
            if open(f"/proc/{pid}/comm").read().strip() != "postgres": continue
            f = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
            total += (int(f[11]) + int(f[12]) + int(f[13]) + int(f[14])) / tick  # with reaped children's
        except OSError:
            continue
    return total

def main():
    from clientwrap import timed
    with postgres_database() as url:
        database = Database(url); database.upgrade()
        app = create_app(database, Path(tempfile.mkdtemp()) / "d", upgrade=False)
        project_id = seed_project(database, 40, 300)
        tokens = overseer_tokens(database, [f"o{i}" for i in range(8)], "overseer")
        prelabel = int(os.environ.get("PRELABEL", "0"))
        if prelabel:
            from server.services import users as users_service, labels as labels_service
            from sqlalchemy import select
            from server.models import Transition
            with database.session() as s:
                other = users_service.create_user(s, "labeller0", "overseer").user
                ids = list(s.scalars(select(Transition.id).where(Transition.project_id == project_id).order_by(Transition.id).limit(prelabel)))
                labels_service.put_labels(s, other, [(i, False) for i in ids])
        with running_server(app) as u:
            in_own_process(timed, u, project_id, tokens, 1, 0)
            p0, c0 = pg_cpu(), time.process_time()
            lat, client_cpu, wall = in_own_process(timed, u, project_id, tokens, 60, 0)
            p1, c1 = pg_cpu(), time.process_time()
        n = 480
        print(json.dumps({"p95_ms": p95_ms(lat), "p50_ms": round(1000 * float(np.median(lat)), 1),
                          "api_ms_pair": round(1000 * (c1 - c0) / n, 2), "postgres_ms_pair": round(1000 * (p1 - p0) / n, 2),
                          "overseers_ms_pair": round(1000 * client_cpu / n, 2), "machine_busy_cores": round(((c1 - c0) + (p1 - p0) + client_cpu) / wall, 2)}))
        database.dispose()

if __name__ == "__main__":
    main()
