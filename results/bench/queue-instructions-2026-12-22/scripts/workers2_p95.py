"""The bench's ``--workers 2`` figure on PostgreSQL alone, for alternated A/Bs of two trees:

    cd TREE && PYTHONPATH=TREE python workers2_p95.py [ROUNDS]

A fresh database on $MBHI_TEST_POSTGRES_URL's server, the bench's project (40 episodes of 300 steps)
and eight overseers, ``mbhi serve --workers 2 --no-view`` on it, ROUNDS rounds (default 60) of the eight
overseers' queue-and-label pairs (``server.bench_overseers.queue_latencies``, as ``mbhi bench``). Prints
one JSON line: the tree, the p95 and median of the queue requests (ms).
"""
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

import server.bench as bench
from server.bench_overseers import queue_latencies
from server.db import Database
from server.throwaway_postgres import create_database, drop_database

rounds = int(sys.argv[1]) if len(sys.argv) > 1 else 60
server = os.environ["MBHI_TEST_POSTGRES_URL"]
url = create_database(server, prefix="mbhi_w2")
try:
    database = Database(url)
    database.upgrade()
    project_id = bench.seed_project(database, 40, 300)
    tokens = bench._tokens(database, [f"o{i}" for i in range(8)], "overseer")
    database.dispose()
    with tempfile.TemporaryDirectory() as tmp, bench.serving_workers(url, Path(tmp) / "data", workers=2) as base_url:
        latencies = 1000 * np.array(queue_latencies(base_url, project_id, tokens, rounds))
finally:
    drop_database(server, url)
print(json.dumps({"code": os.getcwd(), "rounds": rounds, "p95_ms": round(float(np.percentile(latencies, 95)), 1),
                  "median_ms": round(float(np.median(latencies)), 1)}))
