"""Helpers of the jobs-half tests: the whole service on a free port, users with tokens, waiting."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx

from benchmarks.cli_server import start_cli_server  # noqa: F401 -- the tests' way to start `mbhi serve`
from mbhi.serve import Service
from server.db import Database
from server.jobs import lifecycle
from server.services import jobs, users
from tests.support.waiting import wait_until  # noqa: F401 -- the jobs tests' way to wait

ENV_ID = "mbhi/PuckWorld-L-v0"

# A training run small enough for a test on two shared cores (the learning half's TINY, plus a short
# look-ahead). ``safe_threshold`` is lowered where a test needs interceptions from a barely trained
# Blocker: the look-ahead (Eq. 11) then blocks at every step after the random phase (and
# ``release_threshold`` goes: the cpu preset's 0.5 on PuckWorld-L must not exceed it).
TINY_RUN: dict[str, Any] = dict(
    random_frames=60, pretrain_steps=10, batch_size=32, hidden=16, n_layers=1,
    transition_hidden=16, transition_layers=1, steve_horizon=1, n_transition=2, n_reward=2,
    n_termination=2, n_q=2, mpc_candidates=16, mpc_iterations=1, mpc_gradient_steps=1, mpc_horizon=3,
    lookahead_steps=2, buffer_size=5_000, checkpoint_every=100_000,
)
TINY_BLOCKER: dict[str, Any] = dict(n_members=2, hidden=16, n_layers=1, batch_size=32, steps=40)


def make_users(database: Database) -> dict[str, str]:
    """A token per role: ``admin``, ``researcher``, ``overseer``."""
    with database.session() as session:
        return {role: users.create_user(session, role, role).token for role in ("admin", "researcher", "overseer")}


@contextmanager
def running_service(database: Database, data_dir: Path, **kwargs) -> Iterator[Service]:
    """The service (API under uvicorn + job runner, no viser view) on a free loopback port."""
    service = Service(database, data_dir, host="127.0.0.1", port=0, view_port=None, **kwargs).start()
    try:
        yield service
    finally:
        service.stop()


def client(service: Service, token: str) -> httpx.Client:
    """An HTTP client of the live service, authenticated with ``token``."""
    return httpx.Client(base_url=service.url, headers={"Authorization": f"Bearer {token}"}, timeout=30)


def job_status(database: Database, job_id: int):
    with database.session() as session:
        return jobs.get_job(session, job_id)


def wait_job(database: Database, job_id: int, statuses: tuple[str, ...], timeout_s: float = 60):
    """Wait until job ``job_id`` has one of ``statuses``; returns its ``JobOut``. Fails at once when the
    job ends otherwise, with its error."""

    def reached():
        job = job_status(database, job_id)
        if job.status in statuses:
            return job
        assert job.status not in lifecycle.FINISHED, f"job {job_id} ended {job.status}: {job.error}"
        return None

    return wait_until(reached, timeout_s, f"job {job_id} to become {' or '.join(statuses)}")
