"""Training runs as jobs: launch, status, cancel, resume, metrics and the live watch.

A run is one call of ``core.learning.trainer.train(config, sink, resume)`` (Algorithm 2 for mbhi; the baselines
on the same loop) in a job's worker process, with a :class:`server.jobs.db_sink.DbSink` as its sink.
Its full ``core.config.TrainConfig`` (env, algorithm, preset, steps, seed, output folder, the
project's latest Blocker and the data it was trained on, overrides) is fixed and stored at launch, with
the code's version, commit and whether the tree was clean (the job's ``config.json`` records the same,
written by the trainer when it starts). Its status and progress are its current job's. A cancelled, interrupted or failed
run resumes in a new job from its last checkpoint (``train(..., resume=True)``); the rows the
interrupted attempt wrote after that checkpoint are dropped first, as the trainer cuts its own files.
While the database is away a run trains on: its sink's writes wait and are written, in order, when it
is back, and at the latest before the job ends (``server.jobs.db_outbox``).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from pydantic import ValidationError
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from core.config import SAFE_ALGOS, TrainConfig
from core.learning.code_state import CodeState, probe_code_state
from core.learning.run_folder import exclusive_run_folder
from server.db_outage import wait_for_database
from server.errors import ConflictError, InvalidInputError, NotFoundError
from server.jobs import kinds, lifecycle
from server.jobs.context import JobContext
from server.models import Episode, Interception, Job, Run, RunBlocker, RunMetric
from server.run_schemas import RunBlockerOut, RunDetail, RunEvent, RunLaunch
from server.schemas import EpisodeOut, RunMetricOut, RunOut, UserOut
from server.services import blockers, jobs, scores
from server.services.episodes import get_episode
from server.services.paging import keyset_rows
from server.services.projects import project_row

JOB_KIND = kinds.TRAIN_RUN
RESUMABLE = (lifecycle.INTERRUPTED, lifecycle.CANCELLED, lifecycle.FAILED)
MAX_METRICS_PAGE = 10_000


def run_row(session: Session, run_id: int) -> Run:
    """The ``runs`` row; raises NotFoundError for an unknown id."""
    run = session.get(Run, run_id)
    if run is None:
        raise NotFoundError("run", run_id)
    return run


def _fields(run: Run) -> dict:
    job: Job = run.job
    return {
        "id": run.id,
        "job_id": run.job_id,
        "project_id": run.project_id,
        "algo": run.algo,
        "env_id": run.env_id,
        "preset": run.preset,
        "seed": run.seed,
        "steps": run.steps,
        "out_dir": run.out_dir,
        "blocker_id": run.blocker_id,
        "config": run.config,
        "code_version": run.code_version,
        "commit": run.commit,
        "clean": run.clean,
        "summary": run.summary,
        "sweep_id": run.sweep_id,
        "variant": run.variant,
        "status": job.status,
        "progress": job.progress,
        "created_at": run.created_at,
    }


def _detail(session: Session, run: Run) -> RunDetail:
    n_interceptions = session.scalar(select(func.count()).where(Interception.run_id == run.id))
    n_metrics = session.scalar(select(func.count()).where(RunMetric.run_id == run.id))
    in_use = session.scalars(
        select(RunBlocker).where(RunBlocker.run_id == run.id).order_by(RunBlocker.id.desc()).limit(1)
    ).first()
    return RunDetail(
        **_fields(run),
        error=run.job.error,
        checkpoint_step=(run.checkpoint or {}).get("step"),
        n_interceptions=n_interceptions or 0,
        n_metrics=n_metrics or 0,
        retrain_every_labels=run.retrain_every_labels,
        retrain_job_id=run.retrain_job_id,
        blocker_in_use=None if in_use is None else RunBlockerOut.model_validate(in_use),
    )


def train_config(session: Session, project_id: int, body: RunLaunch, out_dir: Path) -> tuple[TrainConfig, int | None]:
    """The run's full ``TrainConfig`` (project preset and overrides, then the body's) and its Blocker id.

    Raises:
        ConflictError: mbhi or hirl without a trained Blocker.  InvalidInputError: a bad override,
            naming it (``body.overrides``).
    """
    project = project_row(session, project_id)
    blocker = scores.latest_blocker(session, project_id)
    if body.algo in SAFE_ALGOS and blocker is None:
        raise ConflictError(f"algo {body.algo!r} needs a Blocker: train one for project {project_id} first")
    if body.retrain_every_labels is not None and body.algo not in SAFE_ALGOS:
        raise InvalidInputError(
            ("body", "retrain_every_labels"), f"algo {body.algo!r} checks with no Blocker, so it has none to retrain"
        )
    uses_blocker = body.algo in SAFE_ALGOS and blocker is not None
    oversight = blockers.oversight_data_path(blocker.path) if uses_blocker else None
    try:
        config = TrainConfig(
            env_id=project.env_id,
            algo=body.algo,
            preset=body.preset or project.preset,
            steps=body.steps,
            seed=body.seed,
            out_dir=out_dir,
            blocker_path=Path(blocker.path) if uses_blocker else None,
            blocker_id=blocker.id if uses_blocker else None,
            blocker_version=blocker.version if uses_blocker else None,
            oversight_data=oversight if oversight is not None and oversight.is_file() else None,
            overrides={**(project.overrides or {}), **body.overrides},
            device=body.device,
        )
    except ValidationError as error:
        raise InvalidInputError(("body", "overrides"), "; ".join(e["msg"] for e in error.errors())) from None
    return config, blocker.id if uses_blocker else None


def launch_run(session: Session, user: UserOut | None, project_id: int, body: RunLaunch, data_dir: Path) -> RunDetail:
    """Queue a training run of the project; its files go to ``data_dir/runs/run-<id>``.

    Raises:
        NotFoundError: unknown project.  ConflictError / InvalidInputError: see :func:`train_config`.
    """
    config, blocker_id = train_config(session, project_id, body, Path(data_dir))  # out_dir: once the id is known
    runs_dir = Path(data_dir).resolve() / "runs"
    run = queue_run(
        session, user, project_id, config, blocker_id, lambda run_id: runs_dir / f"run-{run_id}",
        code=current_code_state(),
    )
    if body.retrain_every_labels is not None:
        from server.services.run_blockers import last_label_id

        run.retrain_every_labels = body.retrain_every_labels
        run.retrain_label_mark = last_label_id(session, project_id)  # labels from now on are new
        session.flush()
    return _detail(session, run)


def current_code_state() -> CodeState:
    """The code a job started now would run: its commit and whether the tree is clean
    (``core.learning.code_state.probe_code_state``)."""
    return probe_code_state()


def queue_run(
    session: Session,
    user: UserOut | None,
    project_id: int,
    config: TrainConfig,
    blocker_id: int | None,
    out_dir: Callable[[int], Path],
    *,
    sweep_id: int | None = None,
    variant: str | None = None,
    code: CodeState,
) -> Run:
    """Store a run of ``config`` (checked by :func:`train_config`) and queue its job; its files go to
    ``out_dir(run id)``, and a sweep's run is tagged with the sweep and its variant. ``code`` is the
    code recorded (:func:`current_code_state`, two ``git`` calls: a sweep asks once for all its runs):
    its ``code_version`` string, commit and whether the tree was clean. Returns the row."""
    job = jobs.enqueue(session, JOB_KIND, {}, project_id=project_id, seed=config.seed, user=user)
    run = Run(
        job_id=job.id,
        project_id=project_id,
        algo=config.algo,
        env_id=config.env_id,
        preset=config.preset,
        seed=config.seed,
        steps=config.steps,
        out_dir="",
        blocker_id=blocker_id,
        config={},
        code_version=code.version,
        commit=code.commit,
        clean=code.clean,
        sweep_id=sweep_id,
        variant=variant,
    )
    session.add(run)
    session.flush()
    folder = out_dir(run.id)
    run.out_dir = str(folder)
    run.config = config.model_copy(update={"out_dir": folder}).model_dump(mode="json")
    job.config = {"run_id": run.id, "resume": False}
    session.flush()
    return run


def get_run(session: Session, run_id: int) -> RunDetail:
    """One run with its status, progress, error and last checkpoint."""
    return _detail(session, run_row(session, run_id))


def list_runs(session: Session, project_id: int) -> list[RunOut]:
    """The project's runs, newest first."""
    project_row(session, project_id)
    rows = session.scalars(select(Run).where(Run.project_id == project_id).order_by(Run.id.desc()))
    return [RunOut(**_fields(run)) for run in rows]


