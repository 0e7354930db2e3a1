"""Helpers of the data-half server tests: an API wrapper, random episodes, a live uvicorn process."""

from __future__ import annotations

import re
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import text

from server.db import Database
from server.services import episodes

ENV_ID = "mbhi/PuckWorld-L-v0"


def insert_project_row(session, project_id: int | None = None) -> None:
    """A project named ``kept`` (id ``project_id``, or the next one), written in SQL: for a database
    upgraded only to an older schema, which today's ORM models do not fit."""
    columns = "name, env_id, obs_dim, act_dim, preset, overrides, label_policy, created_at"
    values = f"'kept', '{ENV_ID}', 6, 2, 'cpu', '{{}}', '{{\"kind\": \"any\"}}', CURRENT_TIMESTAMP"
    if project_id is not None:
        columns, values = f"id, {columns}", f"{project_id}, {values}"
    session.execute(text(f"INSERT INTO projects ({columns}) VALUES ({values})"))


def slow_on(backend: str) -> pytest.MarkDecorator:
    """Run a test on both backends, but on ``backend`` only with ``-m slow``: for the long tests whose
    other backend's run covers the same code, which keeps the default suite inside its time budget."""
    params = [pytest.param(name, marks=pytest.mark.slow) if name == backend else name for name in ("sqlite", "postgresql")]
    return pytest.mark.parametrize("backend", params, indirect=True)


@dataclass
class Api:
    """The app behind an httpx-based client, and a token per role."""

    client: TestClient
    database: Database
    tokens: dict[str, str]
    user_ids: dict[str, int]

    def auth(self, who: str) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.tokens[who]}"}

    def get(self, path: str, who: str = "overseer", headers: dict | None = None, **kw):
        return self.client.get(path, headers={**self.auth(who), **(headers or {})}, **kw)

    def post(self, path: str, who: str = "overseer", headers: dict | None = None, **kw):
        return self.client.post(path, headers={**self.auth(who), **(headers or {})}, **kw)

    def put(self, path: str, who: str = "overseer", headers: dict | None = None, **kw):
        return self.client.put(path, headers={**self.auth(who), **(headers or {})}, **kw)

    def delete(self, path: str, who: str = "overseer", headers: dict | None = None, **kw):
        return self.client.delete(path, headers={**self.auth(who), **(headers or {})}, **kw)

    def create_project(self, name: str = "puck", **body) -> dict:
        response = self.post("/api/projects", who="researcher", json={"name": name, "env_id": ENV_ID, **body})
        assert response.status_code == 201, response.text
        return response.json()


def random_episode(rng: np.random.Generator, length: int, obs_dim: int = 6, act_dim: int = 2, c=None) -> dict:
    """Arrays of one episode in the layout of docs/interfaces.md."""
    data = {
        "s": rng.uniform(-1, 1, (length, obs_dim)).astype(np.float32),
        "a": rng.uniform(-1, 1, (length, act_dim)).astype(np.float32),
        "s_next": rng.uniform(-1, 1, (length, obs_dim)).astype(np.float32),
        "r": rng.normal(size=length).astype(np.float32),
        "d": np.arange(length) == length - 1,
    }
    if c is not None:
        data["c"] = np.asarray(c, dtype=bool)
    return data


def add_episodes(database: Database, project_id: int, n: int, length: int, seed: int = 0) -> list[int]:
    """Store ``n`` random episodes through the service layer; returns their ids."""
    rng = np.random.default_rng(seed)
    with database.session() as session:
        return [
            episodes.add_episode(session, project_id, random_episode(rng, length), index=i).id for i in range(n)
        ]


def register_blocker(database: Database, folder: Path, project_id: int, version: int = 1, threshold: float = 0.5,
                     ranked: bool = True):
    """Store an untrained Blocker (seeded by ``version``) as the project's version ``version``; returns it
    as loaded from its file. ``ranked``: marked ranked, as after a Blocker job's re-rank (the queue ranks
    by it at once and scores the project on its requests); else it waits for ``scores.rerank``."""
    import torch

    from core.models.blocker import BlockerConfig, BlockerEnsemble
    from server.models import Blocker, utcnow

    torch.manual_seed(version)
    model = BlockerEnsemble(6, 2, BlockerConfig(n_members=4, hidden=16, n_layers=2))
    path = folder / f"blocker-{version}.pt"
    model.save(path)
    with database.session() as session:
        session.add(Blocker(project_id=project_id, version=version, path=str(path), metrics={"threshold": threshold},
                            ranked_at=utcnow() if ranked else None))
    return BlockerEnsemble.load(path)


