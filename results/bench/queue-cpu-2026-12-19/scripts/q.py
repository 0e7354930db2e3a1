"""Throwaway: queue p95 of 8 overseers against `mbhi serve` (1 process) on SQLite; server CPU per pair."""
import sys, time, tempfile, json, os
from pathlib import Path
sys.path.insert(0, os.getcwd())
from benchmarks.overseers import queue_latencies
from benchmarks.server import seed_project, overseer_tokens, in_own_process, p95_ms
from server.db import Database
from benchmarks.cli_server import start_cli_server

def cpu(pid):
    f = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")

def threads_cpu(pid):
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            raw = open(f"/proc/{pid}/task/{tid}/stat").read()
        except OSError:
            continue
        name = raw.split("(",1)[1].rsplit(")",1)[0]
        f = raw.rsplit(")", 1)[1].split()
        out[tid] = (name, (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK"))
    return out

def main():
    rounds = int(sys.argv[1]) if len(sys.argv) > 1 else 20
    extra = sys.argv[2:]
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{tmp}/b.db"
        db = Database(url); db.upgrade()
        pid_ = seed_project(db, 40, 300)
        toks = overseer_tokens(db, [f"o{i}" for i in range(8)], "overseer")
        db.dispose()
        proc, api = start_cli_server(url, Path(tmp) / "data", Path(tmp) / "log", "--no-view", *extra)
        try:
            in_own_process(queue_latencies, api, pid_, toks, 2)  # warm
            tc0 = threads_cpu(proc.pid); c0 = cpu(proc.pid); t0 = time.perf_counter()
            import concurrent.futures, multiprocessing
            sys.path.insert(0, os.path.dirname(os.path.abspath(__file__))); import ov
            with concurrent.futures.ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
                lat, lab, ccpu, wall = pool.submit(ov.lat2, api, pid_, toks[:int(os.environ.get("N", 8))], rounds).result()
            c1 = cpu(proc.pid); t1 = time.perf_counter(); tc1 = threads_cpu(proc.pid)
            main_tid = str(proc.pid)
            mainc = tc1[main_tid][1] - tc0[main_tid][1]
            others = sum(v[1] - tc0.get(k, (0, 0))[1] for k, v in tc1.items() if k != main_tid)
            print("event loop ms/pair", round(1000*mainc/(int(os.environ.get('N',8))*(rounds+1)),2), "other threads", round(1000*others/(int(os.environ.get('N',8))*(rounds+1)),2))
            pairs = int(os.environ.get("N", 8)) * (rounds + 1)
            print(json.dumps({"p95_ms": p95_ms(lat), "p50_ms": round(1000*sorted(lat)[len(lat)//2],1),
                              "server_cpu_ms_per_pair": round(1000 * (c1 - c0) / pairs, 2),
                              "label_p50_ms": round(1000*sorted(lab)[len(lab)//2],1), "label_p95_ms": p95_ms(lab), "client_cpu_ms_per_pair": round(1000*ccpu/pairs,2), "wall_ms_per_pair": round(1000 * wall / pairs, 2), "server_busy": round((c1 - c0) / wall, 2)}))
            if os.environ.get("PYSPY"):
                import subprocess
                sp = subprocess.Popen(["py-spy", "record", "-p", str(proc.pid), "-o", os.environ["PYSPY"], "-f", "raw", "-r", "200", "--threads", "-d", "5"])
                time.sleep(1); in_own_process(queue_latencies, api, pid_, toks, rounds); sp.wait()
        finally:
            proc.terminate(); proc.wait()

if __name__ == '__main__':
    main()
