"""Seed a db, start mbhi serve --no-view, run 8 overseers for R rounds; p95, server CPU/pair (user, sys), faults."""
import os, sys, time, subprocess, tempfile, json
from pathlib import Path
import numpy as np
from server.db import Database
from benchmarks.server import seed_project, overseer_tokens, in_own_process, p95_ms
from benchmarks.overseers import queue_latencies
from benchmarks.cli_server import start_cli_server


def stat(pid):
    f = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    tick = os.sysconf("SC_CLK_TCK")
    return int(f[11]) / tick, int(f[12]) / tick, int(f[7])


def main():
    rounds = int(sys.argv[1]) if len(sys.argv) > 1 else 20
    spy = sys.argv[2] if len(sys.argv) > 2 else ""
    tmp = Path(tempfile.mkdtemp())
    db_url = os.environ.get("DBURL") or f"sqlite:///{tmp/'bench.db'}"
    database = Database(db_url)
    process, url = start_cli_server(db_url, tmp / "data", tmp / "serve.log", "--no-view", *os.environ.get("SERVE_ARGS", "").split())
    try:
        pid = process.pid
        project_id = seed_project(database, 40, 300)
        tokens = overseer_tokens(database, [f"o{i}" for i in range(8)], "overseer")
        in_own_process(queue_latencies, url, project_id, tokens, 1)  # warm
        spyproc = None
        if spy:
            spyproc = subprocess.Popen(["py-spy", "record", "-p", str(pid), "-o", spy, "-f", "raw", "-r", "200", "--threads", "--idle"],
                                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            time.sleep(1)
        pin = os.environ.get("PIN")
        if pin:
            kids = [int(k) for k in open(f"/proc/{pid}/task/{pid}/children").read().split()]
            for i, kid in enumerate(kids):
                for tid in os.listdir(f"/proc/{kid}/task"):
                    os.sched_setaffinity(int(tid), {i % 2})
            for tid in os.listdir(f"/proc/{pid}/task"):
                os.sched_setaffinity(int(tid), {int(pin.split(",")[0])}) if pin.split(",")[0] else None; (None)
        kids = [int(k) for k in open(f'/proc/{pid}/task/{pid}/children').read().split()]
        u0, s0, f0 = stat(pid)
        k0 = [stat(k) for k in kids]
        t0 = time.perf_counter()
        from clientwrap import timed
        lat, client_cpu, client_wall = in_own_process(timed, url, project_id, tokens, rounds, 0)
        wall = time.perf_counter() - t0
        u1, s1, f1 = stat(pid)
        k1 = [stat(k) for k in kids]
        u1 += sum(a[0] - b[0] for a, b in zip(k1, k0)); s1 += sum(a[1] - b[1] for a, b in zip(k1, k0))
        if spyproc:
            spyproc.send_signal(2); spyproc.wait()
        n = 8 * rounds
        print(json.dumps({"p95_ms": p95_ms(lat), "p50_ms": round(1000 * float(np.median(lat)), 1),
                          "cpu_ms_per_pair": round(1000 * (u1 + s1 - u0 - s0) / n, 2), "user_ms": round(1000 * (u1 - u0) / n, 2),
                          "sys_ms": round(1000 * (s1 - s0) / n, 2), "minflt_per_pair": round((f1 - f0) / n, 1),
                          "busy_cores": round((u1 + s1 - u0 - s0) / wall, 2), "client_busy": round(client_cpu / client_wall, 2), "client_ms_per_pair": round(1000 * client_cpu / n, 2), "server_busy_in_client_wall": round((u1 + s1 - u0 - s0) / client_wall, 2)}))
    finally:
        process.terminate(); process.wait()


if __name__ == "__main__":
    main()