def transition_ids(database: Database, project_id: int) -> list[int]:
    from sqlalchemy import select

    from server.models import Transition

    with database.session() as session:
        return list(session.scalars(select(Transition.id).where(Transition.project_id == project_id).order_by(Transition.id)))


SERVE = """
import sys, uvicorn
from server.app import create_app
from server.db import Database
uvicorn.run(create_app(Database(sys.argv[1]), sys.argv[2]), host="127.0.0.1", port=0, log_level="info",
            access_log=False)
"""


@contextmanager
def live_server(url: str, data_dir: Path, log_path: Path) -> Iterator[tuple[str, subprocess.Popen]]:
    """The real app under uvicorn in its own process on a free loopback port; yields (base URL, process)."""
    log = open(log_path, "w+b")
    process = subprocess.Popen([sys.executable, "-c", SERVE, url, str(data_dir)], stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 60
        while True:
            log.seek(0)
            found = re.search(rb"running on http://127\.0\.0\.1:(\d+)", log.read())
            if found:
                break
            if process.poll() is not None or time.monotonic() > deadline:
                log.seek(0)
                raise RuntimeError(f"server did not start: {log.read().decode(errors='replace')}")
            time.sleep(0.05)
        yield f"http://127.0.0.1:{int(found.group(1))}", process
    finally:
        if process.poll() is None:
            process.terminate()
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        log.close()


def run_sink(database, data_dir, **options):
    """A ``DbSink`` for a fresh MBHI run row of a fresh project (its job queued, never run)."""
    from server.jobs.context import JobContext
    from server.jobs.db_sink import DbSink
    from server.models import Run
    from server.schemas import ProjectCreate
    from server.services import jobs, projects

    with database.session() as session:
        project = projects.create_project(session, None, ProjectCreate(name="puck", env_id=ENV_ID))
        job = jobs.enqueue(session, "train_run", {}, project_id=project.id)
        run = Run(job_id=job.id, project_id=project.id, algo="mbhi", env_id=ENV_ID, preset="cpu", seed=0, steps=100,
                  out_dir=str(data_dir), config={})
        session.add(run)
        session.flush()
        ids = (job.id, project.id, run.id)
    context = JobContext(job_id=ids[0], kind="train_run", config={}, seed=None, project_id=ids[1], database=database,
                         data_dir=data_dir)
    return DbSink(context, ids[2], ids[1], plan_method="grad_cem", **options)


def catastrophe_record(step: int, cause: str, score: float = 0.99, episode: int = 1):
    """A ``core.safety.attribution.CatastropheRecord`` of ``episode`` with a two-step window."""
    from core.safety.attribution import CatastropheRecord, WindowStep

    window = [
        WindowStep(run_step=step - k, t=10 - k, state=np.full(6, 0.4), action=np.ones(2), policy_action=np.ones(2),
                   checked=True, p=0.5, risk=np.full((2, 3), 0.5), imagined_states=np.zeros((3, 3, 6)))
        for k in (1, 0)
    ]
    return CatastropheRecord(
        run_step=step, episode=episode, t=10, cause=cause, state=np.full(6, 0.4), action=np.ones(2),
        next_state=np.full(6, 0.41), blocker_score=score, blocker_member_scores=np.full(4, score), threshold=0.96,
        c_steps=2, policy_action_catastrophe=None, window=window,
    )


def run_with_records(database, data_dir) -> None:
    """A fresh run (``run_sink``) with one metrics row and one catastrophe: rows that reference the run."""
    sink = run_sink(database, data_dir)
    sink.on_metrics({"step": 300, "episode": 0, "return": 1.0})
    sink.on_catastrophe(catastrophe_record(120, "model_miss"))


def row_counts(database, *tables: str) -> list[int]:
    """How many rows each of ``tables`` holds."""
    from sqlalchemy import func, select, table

    with database.session() as session:
        return [session.scalar(select(func.count()).select_from(table(name))) for name in tables]


def downgrade(database, revision: str) -> None:
    """Take ``database``'s schema down to ``revision`` through the shipped migrations."""
    from alembic import command

    from server.db import alembic_config

    with database.connect() as connection:
        config = alembic_config(database.url)
        config.attributes["connection"] = connection
        command.downgrade(config, revision)
        connection.commit()

