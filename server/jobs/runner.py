"""The web process's side of the jobs: start each queued job in its own OS process and watch it.

The service layer only inserts a ``jobs`` row with status ``queued`` (one place, whoever asks: REST,
the viser view, the demo). The :class:`JobRunner`'s supervisor thread polls for queued jobs, starts
``python -m server.jobs.worker`` for each while fewer than ``max_concurrent`` run, and reaps its
children: a child that exited while its job is still marked active died without finishing (a crash,
``SIGKILL``, the OOM killer), and the job is marked failed with the exit code or signal.

Several runners (one per server process, on one machine or several) may share a database: a runner
starts only the jobs it reserved (``lifecycle.reserve``), so each job runs once. At start the runner
marks interrupted (resumable) the jobs whose workers are gone: left ``running`` by a dead server on
this host, or silent for longer than the heartbeat lease anywhere; while it runs it repeats the lease
check, so that a job whose server and worker died elsewhere is interrupted within the lease (not while the
database is away, nor for a lease after it is back: a blink of the database is not a dead worker). At
shutdown it sends SIGTERM to its children, whose jobs checkpoint and end interrupted, and kills
whatever has not ended after a grace period.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from server.db import Database
from server.db_outage import is_outage
from server.jobs import lifecycle

log = logging.getLogger("server.jobs.runner")


def describe_exit(returncode: int) -> str:
    """Say how a worker process ended, from its return code (negative: killed by a signal)."""
    if returncode < 0:
        try:
            name = signal.Signals(-returncode).name
        except ValueError:
            name = f"signal {-returncode}"
        return f"the worker process was killed by {name}"
    return f"the worker process exited with code {returncode} before finishing the job"


@dataclass
class _Child:
    job_id: int
    process: subprocess.Popen
    log_path: Path


class JobRunner:
    """Starts queued jobs as worker processes and supervises them.

    Args:
        database: the web process's database (the runner itself only runs short queries).
        data_dir: the service's data folder; worker logs go to ``data_dir/jobs/<id>.log``.
        max_concurrent: how many jobs run at once; more stay queued.
        poll_s: how often the supervisor looks for queued jobs and exited children.
        heartbeat_s: the workers' heartbeat period.
        lease_s: a running job whose heartbeat is older than this has lost its worker (interrupted).
        torch_threads: threads per worker for torch; 0 divides the machine's cores among the jobs.
    """

    def __init__(
        self,
        database: Database,
        data_dir: Path,
        *,
        max_concurrent: int = 2,
        poll_s: float = 0.25,
        heartbeat_s: float = 1.0,
        lease_s: float = lifecycle.LEASE_S,
        torch_threads: int = 0,
    ) -> None:
        if max_concurrent < 1:
            raise ValueError(f"max_concurrent must be at least 1, got {max_concurrent}")
        if lease_s <= 2 * heartbeat_s:
            raise ValueError(f"lease_s ({lease_s}) must exceed two heartbeats ({heartbeat_s} s each)")
        self.database = database
        self.data_dir = Path(data_dir)
        self.max_concurrent = max_concurrent
        self.poll_s = poll_s
        self.heartbeat_s = heartbeat_s
        self.lease_s = lease_s
        self.runner_id = lifecycle.runner_identity()
        self._next_recovery = 0.0
        self.torch_threads = torch_threads or max(1, (os.cpu_count() or 1) // max_concurrent)
        self._children: dict[int, _Child] = {}
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None

    # -- lifecycle of the runner itself ---------------------------------------------------------

    def start(self) -> list[int]:
        """Mark interrupted the running jobs whose workers are gone and start supervising; returns those ids."""
        interrupted = lifecycle.interrupt_orphans(self.database, self.lease_s, check_local_pids=True)
        if interrupted:
            log.warning("jobs %s were running when their server stopped: marked interrupted", interrupted)
        self._next_recovery = time.monotonic() + self.lease_s / 3
        (self.data_dir / "jobs").mkdir(parents=True, exist_ok=True)
        self._stopping.clear()
        self._thread = threading.Thread(target=self._supervise, name="job-supervisor", daemon=True)
        self._thread.start()
        return interrupted

    def stop(self, grace_s: float = 10.0) -> None:
        """Stop supervising: SIGTERM every child (its job checkpoints, ends interrupted), then SIGKILL."""
        self._stopping.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        with self._lock:
            children = list(self._children.values())
        for child in children:
            if child.process.poll() is None:
                child.process.terminate()
        deadline = time.monotonic() + grace_s  # one grace period for all of them
        for child in children:
            try:
                child.process.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                child.process.kill()
                child.process.wait(timeout=5)
        for child in children:
            self._reap(child, status=lifecycle.INTERRUPTED)

    def wake(self) -> None:
        """Look for queued jobs now rather than at the next poll."""
        self._wake.set()

    # -- what the supervisor does ---------------------------------------------------------------

    def running_job_ids(self) -> list[int]:
        """The jobs whose worker processes this runner is watching."""
        with self._lock:
            return sorted(self._children)

    def pid_of(self, job_id: int) -> int | None:
        """The pid of the worker running ``job_id``, if this runner started it and it is alive."""
        with self._lock:
            child = self._children.get(job_id)
        return child.process.pid if child is not None and child.process.poll() is None else None

    def _supervise(self) -> None:
        while not self._stopping.is_set():
            try:
                self._reap_exited()
                self._recover_orphans()
                self._start_queued()
            except Exception as error:  # the supervisor must outlive one failed query
                if not is_outage(error):  # an outage is logged once by the database's tracker
                    log.exception("job supervisor step failed")
            self._wake.wait(self.poll_s)
            self._wake.clear()

    def _reap_exited(self) -> None:
        with self._lock:
            exited = [child for child in self._children.values() if child.process.poll() is not None]
        for child in exited:
            self._reap(child)

    def _recover_orphans(self) -> None:
        """Every third of a lease: interrupt the jobs whose workers stopped beating, wherever they ran.

        Not while the database is away, nor for a lease after it is back: no worker could beat meanwhile,
        and a live job is not taken for a dead one because the database blinked."""
        if time.monotonic() < self._next_recovery:
            return
        since_outage = self.database.outage.since_recovery()
        if self.database.outage.down or (since_outage is not None and since_outage < self.lease_s):
            return
        self._next_recovery = time.monotonic() + self.lease_s / 3
        interrupted = lifecycle.interrupt_orphans(self.database, self.lease_s)
        if interrupted:
            log.warning("jobs %s lost their workers (no heartbeat for %.0f s): marked interrupted", interrupted, self.lease_s)

    def _reap(self, child: _Child, status: str = lifecycle.FAILED) -> None:
        returncode = child.process.poll()
        if returncode is None:
            return
        error = describe_exit(returncode)
        tail = _tail(child.log_path)
        detail = f"{error}\n\n{tail}" if tail else error
        ended = lifecycle.end_active(self.database, child.job_id, status, detail, runner=self.runner_id)
        with self._lock:  # only once recorded: with the database away, the next poll tries again
            self._children.pop(child.job_id, None)
        if ended:
            log.error("job %s: %s", child.job_id, error)

    def _start_queued(self) -> None:
        with self._lock:
            free = self.max_concurrent - len(self._children)
        if free <= 0 or self._stopping.is_set():
            return
        for job_id in lifecycle.reserve(self.database, self.runner_id, free):
            self._spawn(job_id)

    def _spawn(self, job_id: int) -> None:
        log_path = self.data_dir / "jobs" / f"{job_id}.log"
        command = [
            sys.executable,
            "-m",
            "server.jobs.worker",
            str(job_id),
            "--db",
            self.database.url,
            "--data-dir",
            str(self.data_dir),
            "--heartbeat-s",
            str(self.heartbeat_s),
            "--torch-threads",
            str(self.torch_threads),
            "--parent-pid",
            str(os.getpid()),
            "--runner",
            self.runner_id,
        ]
        with open(log_path, "ab") as log_file:
            # A session of its own: a Ctrl-C at the server's terminal reaches the server, whose shutdown
            # then stops the jobs in order (checkpoint, interrupted), not the workers directly.
            process = subprocess.Popen(
                command,
                stdout=log_file,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                start_new_session=True,
            )
        with self._lock:
            self._children[job_id] = _Child(job_id, process, log_path)
        log.info("job %s started as pid %s", job_id, process.pid)


def _tail(path: Path, n_chars: int = 4000) -> str:
    """The end of a worker's log, attached to the error of a job whose worker died."""
    try:
        data = path.read_bytes()
    except OSError:
        return ""
    return data[-n_chars:].decode("utf-8", errors="replace").strip()
