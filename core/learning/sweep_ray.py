"""A sweep's runs as Ray tasks on a cluster: ``mbhi sweep SPEC --ray ADDRESS``.

Each attempt of a run is one Ray task that reserves ``cpus_per_run`` CPUs and runs
:func:`core.learning.sweep.attempt` on its node: the run's ``mbhi train`` process with its log in the
run folder, so the folders are written exactly as ``mbhi train`` (and the local runner) writes them.
Everything else is :func:`core.learning.sweep.run_sweep`'s, as for the local runner: finished runs are
skipped, interrupted ones resume from their checkpoints, failed ones are reported. Ray's own retries
are off: a task whose worker (or node) died raises :class:`core.learning.sweep.WorkerDied`, and the
sweep's retry loop resumes the run from its checkpoint as it does a killed local process.

The run folders must lie on storage every node sees (this process reads each run's ``summary.json``
and log), and every node needs this project installed; a run's paths are made absolute before it is
sent, so a worker started in another folder writes where the spec says.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager
from types import ModuleType

from core.learning.sweep import Executor, OnStart, SweepRun, WorkerDied, attempt

CLUSTER_EXTRA = 'pip install -e ".[cluster]"'


def import_ray() -> ModuleType:
    """The ``ray`` module.

    Raises:
        RuntimeError: Ray is not installed; the message names the ``cluster`` extra that installs it.
    """
    try:
        import ray
    except ImportError:
        raise RuntimeError(f"--ray needs Ray, which is not installed: {CLUSTER_EXTRA}") from None
    return ray


def absolute(run: SweepRun) -> SweepRun:
    """``run`` with its output folder, Blocker and oversight data as absolute paths (of this process's
    working folder), for a worker whose working folder is another."""
    config = run.config
    paths = {key: getattr(config, key).absolute()
             for key in ("out_dir", "blocker_path", "oversight_data") if getattr(config, key) is not None}
    return SweepRun(run.name, config.model_copy(update=paths))


@contextmanager
def ray_executor(address: str | None, cpus_per_run: float = 1) -> Iterator[Executor]:
    """Connect to a Ray cluster and yield an executor for :func:`core.learning.sweep.run_sweep` that runs
    each attempt as a Ray task; disconnect at the end if this call connected.

    Args:
        address: the cluster's (``host:port``, ``ray://host:port``), ``"auto"`` (the one this machine
            belongs to, or ``RAY_ADDRESS``), ``"local"`` (a new one on this machine), or ``None``: the
            Ray this process is already connected to (else as ``ray.init()`` decides).
        cpus_per_run: the CPUs each run's task reserves (fractions allowed), which sets how many runs a
            node takes at once.

    Raises:
        RuntimeError: Ray is not installed (naming the extra), or refused to start.
        ConnectionError: no cluster answers at ``address``.
        ValueError: ``cpus_per_run`` is not positive.
    """
    if cpus_per_run <= 0:
        raise ValueError(f"cpus per run must be positive, got {cpus_per_run}")
    ray = import_ray()
    connect = address is not None or not ray.is_initialized()
    if connect:
        ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
    task = ray.remote(attempt).options(num_cpus=cpus_per_run, max_retries=0, num_returns="streaming")
    died = (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError, ray.exceptions.OutOfMemoryError,
            ray.exceptions.LocalRayletDiedError)

    def run_on_ray(run: SweepRun, threads: int, on_start: OnStart) -> int:
        """One attempt of ``run`` as a Ray task: ``on_start`` once its process runs on its node, then
        its return code; WorkerDied when the task's worker died."""
        steps = task.remote(absolute(run), threads)
        try:
            on_start(run, ray.get(next(steps)))
            return ray.get(next(steps))
        except died as error:
            raise WorkerDied(type(error).__name__) from None
        except ray.exceptions.RayTaskError as error:  # the attempt raised on its node: that error
            raise (error.cause or error) from None

    try:
        yield run_on_ray
    finally:
        if connect:
            ray.shutdown()
