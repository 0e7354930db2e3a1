"""The bench's queue loop against an in-process server (pinned, as `mbhi serve`), long enough to profile:
one warm-up round, then ROUNDS rounds of the 8 overseers in their own process; while those run, the file
READY holds the server process's id.

    python pg_prof.py pg 150 /tmp/ready &
    while [ ! -f /tmp/ready ]; do sleep 0.5; done
    py-spy record --pid $(cat /tmp/ready) --gil --rate 500 -d 25 --nonblocking --format raw -o api.raw
"""
import json
import os
import sys
from pathlib import Path

import benchmarks.server as bench
from queue_setup import bench_app, timed_phase


def main() -> None:
    backend, rounds, ready = sys.argv[1], int(sys.argv[2]), Path(sys.argv[3])
    with bench_app(backend) as (app, project_id, tokens), bench.running_server(app) as url:
        try:
            figures = timed_phase(url, project_id, tokens, rounds, on_ready=lambda: ready.write_text(str(os.getpid())))
        finally:
            ready.unlink(missing_ok=True)
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
