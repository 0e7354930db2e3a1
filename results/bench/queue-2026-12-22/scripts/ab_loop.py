"""A/B: uvicorn on asyncio + h11 against uvloop + httptools (`pip install uvloop httptools` first), one
database, alternated rounds: `python ab_loop.py pg|sqlite ROUNDS REPS`."""
import functools
import json
import sys

import uvicorn

import benchmarks.server as bench
from queue_setup import bench_app, timed_phase

STACKS = {"asyncio-h11": dict(loop="asyncio", http="h11"), "uvloop-httptools": dict(loop="uvloop", http="httptools")}


def main() -> None:
    backend, rounds, reps = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    config = uvicorn.Config
    with bench_app(backend) as (app, project_id, tokens):
        for rep in range(reps):
            for variant, options in STACKS.items():
                bench.uvicorn.Config = functools.partial(config, **options)  # what running_server builds
                with bench.running_server(app) as url:
                    figures = timed_phase(url, project_id, tokens, rounds)
                print(json.dumps({"backend": backend, "rep": rep, "variant": variant, **figures}), flush=True)


if __name__ == "__main__":
    main()
