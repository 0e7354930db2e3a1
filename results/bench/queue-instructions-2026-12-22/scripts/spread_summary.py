"""The bench's queue figures of ``spread/`` (``ab_spread.sh``), base against upsert: each figure's 12
values in slot order, their median, and the median of the slot-by-slot differences (upsert - base).

    python spread_summary.py [FOLDER]      # FOLDER: the spread's records, ../spread by default
"""
import json
import statistics
import sys
from pathlib import Path

FIGURES = {
    "SQLite p95, one process": "queue_p95_ms_8_overseers",
    "SQLite p95, --workers 2": "queue_p95_ms_8_overseers_workers2",
    "SQLite API CPU a pair": "queue_server_cpu_ms_per_pair",
    "PostgreSQL p95, one process": "queue_p95_ms_8_overseers_postgresql",
    "PostgreSQL p95, --workers 2": "queue_p95_ms_8_overseers_workers2_postgresql",
    "PostgreSQL API CPU a pair": "queue_server_cpu_ms_per_pair_postgresql",
    "PostgreSQL batched labels/s": "labels_per_s_batched_postgresql",
}
folder = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parent.parent / "spread"
slots = sorted(int(p.stem.rsplit("-", 1)[1]) for p in folder.glob("bench-server-base-*.json"))
runs = {code: [json.loads((folder / f"bench-server-{code}-{i}.json").read_text()) for i in slots] for code in ("base", "upsert")}
for name, key in FIGURES.items():
    base, upsert = ([run[key] for run in runs[code]] for code in ("base", "upsert"))
    differences = [u - b for u, b in zip(upsert, base)]
    print(f"{name}: base {base} (median {statistics.median(base):g}); upsert {upsert} "
          f"(median {statistics.median(upsert):g}); median difference {statistics.median(differences):+.2f}")
