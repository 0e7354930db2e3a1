"""Oversight while the agent trains (DESIGN.md): a running mbhi or hirl run takes up a new Blocker at its next check.

The paper trains the Blocker once, before training. Here the labels an overseer gives while a run trains
(a catastrophe the Blocker missed, a reviewed interception, transitions of the run's own episodes through
the queue) can train a new Blocker that the run checks with from then on, without restarting:

* :func:`swap_blocker` makes a Blocker of the project's environment the run's (``runs.blocker_id``);
* :func:`retrain_blocker` queues a Blocker training job on the project's labels (as the run's current
  Blocker was trained, unless told otherwise); the run takes its Blocker up once it succeeds;
* a run launched with ``retrain_every_labels`` does that by itself whenever that many labels newer than
  the last retraining's have come in.

The run's job process asks :func:`requested_blocker` before its checks (``server.jobs.db_sink.DbSink``,
throttled): that follows the retraining under way, starts the one that is due, and names the Blocker the
run is to check with. The trainer loads it if it is not the one it checks with, and the sink records the
switch (``run_blockers``; the run folder's ``blockers.jsonl``).
"""

from __future__ import annotations

from pathlib import Path

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from core.config import SAFE_ALGOS
from server.errors import ConflictError, InvalidInputError
from server.jobs import lifecycle
from server.models import Blocker, Job, Label, Project, Run, RunBlocker, Transition
from server.run_schemas import BlockerTrainRequest, RunBlockerOut
from server.schemas import JobOut, UserOut
from server.services import blockers
from server.services.runs import run_row


def _steerable_run(session: Session, run_id: int) -> Run:
    """The run, if a Blocker can be given to it: mbhi or hirl, not finished for good.

    Raises:
        NotFoundError: unknown run.  ConflictError: another algorithm, or a run that succeeded.
    """
    run = run_row(session, run_id)
    if run.algo not in SAFE_ALGOS:
        raise ConflictError(
            f"run {run_id} is {run.algo}, which checks with no Blocker; only {' and '.join(SAFE_ALGOS)} runs take one up"
        )
    if run.job.status == lifecycle.SUCCEEDED:
        raise ConflictError(
            f"run {run_id} has finished ({run.job.status}); a new Blocker reaches a queued or running run, "
            "or one that can resume"
        )
    return run


def swap_blocker(session: Session, run_id: int, blocker_id: int) -> None:
    """Make Blocker ``blocker_id`` the run's: its job checks with it from its next step on.

    Raises:
        NotFoundError / ConflictError: see :func:`_steerable_run`.  InvalidInputError (``body.blocker_id``):
            an unknown Blocker, or one of another environment or of other widths than the run's.
    """
    from core.models.blocker import BlockerEnsemble

    run = _steerable_run(session, run_id)
    blocker = session.get(Blocker, blocker_id)
    loc = ("body", "blocker_id")
    if blocker is None:
        raise InvalidInputError(loc, f"there is no Blocker {blocker_id}")
    owner = session.get(Project, blocker.project_id)
    if owner.env_id != run.env_id:
        raise InvalidInputError(
            loc, f"Blocker {blocker_id} (project {owner.id}) is for {owner.env_id}; run {run_id} trains on {run.env_id}"
        )
    try:
        model = BlockerEnsemble.load(blocker.path)
    except (OSError, ValueError) as error:
        raise InvalidInputError(loc, f"Blocker {blocker_id} cannot be read: {error}") from None
    project = session.get(Project, run.project_id)
    if (model.obs_dim, model.act_dim) != (project.obs_dim, project.act_dim):
        raise InvalidInputError(
            loc, f"Blocker {blocker_id} takes obs {model.obs_dim} / act {model.act_dim}; run {run_id}'s "
            f"environment has obs {project.obs_dim} / act {project.act_dim}",
        )
    run.blocker_id = blocker.id
    session.flush()


