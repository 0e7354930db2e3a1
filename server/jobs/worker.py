"""A job's own OS process: ``python -m server.jobs.worker JOB_ID --db URL --data-dir DIR``.

The web process never runs a job itself (a job would die with it and stall its event loop). The
:class:`~server.jobs.runner.JobRunner` starts this module once per job. The worker opens its own
database handle, claims the job (status running, its pid, a heartbeat), runs the job's handler and
records how it ended: succeeded with a result, failed with the traceback, cancelled or interrupted. A
database that is away meanwhile does not stop the job: its heartbeats and progress are skipped until it
is back, and its end is recorded once it is (``server.db_outage.wait_for_database``).

A heartbeat thread stamps the row every ``--heartbeat-s`` seconds, reads the cancel flag, and notices
when the process that started it is gone (the server was killed): either way it sets the context's
stop reason, which the handler (through ``RunSink.should_stop``) sees at its next step. SIGTERM (the
server shutting down) does the same and ends the job as interrupted, resumable.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
import traceback
from pathlib import Path
from typing import Callable

from sqlalchemy import select

from server.db import Database
from server.db_outage import is_outage, wait_for_database
from server.jobs import kinds, lifecycle
from server.jobs.context import JobContext
from server.models import Job

log = logging.getLogger("server.jobs.worker")

Handler = Callable[[JobContext], dict]


def handler_for(kind: str) -> Handler:
    """The service-layer function that executes a job of ``kind``; only its module is imported, so
    that, e.g., a generation job's process never loads torch."""
    if kind == kinds.GENERATE_EPISODES:
        from server.services.generation import execute_generation

        return execute_generation
    if kind == kinds.TRAIN_BLOCKER:
        from server.services.blockers import execute_blocker_training

        return execute_blocker_training
    if kind == kinds.TRAIN_RUN:
        from server.services.runs import execute_run

        return execute_run
    if kind == kinds.DEMO:
        from server.services.demo import execute_demo

        return execute_demo
    raise ValueError(f"unknown job kind {kind!r}; known: {', '.join(kinds.ALL)}")


def _load_context(database: Database, job_id: int, data_dir: Path) -> JobContext:
    with database.session() as session:
        job = session.execute(select(Job).where(Job.id == job_id)).scalar_one_or_none()
        if job is None:
            raise LookupError(f"job {job_id} does not exist")
        return JobContext(
            job_id=job.id,
            kind=job.kind,
            config=dict(job.config or {}),
            seed=job.seed,
            project_id=job.project_id,
            database=database,
            data_dir=data_dir,
        )


def _heartbeat_loop(context: JobContext, pid: int, parent_pid: int, interval_s: float, done: threading.Event) -> None:
    while not done.wait(interval_s):
        try:
            if lifecycle.heartbeat(context.database, context.job_id, pid):
                context.request_stop(lifecycle.CANCELLED)
        except Exception as error:  # a locked or restarting database for a beat is not a reason to die
            if not is_outage(error):  # an outage is logged once by the database's tracker
                log.exception("heartbeat of job %s failed", context.job_id)
        if os.getppid() != parent_pid:
            context.request_stop(lifecycle.INTERRUPTED)


def _signal_when_parent_dies(signum: int) -> None:
    """On Linux, have the kernel send ``signum`` the moment the process that started this one dies
    (the heartbeat's parent check covers other systems, within a heartbeat). The kernel watches the
    thread that started the worker: the runner's supervisor thread, which lives as long as the runner
    (its end at shutdown is when the runner stops its workers anyway)."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    pr_set_pdeathsig = 1
    try:
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signum)
    except (OSError, AttributeError):
        log.warning("could not ask to be signalled when the server dies; the heartbeat will notice")


def run_job(
    database: Database,
    job_id: int,
    data_dir: Path,
    *,
    heartbeat_s: float = 1.0,
    parent_pid: int | None = None,
    runner: str | None = None,
) -> str:
    """Execute job ``job_id`` in this process and return its final status.

    ``parent_pid`` is the server that started the worker (default: this process's parent now); when
    it dies, the job stops as interrupted. ``runner`` is the runner that reserved the job for this
    worker (``None``: the job must be unreserved); a job reserved for another is not run.
    """
    pid = os.getpid()
    parent_pid = os.getppid() if parent_pid is None else parent_pid
    context = wait_for_database(lambda: _load_context(database, job_id, data_dir), what=f"read job {job_id}")
    if not wait_for_database(lambda: lifecycle.claim(database, job_id, pid, runner), what=f"claim job {job_id}"):
        log.info("job %s is no longer queued for this worker; nothing to do", job_id)
        return "skipped"
    signal.signal(signal.SIGTERM, lambda *_: context.request_stop(lifecycle.INTERRUPTED))
    _signal_when_parent_dies(signal.SIGTERM)
    if os.getppid() != parent_pid:  # it died before we asked
        context.request_stop(lifecycle.INTERRUPTED)
    done = threading.Event()
    beat = threading.Thread(
        target=_heartbeat_loop, args=(context, pid, parent_pid, heartbeat_s, done), daemon=True, name="heartbeat"
    )
    beat.start()
    try:
        result = handler_for(context.kind)(context)
        status = context.outcome()
        outcome = {"result": result}
    except BaseException as error:  # noqa: BLE001 - every failure is recorded on the job
        status = lifecycle.FAILED
        detail = "".join(traceback.format_exception(error))
        outcome = {"error": f"{type(error).__name__}: {error}\n\n{detail[-8000:]}"}
        if not isinstance(error, Exception):
            done.set()
            lifecycle.finish(database, job_id, pid, status, **outcome)
            raise
    try:  # the job's end waits for a database that is away: the runner would take the exit for a crash
        wait_for_database(lambda: lifecycle.finish(database, job_id, pid, status, **outcome), what=f"end job {job_id}")
    finally:
        done.set()
        beat.join(timeout=5)
    return status


def main(argv: list[str] | None = None) -> int:
    """Entry point of the worker process."""
    parser = argparse.ArgumentParser(prog="python -m server.jobs.worker", description=__doc__.splitlines()[0])
    parser.add_argument("job_id", type=int)
    parser.add_argument("--db", required=True, help="SQLAlchemy URL of the service's database")
    parser.add_argument("--data-dir", required=True, type=Path, help="the service's data folder")
    parser.add_argument("--heartbeat-s", type=float, default=1.0)
    parser.add_argument("--parent-pid", type=int, default=None, help="the server's pid (default: the parent's)")
    parser.add_argument("--torch-threads", type=int, default=0, help="0 keeps torch's default")
    parser.add_argument("--runner", default=None, help="the runner that reserved the job (default: none)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format=f"[job {args.job_id}] %(levelname)s %(message)s")
    if args.torch_threads > 0:
        import torch

        torch.set_num_threads(args.torch_threads)
    database = Database(args.db)
    status = run_job(
        database, args.job_id, args.data_dir, heartbeat_s=args.heartbeat_s, parent_pid=args.parent_pid,
        runner=args.runner,
    )
    return 1 if status == lifecycle.FAILED else 0


if __name__ == "__main__":
    sys.exit(main())
