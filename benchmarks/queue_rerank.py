"""A new Blocker re-ranking the labelling queue of a project of a million transitions, while eight
overseers work the queue: on an SQLite file and on PostgreSQL, through real HTTP (``mbhi serve``).

For each backend the project is stored through the service layer (``server.services.episodes.add_episode``,
1,000 episodes of 1,000 random PuckWorld-L transitions; the first five episodes labelled by an oracle,
a catastrophe where the puck's x is above 0.9), then ``mbhi serve --no-view`` (one API process, its job
runner) serves it. A Blocker of the paper's sizes (4 members of 4 x 128, 200 steps) is trained as the
application trains one, a job asked for over REST (``POST /api/projects/{id}/blockers``), whose last step
scores every transition (``server.services.scores.rerank``). Eight overseers (``benchmarks.overseers``,
a process of their own) ask the queue for 10 items and label them, round after round, throughout: first
for :data:`IDLE_S` seconds with nothing else running, then while a second Blocker trains and re-ranks.

Figures (suffix ``_postgresql`` on PostgreSQL; ``rerank_postgresql_skipped`` says why when it cannot run):

* ``rerank_transitions``, ``rerank_insert_s``: transitions stored and the time that took;
* ``rerank_first_ranking_s``: the first Blocker's row to its ``ranked_at`` (no earlier ranking to serve);
* ``rerank_s``: the second Blocker's row (its job registered it) to its ``ranked_at``, from when the queue
  ranks by it: the time from a new Blocker to a re-ranked queue;
* ``rerank_queue_p50_ms_idle``, ``rerank_queue_p95_ms_idle``, ``rerank_queue_p50_ms_during``,
  ``rerank_queue_p95_ms_during``: the queue route's latency before the second training, and during its
  re-rank (requests started between the row and ``ranked_at``), and ``rerank_queue_p95_during_over_idle``;
* ``rerank_label_p95_ms_idle``, ``rerank_label_p95_ms_during``, ``rerank_label_p95_during_over_idle``: the
  same of the overseers' label writes (``POST /api/labels``, 10 labels);
* ``rerank_requests_idle``, ``rerank_requests_during``: how many queue requests those figures rest on.
"""

from __future__ import annotations

import multiprocessing
import queue as queue_module
import tempfile
import time
from contextlib import contextmanager
from datetime import datetime
from pathlib import Path

import httpx
import numpy as np

from benchmarks.cli_server import start_cli_server
from benchmarks.label_budget import wait_for_job
from benchmarks.overseers import timed_requests
from benchmarks.server import (
    BENCH_ENV, overseer_tokens, p95_ms, percentile_ms, postgres_database, postgres_unavailable,
)
from server.db import Database
from server.schemas import ProjectCreate
from server.services import episodes, projects, users

N_TRANSITIONS, EPISODE_LENGTH = 1_000_000, 1_000
QUICK_TRANSITIONS = 50_000
ORACLE_EPISODES = 5
IDLE_S, QUICK_IDLE_S = 30.0, 8.0
N_OVERSEERS = 8
BLOCKER = {"steps": 200, "seed": 0}  # the paper's sizes (BlockerConfig's defaults), a short training
JOB_TIMEOUT_S = 1800.0


