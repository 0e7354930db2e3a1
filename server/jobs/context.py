"""What a job's code sees while it runs in its worker process.

A job handler (``server.services.generation.execute_generation`` and its siblings) receives a
:class:`JobContext`: its parameters, its own :class:`~server.db.Database`, the data folder, a way to
report progress and a way to learn that it should stop. The handler never touches the ``jobs`` row
itself; the context does, in short write transactions, so that a job never holds SQLite's write lock
for longer than one small UPDATE.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from server.db import Database
from server.db_outage import is_outage
from server.jobs import lifecycle


@dataclass
class StopRequest:
    """Why a job was asked to stop, once it was: ``cancelled`` (the heartbeat thread read the flag) or
    ``interrupted`` (the server is shutting down: SIGTERM); reading it costs no query.

    A plain attribute, not a ``threading.Event``: the SIGTERM handler sets it, and an Event's ``set``
    takes a lock that a second SIGTERM, arriving inside the first handler (the kernel's parent-death
    signal and the runner's own, at shutdown), would wait on forever.
    """

    reason: str | None = None


@dataclass
class JobContext:
    """One job's handle on the outside world, inside its worker process.

    Attributes:
        job_id: the ``jobs`` row this process executes.
        kind: the job's kind (``generate_episodes``, ``train_blocker``, ``train_run``, ``demo``).
        config: the JSON parameters the job was enqueued with (the ``jobs.config`` column).
        seed: the job's seed, if it has one.
        project_id: the project the job belongs to, if any.
        database: this process's own database handle (never the web process's).
        data_dir: the service's data folder (checkpoints, blockers).
        stop: the job's :class:`StopRequest`, shared by every copy of the context (``stage``), so that a
            stage of a pipeline (the demo's generation, its Blocker training) sees a stop asked of its job.
        completed: set by the handler once all its work is done: a stop request that came too late to
            cut it short is then moot, and the job succeeds.
        progress_interval_s: the least time between two progress writes (the last one always goes).
    """

    job_id: int
    kind: str
    config: dict[str, Any]
    seed: int | None
    project_id: int | None
    database: Database
    data_dir: Path
    stop: StopRequest = field(default_factory=StopRequest)
    completed: bool = False
    progress_interval_s: float = 0.5
    _last_progress_at: float = field(default=0.0, repr=False)

    def should_stop(self) -> bool:
        """True once a cancel or a shutdown asked this job to stop."""
        return self.stop.reason is not None

    def stage(self, config: dict[str, Any], seed: int | None) -> JobContext:
        """The context for one stage of this job run by another kind's handler, with that handler's
        ``config`` and ``seed``: the same job, database and stop request (a stop asked of the job reaches
        the stage), its own ``completed`` flag."""
        return dataclasses.replace(self, config=config, seed=seed, completed=False)

    def outcome(self) -> str:
        """The job's final status once its handler returned."""
        if self.completed or not self.should_stop():
            return lifecycle.SUCCEEDED
        return self.stop.reason or lifecycle.CANCELLED

    def request_stop(self, reason: str) -> None:
        """Ask the running handler to stop; ``reason`` is ``"cancelled"`` or ``"interrupted"``.

        The first reason wins: a cancel that arrives before a shutdown stays a cancel. Safe to call from
        a signal handler (it takes no lock).
        """
        if self.stop.reason is None:
            self.stop.reason = reason

    def progress(self, done: int, total: int, *, force: bool = False) -> None:
        """Record ``done`` of ``total`` on the job, at most every ``progress_interval_s`` (the last always);
        skipped while the database is away (``server.db_outage``)."""
        now = time.monotonic()
        finished = total > 0 and done >= total
        if not (force or finished) and now - self._last_progress_at < self.progress_interval_s:
            return
        self._last_progress_at = now
        try:
            lifecycle.record_progress(self.database, self.job_id, done, total)
        except Exception as error:  # a database that is away misses a progress figure: the next one comes
            if not is_outage(error):
                raise
