"""The demo of ``mbhi serve --demo``, run to its end in a data folder: the README's screenshots show it.

:func:`finished_demo` opens the SQLite file ``mbhi.db`` of a data folder, seeds the demo there
(``server.services.demo.seed_demo``: once; a second call issues fresh tokens only) and, unless the demo's
MBHI run has already succeeded there, starts the service (REST API and job runner, as ``mbhi serve``
does) until its jobs are done: the labelling project's episodes, the oracle project's episodes, its
Blocker (Eq. 7) and the MBHI run (Algorithm 2) that the demo job queues. A data folder that
``mbhi serve --demo`` left with its run finished is used as it is.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from mbhi.serve import Service
from server.db import Database
from server.jobs import lifecycle
from server.run_schemas import RunDetail
from server.services import jobs, runs
from server.services.demo import DemoPlan, DemoSeed, seed_demo


@dataclass
class FinishedDemo:
    """A data folder's demo whose jobs have all succeeded, and its MBHI run."""

    database: Database
    data_dir: Path
    seed: DemoSeed
    run: RunDetail


def _demo_run(database: Database, seed: DemoSeed) -> RunDetail | None:
    """The oracle project's MBHI run (the demo job's), or None before the demo job queued it."""
    with database.session() as session:
        found = [r for r in runs.list_runs(session, seed.oracle_project_id) if r.algo == "mbhi"]
        return runs.get_run(session, found[-1].id) if found else None  # newest first: the oldest is the demo's


def _wait_succeeded(database: Database, job_id: int, what: str, timeout_s: float) -> dict:
    """Wait until job ``job_id`` succeeds and return its result; fail naming ``what`` if it ends otherwise."""
    deadline = time.monotonic() + timeout_s
    while True:
        with database.session() as session:
            job = jobs.get_job(session, job_id)
        if job.status == lifecycle.SUCCEEDED:
            return job.result or {}
        if job.status in lifecycle.FINISHED:
            raise RuntimeError(f"{what} (job {job_id}) ended {job.status}: {job.error}")
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what} (job {job_id}) still {job.status} after {timeout_s:.0f} s")
        time.sleep(1.0)


def finished_demo(data_dir: Path, plan: DemoPlan | None = None, timeout_s: float = 1800.0) -> FinishedDemo:
    """The demo in ``data_dir`` with its MBHI run succeeded, running what is left of it first (``plan``:
    what a new demo generates and trains, ``mbhi serve --demo``'s by default)."""
    data_dir = Path(data_dir).resolve()
    data_dir.mkdir(parents=True, exist_ok=True)
    database = Database(f"sqlite:///{data_dir / 'mbhi.db'}")
    database.upgrade()
    seed = seed_demo(database, plan)
    run = _demo_run(database, seed)
    if run is None or run.status != lifecycle.SUCCEEDED:
        service = Service(database, data_dir, host="127.0.0.1", port=0, view_port=None).start()
        try:
            for job_id in seed.job_ids:
                _wait_succeeded(database, job_id, "a demo job", timeout_s)
            run = _demo_run(database, seed)
            if run is None:
                raise RuntimeError(f"project {seed.oracle_project_id} has no MBHI run: the demo job did not queue it")
            _wait_succeeded(database, run.job_id, f"the demo's MBHI run {run.id}", timeout_s)
        finally:
            service.stop()
        with database.session() as session:
            run = runs.get_run(session, run.id)
    return FinishedDemo(database, data_dir, seed, run)