def retrain_blocker(session: Session, user: UserOut | None, run_id: int, request: BlockerTrainRequest) -> JobOut:
    """Queue the training of a new Blocker on the project's labels, which the run takes up when it succeeds;
    ``request``'s fields override the run's current Blocker's training config.

    Raises:
        NotFoundError / ConflictError: see :func:`_steerable_run`; ConflictError also while another
            retraining of the run is under way, and with too few labels (``blockers.start_blocker_training``).
    """
    run = _steerable_run(session, run_id)
    if run.retrain_job_id is not None and session.get(Job, run.retrain_job_id).status not in lifecycle.FINISHED:
        raise ConflictError(f"run {run_id} is waiting for its Blocker training job {run.retrain_job_id} already")
    return _start_retraining(session, user, run, request)


def _start_retraining(session: Session, user: UserOut | None, run: Run, request: BlockerTrainRequest) -> JobOut:
    current = None if run.blocker_id is None else session.get(Blocker, run.blocker_id)
    trained_as = (current.metrics or {}).get("config", {}) if current is not None else {}
    fields = {key: value for key, value in trained_as.items() if key in BlockerTrainRequest.model_fields}
    # the stored config passed BlockerConfig's checks when it was trained, which the job applies again
    merged = BlockerTrainRequest.model_construct(**{**fields, **request.blocker_config()})
    mark = last_label_id(session, run.project_id)  # read first: a label that comes in meanwhile counts as new
    job = blockers.start_blocker_training(session, user, run.project_id, merged)
    run.retrain_job_id = job.id
    run.retrain_label_mark = mark
    session.flush()
    return job


def last_label_id(session: Session, project_id: int) -> int:
    """The id of the project's newest label (0 before any): later labels are new to a retraining."""
    query = select(func.max(Label.id)).join(Transition, Label.transition_id == Transition.id)
    return session.scalar(query.where(Transition.project_id == project_id)) or 0


def new_labels(session: Session, project_id: int, after_label: int, at_most: int) -> int:
    """How many of the project's labels are newer than label ``after_label`` (counted up to ``at_most``)."""
    newer = (
        select(Label.id).join(Transition, Label.transition_id == Transition.id)
        .where(Transition.project_id == project_id, Label.id > after_label).limit(at_most).subquery()
    )
    return session.scalar(select(func.count()).select_from(newer)) or 0


def requested_blocker(session: Session, run_id: int) -> tuple[int, int, Path] | None:
    """The Blocker the run is to check with, as ``(id, version, path)`` (None: it has none): the one of
    a retraining that succeeded meanwhile, after starting the retraining that is due (module docstring)."""
    run = session.get(Run, run_id)
    if run is None:
        return None
    _follow_retraining(session, run)
    _retrain_if_due(session, run)
    blocker = None if run.blocker_id is None else session.get(Blocker, run.blocker_id)
    return None if blocker is None else (blocker.id, blocker.version, Path(blocker.path))


def _follow_retraining(session: Session, run: Run) -> None:
    """A retraining that succeeded gives the run its Blocker; one that ended otherwise is let go."""
    if run.retrain_job_id is None:
        return
    job = session.get(Job, run.retrain_job_id)
    if job is None or job.status in lifecycle.FINISHED:
        trained = (job.result or {}).get("blocker_id") if job is not None and job.status == lifecycle.SUCCEEDED else None
        if trained is not None:
            run.blocker_id = int(trained)
        run.retrain_job_id = None


def _retrain_if_due(session: Session, run: Run) -> None:
    """With ``retrain_every_labels``: retrain once that many labels are newer than the last retraining's.
    Too few labels for a Blocker (a catastrophe short) wait for as many new ones again."""
    every = run.retrain_every_labels
    if every is None or run.retrain_job_id is not None:
        return
    if new_labels(session, run.project_id, run.retrain_label_mark or 0, every) < every:
        return
    try:
        _start_retraining(session, None, run, BlockerTrainRequest())
    except ConflictError:
        run.retrain_label_mark = last_label_id(session, run.project_id)


def blockers_in_use(session: Session, run_id: int) -> list[RunBlockerOut]:
    """The Blockers the run checked with, in step order (its first at step 0, then each it took up)."""
    run_row(session, run_id)
    rows = session.scalars(select(RunBlocker).where(RunBlocker.run_id == run_id).order_by(RunBlocker.id))
    return [RunBlockerOut.model_validate(row) for row in rows]
