"""Throughput of the REST service, measured through real HTTP (uvicorn on loopback), on SQLite and PostgreSQL.

``figures()`` returns, for a real SQLite file, ``labels_per_s_single`` (one overseer, one ``PUT`` per
label), ``labels_per_s_batched`` (one overseer, ``POST /api/labels`` with 100 labels each) and
``queue_p95_ms_8_overseers`` (the 95th percentile latency of ``POST /queue`` while eight overseers
work the queue at once, each labelling what it was given, from a process of their own:
``benchmarks.overseers``, after one warm-up round), ``queue_server_cpu_ms_per_pair`` (the server's CPU
time, every thread of its process, per queue-and-label pair in that phase, warm-up included; a
database server's own processes are not in it) and ``queue_pair_cpu_over_floor`` (that over the CPU
of a request of the index page, no token and no database, measured in the same run: how many bare
requests a pair costs, a ratio meant for comparing machines, which milliseconds are not), and
``queue_p95_ms_8_overseers_workers2``, the same p95 against ``mbhi serve --workers 2`` (two API processes
on the one database, started as a user starts them, in a process of its own); then the same six with
the suffix
``_postgresql`` on a fresh database of a PostgreSQL server: ``$MBHI_TEST_POSTGRES_URL``'s, else a
throwaway one where PostgreSQL's programs are installed, else ``postgresql_skipped`` says why. Every
loop is bounded.
"""

from __future__ import annotations

import concurrent.futures
import multiprocessing
import os
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import TypeVar

import httpx
import numpy as np
import uvicorn

from benchmarks.cli_server import start_cli_server
from benchmarks.overseers import WARMUP_ROUNDS, floor_requests, queue_latencies
from benchmarks.throwaway_postgres import SERVER_URL_ENV, ThrowawayPostgres, create_database, driver_missing, drop_database, find_program
from server.api_cpu import serve_pinned
from server.app import create_app
from server.db import Database
from server.schemas import ProjectCreate
from server.services import episodes, projects, users

BENCH_ENV = "mbhi/PuckWorld-L-v0"
T = TypeVar("T")


