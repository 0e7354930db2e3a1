"""The bench's ``--workers 2`` figure on PostgreSQL alone, for alternated A/Bs of two trees:

    cd TREE && PYTHONPATH=TREE python workers2_p95.py [ROUNDS]

A fresh database with the bench's project and eight overseers (``seeded.py``), ``mbhi serve --workers 2
--no-view`` on it, ROUNDS rounds (default 60) of the eight overseers' queue-and-label pairs
(``benchmarks.overseers.queue_latencies``, as ``mbhi bench``). Prints one JSON line: the tree, the
p95 and median of the queue requests (ms).
"""
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

import benchmarks.server as bench
from seeded import seeded_database
from benchmarks.overseers import queue_latencies

rounds = int(sys.argv[1]) if len(sys.argv) > 1 else 60
with seeded_database("pg") as (url, project_id, tokens), tempfile.TemporaryDirectory() as tmp:
    with bench.serving_workers(url, Path(tmp) / "data", workers=2) as base_url:
        latencies = 1000 * np.array(queue_latencies(base_url, project_id, tokens, rounds))
print(json.dumps({"code": os.getcwd(), "rounds": rounds, "p95_ms": round(float(np.percentile(latencies, 95)), 1),
                  "median_ms": round(float(np.median(latencies)), 1)}))
