"""In-process server (pinned, as landed), 8 overseers: the cyclic GC's pauses during the phase."""
import gc, sys, time, tempfile, json
from pathlib import Path
import numpy as np
from server.app import create_app
from server.db import Database
from benchmarks.server import seed_project, overseer_tokens, in_own_process, p95_ms, running_server
from benchmarks.overseers import queue_latencies

pauses = []; t = {}
def cb(phase, info):
    if phase == "start": t["s"] = time.perf_counter()
    else: pauses.append((info["generation"], time.perf_counter() - t["s"]))

def main():
    freeze = sys.argv[1] == "freeze"
    tmp = Path(tempfile.mkdtemp())
    database = Database(f"sqlite:///{tmp/'bench.db'}"); database.upgrade()
    app = create_app(database, tmp / "data")
    project_id = seed_project(database, 40, 300)
    tokens = overseer_tokens(database, [f"o{i}" for i in range(8)], "overseer")
    with running_server(app) as url:
        in_own_process(queue_latencies, url, project_id, tokens, 1)
        if freeze: gc.collect(); gc.freeze()
        gc.callbacks.append(cb)
        t0 = time.perf_counter(); c0 = time.process_time()
        lat = in_own_process(queue_latencies, url, project_id, tokens, 60, 0)
        wall = time.perf_counter() - t0; c1 = time.process_time()
        gc.callbacks.remove(cb)
    by = {g: [p for gg, p in pauses if gg == g] for g in (0, 1, 2)}
    print(json.dumps({"p95_ms": p95_ms(lat), "p50_ms": round(1000*float(np.median(lat)),1), "cpu_ms_pair": round(1000*(c1-c0)/480, 2),
        "gc": {g: [len(v), round(1000*sum(v), 1), round(1000*max(v), 2) if v else 0] for g, v in by.items()}, "wall_s": round(wall, 1), "frozen": gc.get_freeze_count()}))

if __name__ == "__main__":
    main()
