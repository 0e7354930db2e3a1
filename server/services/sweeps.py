"""Sweeps: a grid of training runs of one project launched together, as ``mbhi sweep`` runs a task's.

A sweep expands its request (``server.run_schemas.SweepLaunch``) with ``core.learning.sweep.grid_cells``
into algos x variants x seeds and checks every run's ``TrainConfig`` (:func:`server.services.runs.train_config`)
before anything is stored, so a bad sweep is refused whole. Each run is then an ordinary run
(``server.services.runs``: its own job, listed with the project's runs, its interceptions in the 3D view),
tagged with the sweep and its variant, its files in ``data_dir/sweeps/sweep-<id>/<task>/<algo>[-<variant>]-<seed>``
(the layout ``mbhi sweep`` writes and ``mbhi compare`` reads). A sweep's status is derived from its runs'
(:func:`sweep_status`); cancel and resume act on the runs that can be cancelled or resumed.
"""

from __future__ import annotations

import contextlib
from collections import Counter
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session, joinedload

from core.config import TrainConfig
from core.learning.sweep import Cell, run_name, task_folder
from server.errors import ConflictError, InvalidInputError, NotFoundError
from server.jobs import lifecycle
from server.models import Job, Run, Sweep
from server.run_schemas import RunLaunch, SweepDetail, SweepLaunch, SweepOut, SweepRunOut
from server.schemas import UserOut
from server.services import jobs, runs
from server.services.projects import project_row

# Of a sweep whose runs have all ended, the first of these any run ended with (else it succeeded).
ENDED_BADLY = (lifecycle.FAILED, lifecycle.INTERRUPTED, lifecycle.CANCELLED)


def sweep_row(session: Session, sweep_id: int) -> Sweep:
    """The ``sweeps`` row; raises NotFoundError for an unknown id."""
    sweep = session.get(Sweep, sweep_id)
    if sweep is None:
        raise NotFoundError("sweep", sweep_id)
    return sweep


def sweep_status(statuses: list[str]) -> str:
    """A sweep's status from its runs': ``queued`` while none has started, ``running`` while any is
    queued or running, then ``failed``, ``interrupted`` or ``cancelled`` if any run ended so (in that
    order), else ``succeeded``."""
    if all(status == lifecycle.QUEUED for status in statuses):
        return lifecycle.QUEUED
    if any(status in lifecycle.ACTIVE for status in statuses):
        return lifecycle.RUNNING
    return next((status for status in ENDED_BADLY if status in statuses), lifecycle.SUCCEEDED)


def launch_sweep(
    session: Session, user: UserOut | None, project_id: int, body: SweepLaunch, data_dir: Path
) -> SweepDetail:
    """Queue one run per cell of the grid, tagged with the new sweep and the cell's variant.

    Raises:
        NotFoundError: unknown project.  ConflictError: mbhi or hirl without a trained Blocker.
        InvalidInputError: a run whose config is invalid (an unknown override), naming the run.
    """
    project = project_row(session, project_id)
    planned = [
        (cell, *_checked_config(session, project_id, project.env_id, body, cell, data_dir)) for cell in body.cells()
    ]
    sweep = Sweep(project_id=project_id, spec=body.model_dump(mode="json"), created_by=user.id if user else None)
    session.add(sweep)
    session.flush()
    folder = Path(data_dir).resolve() / "sweeps" / f"sweep-{sweep.id}" / task_folder(project.env_id)
    code = runs.current_code_state()  # once: two git calls a run made a 500-run sweep take 10 s
    for cell, config, blocker_id in planned:
        runs.queue_run(
            session, user, project_id, config, blocker_id, lambda _, name=cell.name: folder / name,
            sweep_id=sweep.id, variant=cell.variant, code=code,
        )
    return get_sweep(session, sweep.id)