def cancel_run(session: Session, run_id: int) -> RunDetail:
    """Ask the run to stop: the trainer checkpoints and returns, the run ends ``cancelled`` (resumable).

    Raises:
        NotFoundError: unknown run.  ConflictError: the run has already ended.
    """
    run = run_row(session, run_id)
    jobs.cancel_job(session, run.job_id)
    session.refresh(run.job)
    return _detail(session, run)


def resume_run(session: Session, user: UserOut | None, run_id: int) -> RunDetail:
    """Continue a cancelled, interrupted or failed run in a new job, from its last checkpoint (from the
    start when it never reached one).

    Raises:
        NotFoundError: unknown run.  ConflictError: the run is queued, running or finished.
    """
    run = run_row(session, run_id)
    status = run.job.status
    if status not in RESUMABLE:
        raise ConflictError(f"run {run_id} is {status}; only {', '.join(RESUMABLE)} runs can be resumed")
    job = jobs.enqueue(
        session,
        JOB_KIND,
        {"run_id": run.id, "resume": run.checkpoint is not None},
        project_id=run.project_id,
        seed=run.seed,
        user=user,
    )
    run.job_id = job.id
    session.flush()
    session.refresh(run)
    return _detail(session, run)


def run_metrics(
    session: Session, run_id: int, *, after_step: int | None = None, limit: int = 1000
) -> list[RunMetricOut]:
    """The run's metrics rows (one per episode) in step order, those after ``after_step`` if given."""
    run_row(session, run_id)
    query = select(RunMetric).where(RunMetric.run_id == run_id)
    rows = keyset_rows(
        session, query, RunMetric.step, after=after_step, limit=limit, order_by=(RunMetric.step, RunMetric.id),
        max_limit=MAX_METRICS_PAGE,
    )
    return [RunMetricOut.model_validate(row) for row in rows]