@contextmanager
def running_server(app, host: str = "127.0.0.1") -> Iterator[str]:
    """Serve ``app`` with uvicorn in a background thread on a free port; yields its base URL.

    The serving thread is pinned to a CPU as ``mbhi serve`` pins it (``server.api_cpu``).
    uvicorn binds the port itself. (A pre-bound socket handed over through ``sockets=`` must be made
    with ``IPPROTO_TCP``, as ``mbhi.serve`` does: with proto 0 asyncio leaves Nagle on, and every
    response waited ~40 ms for the client's delayed ACK.)
    """
    server = uvicorn.Server(
        uvicorn.Config(app, host=host, port=0, log_level="warning", access_log=False, timeout_keep_alive=30)
    )
    thread = threading.Thread(target=serve_pinned, args=(server.run,), daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 20
        while not server.started:
            if time.monotonic() > deadline or not thread.is_alive():
                raise RuntimeError("uvicorn did not start")
            time.sleep(0.01)
        port = server.servers[0].sockets[0].getsockname()[1]
        yield f"http://{host}:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=20)


@contextmanager
def serving_workers(database_url: str, data_dir: Path, workers: int) -> Iterator[str]:
    """``mbhi serve --workers N --no-view`` on ``database_url`` in a process of its own
    (``benchmarks.cli_server.start_cli_server``, its output beside ``data_dir``); yields its base URL, and stops
    it (SIGTERM) afterwards."""
    log_path = data_dir.with_name(f"{data_dir.name}-workers{workers}.log")
    process, url = start_cli_server(database_url, data_dir, log_path, "--no-view", "--workers", str(workers))
    try:
        yield url
    finally:
        process.terminate()
        try:
            process.wait(30)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def seed_project(database: Database, n_episodes: int, length: int, seed: int = 0) -> int:
    """A PuckWorld-L project with ``n_episodes`` random episodes of ``length`` steps; returns its id."""
    rng = np.random.default_rng(seed)
    with database.session() as session:
        project = projects.create_project(session, None, ProjectCreate(name=f"bench-{seed}", env_id=BENCH_ENV))
        for index in range(n_episodes):
            data = {
                "s": rng.uniform(-1, 1, (length, project.obs_dim)),
                "a": rng.uniform(-1, 1, (length, project.act_dim)),
                "s_next": rng.uniform(-1, 1, (length, project.obs_dim)),
                "r": np.zeros(length),
                "d": np.arange(length) == length - 1,
            }
            episodes.add_episode(session, project.id, data, index=index)
    return project.id


def overseer_tokens(database: Database, names: list[str], role: str) -> list[str]:
    """A new user of ``role`` for each of ``names`` on ``database``; their bearer tokens, in that order."""
    with database.session() as session:
        return [users.create_user(session, name, role).token for name in names]


def _transition_ids(client: httpx.Client, project_id: int, n: int) -> list[int]:
    ids: list[int] = []
    after = None
    while len(ids) < n:
        page = client.get(f"/api/projects/{project_id}/transitions", params={"limit": 1000, **({"after": after} if after else {})}).json()
        ids += [t["id"] for t in page["items"]]
        after = page["next_after"]
        if after is None:
            break
    return ids[:n]


def _auth(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def measure(database: Database, data_dir: Path, quick: bool) -> dict[str, float]:
    """The figures of the module docstring, without their backend's suffix, of the service on ``database``."""
    # 60 rounds: 480 queue requests, so that the p95 is not set by the slowest eight or so (with 160 it
    # moved by 15 ms from run to run; docs/performance.md)
    n_single, n_batches, rounds, n_floor = (100, 5, 5, 100) if quick else (400, 20, 60, 400)
    app = create_app(database, data_dir)
    project_id = seed_project(database, n_episodes=40, length=100 if quick else 300)
    tokens = overseer_tokens(database, [f"overseer{i}" for i in range(9)], "overseer")
    with running_server(app) as url:
        with httpx.Client(base_url=url, headers=_auth(tokens[0]), timeout=60) as client:
            ids = _transition_ids(client, project_id, n_single + 100 * n_batches)
            start = time.perf_counter()
            for tid in ids[:n_single]:
                client.put(f"/api/transitions/{tid}/label", json={"catastrophe": tid % 7 == 0}).raise_for_status()
            single = n_single / (time.perf_counter() - start)
            batches = [ids[n_single + 100 * b : n_single + 100 * (b + 1)] for b in range(n_batches)]
            start = time.perf_counter()
            for batch in batches:
                body = {"labels": [{"transition_id": t, "catastrophe": False} for t in batch]}
                client.post("/api/labels", json=body).raise_for_status()
            batched = 100 * n_batches / (time.perf_counter() - start)
        start = time.process_time()
        latencies = in_own_process(queue_latencies, url, project_id, tokens[1:], rounds)
        pair_cpu = (time.process_time() - start) / (len(tokens[1:]) * (WARMUP_ROUNDS + rounds))
        start = time.process_time()
        in_own_process(floor_requests, url, n_floor)
        floor_cpu = (time.process_time() - start) / n_floor
    project_id = seed_project(database, n_episodes=40, length=100 if quick else 300, seed=1)
    tokens = overseer_tokens(database, [f"worker-overseer{i}" for i in range(8)], "overseer")
    with serving_workers(database.url, data_dir, workers=2) as url:
        latencies_workers = in_own_process(queue_latencies, url, project_id, tokens, rounds)
    return {
        "labels_per_s_single": round(single, 1),
        "labels_per_s_batched": round(batched, 1),
        "queue_p95_ms_8_overseers": p95_ms(latencies),
        "queue_server_cpu_ms_per_pair": round(1000 * pair_cpu, 2),
        "queue_pair_cpu_over_floor": round(pair_cpu / floor_cpu, 2),
        "queue_p95_ms_8_overseers_workers2": p95_ms(latencies_workers),
    }


def percentile_ms(latencies: list[float], q: float) -> float:
    """The ``q``-th percentile of ``latencies`` (seconds), in milliseconds to one decimal."""
    return round(1000 * float(np.percentile(latencies, q)), 1)


def p95_ms(latencies: list[float]) -> float:
    """The 95th percentile of ``latencies`` (seconds), in milliseconds to one decimal."""
    return percentile_ms(latencies, 95)


def in_own_process(function: Callable[..., T], *args) -> T:
    """``function(*args)`` (one of ``benchmarks.overseers``') in a spawned process, so that the clients
    do not share the server's interpreter lock (as a lab's browsers on other machines do not)."""
    with concurrent.futures.ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(function, *args).result()


@contextmanager
def postgres_database() -> Iterator[str]:
    """A fresh database on ``$MBHI_TEST_POSTGRES_URL``'s server or a throwaway one; dropped afterwards."""
    given = os.environ.get(SERVER_URL_ENV)
    with ExitStack() as stack:
        server = given or stack.enter_context(ThrowawayPostgres()).url
        url = create_database(server, prefix="mbhi_bench")
        stack.callback(drop_database, server, url)
        yield url


def postgres_unavailable() -> str | None:
    """Why the bench cannot measure PostgreSQL here (no server URL and no server programs, or no
    driver), or ``None`` when it can (:func:`postgres_database`)."""
    if os.environ.get(SERVER_URL_ENV):
        return driver_missing()
    if find_program("initdb") is None:
        return f"no PostgreSQL: set {SERVER_URL_ENV} or install PostgreSQL's server (initdb)"
    return driver_missing()


def figures(quick: bool = False) -> dict[str, float | str]:
    """The service's labelling throughput and queue latency on SQLite and PostgreSQL (module docstring)."""
    with tempfile.TemporaryDirectory() as tmp:
        database = Database(f"sqlite:///{Path(tmp) / 'bench.db'}")
        try:
            out: dict[str, float | str] = measure(database, Path(tmp) / "data", quick)
        finally:
            database.dispose()
        missing = postgres_unavailable()
        if missing:
            out["postgresql_skipped"] = missing
            return out
        with postgres_database() as url:
            database = Database(url)
            try:
                measured = measure(database, Path(tmp) / "data-postgresql", quick)
            finally:
                database.dispose()
        out.update({f"{key}_postgresql": value for key, value in measured.items()})
    return out


if __name__ == "__main__":
    import json

    print(json.dumps(figures()))
