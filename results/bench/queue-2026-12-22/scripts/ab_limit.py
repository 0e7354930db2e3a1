"""A/B: the labelling loop's worker threads limited to k at once (an anyio CapacityLimiter) against
starlette's default pool, one database, alternated rounds: `python ab_limit.py pg|sqlite ROUNDS REPS
d,1,2,4` (d: the default pool)."""
import json
import sys

import anyio
from fastapi import Response

import server.api.one_thread as one_thread
import benchmarks.server as bench
from queue_setup import bench_app, timed_phase
from server.auth import authorise

LIMITER: dict = {"now": None}  # None: starlette's default pool


async def limited_call(self, database, credentials, work):
    """``OneThread.__call__`` with the worker thread taken under ``LIMITER["now"]``."""
    def run():
        with database.session() as session:
            result = work(session, authorise(session, credentials, *self._roles))
        return self._json(result)

    limiter = LIMITER["now"]
    body = await (one_thread.run_in_threadpool(run) if limiter is None else anyio.to_thread.run_sync(run, limiter=limiter))
    return Response(body, media_type="application/json")


def main() -> None:
    backend, rounds, reps = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    limits = [None if k == "d" else int(k) for k in sys.argv[4].split(",")]
    one_thread.OneThread.__call__ = limited_call
    with bench_app(backend) as (app, project_id, tokens):
        for rep in range(reps):
            for k in limits:
                LIMITER["now"] = None if k is None else anyio.CapacityLimiter(k)
                with bench.running_server(app) as url:
                    figures = timed_phase(url, project_id, tokens, rounds)
                print(json.dumps({"backend": backend, "rep": rep, "k": k or "default", **figures}), flush=True)


if __name__ == "__main__":
    main()
