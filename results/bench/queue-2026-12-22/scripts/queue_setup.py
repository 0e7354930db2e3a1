"""What the session's queue scripts share: the bench's project and eight overseers on SQLite or a
throwaway PostgreSQL, and one timed phase of the bench's queue loop against a served app."""
import contextlib
import tempfile
import time
from pathlib import Path

import numpy as np

import benchmarks.server as bench
from server.app import create_app
from benchmarks.overseers import queue_latencies
from server.db import Database


@contextlib.contextmanager
def bench_app(backend: str):
    """``(app, project_id, tokens)`` on ``backend`` ("pg" or "sqlite"), as ``mbhi bench`` seeds it."""
    with contextlib.ExitStack() as stack:
        url = (stack.enter_context(bench.postgres_database()) if backend == "pg"
               else "sqlite:///" + str(Path(tempfile.mkdtemp()) / "bench.db"))
        database = Database(url)
        database.upgrade()
        stack.callback(database.dispose)
        app = create_app(database, Path(tempfile.mkdtemp()) / "data", upgrade=False)
        yield app, bench.seed_project(database, 40, 300), bench.overseer_tokens(database, [f"o{i}" for i in range(8)], "overseer")


def timed_phase(url: str, project_id: int, tokens: list[str], rounds: int, on_ready=None) -> dict:
    """One warm-up round, then ``rounds`` rounds of the 8 overseers in their own process; ``on_ready()``
    is called between them. The queue's p95 and p50 and this process's CPU a queue-and-label pair."""
    bench.in_own_process(queue_latencies, url, project_id, tokens, 1, 0)
    if on_ready is not None:
        on_ready()
    start = time.process_time()
    latencies = bench.in_own_process(queue_latencies, url, project_id, tokens, rounds, 0)
    cpu = time.process_time() - start
    return {"p95_ms": bench.p95_ms(latencies), "p50_ms": round(1000 * float(np.median(latencies)), 1),
            "api_ms_pair": round(1000 * cpu / (len(tokens) * rounds), 2)}