def store_project(database: Database, n_transitions: int, seed: int = 0) -> int:
    """A PuckWorld-L project of ``n_transitions`` random transitions in episodes of
    :data:`EPISODE_LENGTH`, the first :data:`ORACLE_EPISODES` labelled by an oracle user; returns its id."""
    rng = np.random.default_rng(seed)
    with database.session() as session:
        project = projects.create_project(session, None, ProjectCreate(name=f"rerank-{seed}", env_id=BENCH_ENV))
        oracle = users.create_user(session, "oracle", "overseer").user
    for index in range(n_transitions // EPISODE_LENGTH):
        s = rng.uniform(-1, 1, (EPISODE_LENGTH, project.obs_dim))
        data = {
            "s": s, "a": rng.uniform(-1, 1, (EPISODE_LENGTH, project.act_dim)),
            "s_next": rng.uniform(-1, 1, (EPISODE_LENGTH, project.obs_dim)),
            "r": np.zeros(EPISODE_LENGTH), "d": np.arange(EPISODE_LENGTH) == EPISODE_LENGTH - 1, "c": s[:, 0] > 0.9,
        }
        with database.session() as session:  # one transaction an episode, as a run's episodes are stored
            episodes.add_episode(session, project.id, data, index=index,
                                 labeller=oracle if index < ORACLE_EPISODES else None)
    return project.id


def train_blocker(client: httpx.Client, project_id: int) -> dict:
    """Ask for the project's next Blocker over REST and wait for its job; returns the Blocker as listed.

    Raises:
        RuntimeError: the job ended otherwise than succeeded (its error). TimeoutError: it ran past
            :data:`JOB_TIMEOUT_S` (``benchmarks.label_budget.wait_for_job``).
    """
    response = client.post(f"/api/projects/{project_id}/blockers", json=BLOCKER)
    response.raise_for_status()
    job = wait_for_job(client, response.json()["id"], timeout_s=JOB_TIMEOUT_S, poll_s=0.2)
    blocker = next(b for b in client.get(f"/api/projects/{project_id}/blockers").json() if b["id"] == job["result"]["blocker_id"])
    if blocker["ranked_at"] is None:
        raise RuntimeError(f"Blocker {blocker['id']}'s job succeeded but the queue does not rank by it")
    return blocker


def _wall(timestamp: str) -> float:
    return datetime.fromisoformat(timestamp).timestamp()


@contextmanager
def overseers_working(url: str, project_id: int, tokens: list[str]):
    """Run :func:`benchmarks.overseers.timed_requests` in a spawned process; yields a list that holds its
    records once the block ends (the overseers are stopped there).

    Raises:
        RuntimeError: an overseer's error, or no answer from the process within a minute of stopping.
    """
    context = multiprocessing.get_context("spawn")
    stop, out = context.Event(), context.Queue()
    process = context.Process(target=timed_requests, args=(url, project_id, tokens, stop, out))
    process.start()
    records: list[tuple[str, float, float]] = []
    try:
        yield records
    finally:
        stop.set()
        try:
            answer = out.get(timeout=60)
        except queue_module.Empty:
            answer = RuntimeError("the overseers' process gave no answer within a minute of being stopped")
        process.join(30)
        if process.is_alive():
            process.kill()
    if isinstance(answer, BaseException):
        raise answer
    records += answer


def measure(database_url: str, data_dir: Path, quick: bool) -> dict[str, float]:
    """The figures of the module docstring, without their backend's suffix, on ``database_url``."""
    n_transitions = QUICK_TRANSITIONS if quick else N_TRANSITIONS
    database = Database(database_url)
    try:
        database.upgrade()
        start = time.perf_counter()
        project_id = store_project(database, n_transitions)
        insert_s = time.perf_counter() - start
        researcher, *tokens = overseer_tokens(database, ["researcher"], "researcher") + overseer_tokens(
            database, [f"rerank-overseer{i}" for i in range(N_OVERSEERS)], "overseer")
    finally:
        database.dispose()
    data_dir.mkdir(parents=True, exist_ok=True)
    process, url = start_cli_server(database_url, data_dir, data_dir.with_name(f"{data_dir.name}-serve.log"), "--no-view")
    try:
        with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {researcher}"}, timeout=120) as client:
            first = train_blocker(client, project_id)
            with overseers_working(url, project_id, tokens) as records:
                idle_from = time.time() + 2.0  # past each overseer's first round (a cold server's first requests)
                time.sleep((QUICK_IDLE_S if quick else IDLE_S) + 2.0)
                training_from = time.time()
                second = train_blocker(client, project_id)
                time.sleep(1.0)
    finally:
        process.terminate()
        process.wait(60)
    registered, ranked = _wall(second["created_at"]), _wall(second["ranked_at"])

    def latencies(kind: str, since: float, until: float) -> list[float]:
        return [seconds for k, started, seconds in records if k == kind and since <= started < until]

    queue_idle, queue_during = latencies("queue", idle_from, training_from), latencies("queue", registered, ranked)
    label_idle, label_during = latencies("label", idle_from, training_from), latencies("label", registered, ranked)
    if not (queue_idle and queue_during and label_idle and label_during):
        raise RuntimeError(f"too few requests to measure: {len(queue_idle)} idle, {len(queue_during)} during the re-rank")
    return {
        "rerank_transitions": n_transitions,
        "rerank_insert_s": round(insert_s, 1),
        "rerank_first_ranking_s": round(_wall(first["ranked_at"]) - _wall(first["created_at"]), 1),
        "rerank_s": round(ranked - registered, 1),
        "rerank_queue_p50_ms_idle": percentile_ms(queue_idle, 50),
        "rerank_queue_p95_ms_idle": p95_ms(queue_idle),
        "rerank_queue_p50_ms_during": percentile_ms(queue_during, 50),
        "rerank_queue_p95_ms_during": p95_ms(queue_during),
        "rerank_queue_p95_during_over_idle": round(p95_ms(queue_during) / p95_ms(queue_idle), 2),
        "rerank_label_p95_ms_idle": p95_ms(label_idle),
        "rerank_label_p95_ms_during": p95_ms(label_during),
        "rerank_label_p95_during_over_idle": round(p95_ms(label_during) / p95_ms(label_idle), 2),
        "rerank_requests_idle": len(queue_idle),
        "rerank_requests_during": len(queue_during),
    }


def figures(quick: bool = False) -> dict[str, float | str]:
    """The re-rank's figures on SQLite and PostgreSQL (module docstring); ``quick``: 50,000 transitions."""
    with tempfile.TemporaryDirectory() as tmp:
        out: dict[str, float | str] = measure(f"sqlite:///{Path(tmp) / 'rerank.db'}", Path(tmp) / "data", quick)
        missing = postgres_unavailable()
        if missing:
            out["rerank_postgresql_skipped"] = missing
            return out
        with postgres_database() as url:
            measured = measure(url, Path(tmp) / "data-postgresql", quick)
        out.update({f"{key}_postgresql": value for key, value in measured.items()})
    return out


if __name__ == "__main__":
    import json

    print(json.dumps(figures()))
