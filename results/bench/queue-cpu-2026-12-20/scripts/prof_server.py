"""Throwaway: CPU profile (yappi, all threads) of the in-process server during the 8-overseer queue phase."""
import sys, os, tempfile, time
from pathlib import Path
sys.path.insert(0, os.getcwd())
import yappi
from benchmarks.overseers import queue_latencies
from benchmarks.server import seed_project, overseer_tokens, in_own_process, p95_ms, running_server
from server.app import create_app
from server.db import Database

def main():
    rounds = int(sys.argv[1]) if len(sys.argv) > 1 else 10
    with tempfile.TemporaryDirectory() as tmp:
        db = Database(f"sqlite:///{tmp}/b.db"); db.upgrade()
        pid = seed_project(db, 40, 300)
        toks = overseer_tokens(db, [f"o{i}" for i in range(8)], "overseer")
        app = create_app(db, Path(tmp) / "data")
        with running_server(app) as url:
            in_own_process(queue_latencies, url, pid, toks, 2)
            yappi.set_clock_type("cpu"); yappi.start(builtins=True)
            t0 = time.process_time()
            lat = in_own_process(queue_latencies, url, pid, toks, rounds)
            cpu = time.process_time() - t0
            yappi.stop()
        pairs = 8 * (rounds + 1)
        print("p95", p95_ms(lat), "server cpu ms/pair", round(1000 * cpu / pairs, 2))
        stats = yappi.get_func_stats()
        stats.sort("tsub")
        print("--- by own time (ms/pair)")
        for s in list(stats)[:45]:
            print(f"{1000*s.tsub/pairs:7.3f} {1000*s.ttot/pairs:7.3f} {s.ncall/pairs:7.1f}  {s.module.split('site-packages/')[-1]}:{s.lineno} {s.name}")
        stats.sort("ttot")
        print("--- by total time (ms/pair)")
        for s in list(stats)[:70]:
            print(f"{1000*s.ttot/pairs:7.3f} {s.ncall/pairs:7.1f}  {s.module.split('site-packages/')[-1]}:{s.lineno} {s.name}")
        db.dispose()

if __name__ == "__main__":
    main()