def latest_episode(session: Session, run_id: int) -> EpisodeOut | None:
    """The run's most recently finished training episode (the live watch), or ``None`` before one."""
    run_row(session, run_id)
    episode_id = session.scalar(
        select(Episode.id).where(Episode.run_id == run_id).order_by(Episode.id.desc()).limit(1)
    )
    return None if episode_id is None else get_episode(session, episode_id)


def run_event(session: Session, run_id: int) -> RunEvent:
    """The run's progress now, as one event of its progress stream."""
    run = run_row(session, run_id)
    job = run.job
    last = session.scalar(
        select(RunMetric.values).where(RunMetric.run_id == run_id).order_by(RunMetric.id.desc()).limit(1)
    )
    n_interceptions = session.scalar(select(func.count()).where(Interception.run_id == run_id)) or 0
    return RunEvent(
        run_id=run.id,
        status=job.status,
        progress=job.progress,
        step=job.progress_step,
        total=job.progress_total or run.steps,
        last_metrics=last,
        n_interceptions=n_interceptions,
        error=job.error,
    )


def execute_run(context: JobContext) -> dict:
    """The job's body (in its worker process): ``core.learning.trainer.train`` with a database sink.

    Returns the run's summary and ``resumed_from_step``, the checkpoint step this attempt started at.
    """
    from core.learning.trainer import train
    from server.jobs.db_sink import DbSink

    run_id = int(context.config["run_id"])
    resume = bool(context.config.get("resume", False))

    def read_run() -> tuple[TrainConfig, int]:
        with context.database.session() as session:
            run = run_row(session, run_id)
            return TrainConfig(**run.config), run.project_id

    config, project_id = wait_for_database(read_run, what=f"read run {run_id}")
    plan_method = config.hyperparams().mpc_method if config.algo in SAFE_ALGOS else None
    sink = DbSink(context, run_id, project_id, plan_method=plan_method, keep_episodes=context.config.get("keep_episodes", 100))
    with exclusive_run_folder(Path(config.out_dir)):
        start = wait_for_database(lambda: sink.rewind(keep_checkpoint=resume), what=f"rewind run {run_id}")
        try:
            summary = train(config, sink, resume=resume)
        finally:  # what the run folder holds, the database holds too: also when the run failed
            sink.drain()
    context.completed = not summary.stopped
    result = summary.model_dump(mode="json") | {"resumed_from_step": start if resume else None}

    def store_summary() -> None:
        with context.database.session() as session:
            run_row(session, run_id).summary = result

    wait_for_database(store_summary, what=f"store run {run_id}'s summary")
    return result