def _checked_config(
    session: Session, project_id: int, env_id: str, body: SweepLaunch, cell: Cell, data_dir: Path
) -> tuple[TrainConfig, int | None]:
    """The cell's ``(TrainConfig, blocker_id)``; an invalid one is refused naming the run and blaming the
    variant's overrides when the run is valid without them, else the sweep's ``overrides``."""

    def check(overrides: dict):
        launch = RunLaunch(
            algo=cell.algo, preset=body.preset, steps=body.steps, seed=cell.seed, overrides=overrides, device=body.device
        )
        return runs.train_config(session, project_id, launch, Path(data_dir))

    try:
        return check({**body.overrides, **cell.overrides})
    except InvalidInputError as error:
        loc = ("body", "overrides")
        if cell.overrides:
            with contextlib.suppress(InvalidInputError):  # still invalid without the variant: the sweep's overrides
                check(body.overrides)
                loc = ("body", "variants", cell.variant)
        raise InvalidInputError(loc, f"run {run_name(env_id, cell)}: {error.message}") from None


def _runs(session: Session, sweep_id: int) -> list[Run]:
    """The sweep's runs with their jobs, in launch order."""
    query = select(Run).options(joinedload(Run.job)).where(Run.sweep_id == sweep_id).order_by(Run.id)
    return list(session.scalars(query))


def _summary(sweep: Sweep, statuses: list[str]) -> dict:
    return {
        "id": sweep.id,
        "project_id": sweep.project_id,
        "spec": sweep.spec,
        "created_by": sweep.created_by,
        "created_at": sweep.created_at,
        "status": sweep_status(statuses),
        "n_runs": len(statuses),
        "counts": dict(Counter(statuses)),
    }


def get_sweep(session: Session, sweep_id: int) -> SweepDetail:
    """The sweep: its request, each run (name, algo, variant, seed, status, progress, summary), the runs
    counted by status and the sweep's status."""
    sweep = sweep_row(session, sweep_id)
    rows = _runs(session, sweep_id)
    return SweepDetail(
        **_summary(sweep, [run.job.status for run in rows]),
        runs=[
            SweepRunOut(
                id=run.id, name=run_name(run.env_id, Cell(run.algo, run.variant, run.seed)), algo=run.algo,
                variant=run.variant, seed=run.seed, status=run.job.status, progress=run.job.progress,
                summary=run.summary,
            )
            for run in rows
        ],
    )


def list_sweeps(session: Session, project_id: int) -> list[SweepOut]:
    """The project's sweeps, newest first, each with its runs counted by status."""
    project_row(session, project_id)
    statuses: dict[int, list[str]] = {}
    query = select(Run.sweep_id, Job.status).join(Job, Run.job_id == Job.id)
    for sweep_id, status in session.execute(query.where(Run.project_id == project_id, Run.sweep_id.is_not(None))):
        statuses.setdefault(sweep_id, []).append(status)
    sweeps = session.scalars(select(Sweep).where(Sweep.project_id == project_id).order_by(Sweep.id.desc()))
    return [SweepOut(**_summary(sweep, statuses.get(sweep.id, []))) for sweep in sweeps]


def cancel_sweep(session: Session, sweep_id: int) -> SweepDetail:
    """Cancel the sweep's queued runs and ask its running ones to stop (they checkpoint, then end
    ``cancelled``, resumable).

    Raises:
        NotFoundError: unknown sweep.  ConflictError: none of its runs is queued or running.
    """
    sweep_row(session, sweep_id)
    active = [run for run in _runs(session, sweep_id) if run.job.status in lifecycle.ACTIVE]
    if not active:
        raise ConflictError(f"sweep {sweep_id} has no queued or running run to cancel")
    for run in active:
        jobs.cancel_job(session, run.job_id)
    return get_sweep(session, sweep_id)


def resume_sweep(session: Session, user: UserOut | None, sweep_id: int) -> SweepDetail:
    """Resume the sweep's cancelled, interrupted and failed runs, each in a new job from its last checkpoint.

    Raises:
        NotFoundError: unknown sweep.  ConflictError: none of its runs is resumable.
    """
    sweep_row(session, sweep_id)
    resumable = [run for run in _runs(session, sweep_id) if run.job.status in runs.RESUMABLE]
    if not resumable:
        raise ConflictError(
            f"sweep {sweep_id} has no run to resume; only {', '.join(runs.RESUMABLE)} runs can be resumed"
        )
    for run in resumable:
        runs.resume_run(session, user, run.id)
    return get_sweep(session, sweep_id)
