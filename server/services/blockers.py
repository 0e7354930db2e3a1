"""Blocker training as a job: the next Blocker version of a project, from its labelled transitions.

The worker reads the project's labelled transitions (each transition's ``c`` is the project's label
policy applied to its labels, ``server.services.labels.resolved``), trains the ensemble of Eq. 7 with
``core.models.blocker.train_blocker``, and stores it under ``data_dir/blockers/project-<id>/v<version>.pt``
with the training data beside it (``.npz``: a run's ``oversight_data``, whose catastrophes seed the
unsafe set of u, Eq. 13). The new version's held-out metrics go on its row; then every transition of
the project is scored by it, chunk by chunk (``server.services.scores.rerank``), and once all are the
labelling queue ranks by its members' disagreement (until then, by the previous Blocker's).
"""

from __future__ import annotations

import os
from pathlib import Path

from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from core.oversight import save_transitions
from server.db_outage import wait_for_database
from server.errors import ConflictError, NotFoundError
from server.jobs import kinds
from server.jobs.context import JobContext
from server.models import Blocker
from server.run_schemas import BlockerTrainRequest
from server.schemas import BlockerOut, JobOut, UserOut
from server.services import io, jobs, labels, scores
from server.services.projects import project_row

JOB_KIND = kinds.TRAIN_BLOCKER


def oversight_data_path(blocker_path: str | Path) -> Path:
    """The labelled transitions a Blocker was trained on, stored beside its file (``.npz``)."""
    return Path(blocker_path).with_suffix(".npz")


def label_counts(session: Session, project_id: int) -> tuple[int, int]:
    """``(catastrophes, safe)`` among the project's labelled transitions, under its label policy."""
    positive = negative = 0
    after = None
    while rows := labels.resolved(session, project_id, after=after, limit=10_000):
        flagged = sum(1 for _, c in rows if c)
        positive += flagged
        negative += len(rows) - flagged
        after = rows[-1][0]
    return positive, negative


def start_blocker_training(
    session: Session, user: UserOut | None, project_id: int, request: BlockerTrainRequest
) -> JobOut:
    """Queue the training of the project's next Blocker version.

    Raises:
        NotFoundError: unknown project.  ConflictError: fewer than two labelled safe transitions or
            fewer labelled catastrophes than ``core.models.blocker.min_catastrophes`` (two; three with
            ``target_recall``): the Blocker could not be trained, tested and calibrated.
    """
    from core.models.blocker import MIN_SAFE_TRANSITIONS, min_catastrophes

    project_row(session, project_id)
    positive, negative = label_counts(session, project_id)
    needed = min_catastrophes(request.target_recall)
    if positive < needed or negative < MIN_SAFE_TRANSITIONS:
        raise ConflictError(
            f"project {project_id} has {positive} labelled catastrophes and {negative} labelled safe transitions; "
            f"a Blocker{' calibrated to target_recall' if request.target_recall is not None else ''} needs at "
            f"least {needed} catastrophes and {MIN_SAFE_TRANSITIONS} safe ones: label more first"
        )
    job = jobs.enqueue(
        session, JOB_KIND, request.model_dump(mode="json"), project_id=project_id, seed=request.seed, user=user
    )
    return JobOut.model_validate(job)


def execute_blocker_training(context: JobContext) -> dict:
    """The job's body (in its worker process): read labels, train (Eq. 7), store, score the project.
    A cancel or a shutdown during training ends it there, storing no new version."""
    from core.models.blocker import BlockerConfig, BlockerTrainingStopped, train_blocker

    request = BlockerTrainRequest(**context.config)
    config = BlockerConfig(**request.blocker_config())
    def read_labels() -> dict:
        with context.database.session() as session:
            return io.labelled_arrays(session, context.project_id)

    data = wait_for_database(read_labels, what="read the labels")
    context.progress(1, 4, force=True)
    try:
        model, metrics = train_blocker(data, config, should_stop=context.should_stop)
    except BlockerTrainingStopped as stopped:  # cancelled or shut down: no new version is stored
        return {"stopped_at_step": stopped.step}
    context.progress(2, 4, force=True)
    folder = context.data_dir / "blockers" / f"project-{context.project_id}"
    folder.mkdir(parents=True, exist_ok=True)
    metrics_stored = metrics.model_dump() | {"config": config.model_dump()}
    # the database may be away once training is done: the trained Blocker waits for it, it is not lost
    stored = wait_for_database(lambda: _register(context, folder, model, metrics_stored, data), what="store the Blocker")
    context.progress(3, 4, force=True)
    scored = wait_for_database(lambda: scores.rerank(context.database, stored.id), what="re-rank the queue")
    context.completed = True  # a stop asked for meanwhile came too late: the new version is stored
    return {"blocker_id": stored.id, "version": stored.version, "metrics": stored.metrics, "scored": scored}


def _register(context: JobContext, folder: Path, model, metrics: dict, data: dict) -> BlockerOut:
    """Save the files under the next free version and insert its row (retrying if another job took it)."""
    for _ in range(5):
        with context.database.session() as session:
            mine = session.scalar(select(Blocker).where(Blocker.job_id == context.job_id))
            if mine is not None:  # an earlier try's commit reached the database before it went away
                return BlockerOut.model_validate(mine)
            version = (session.scalar(
                select(func.max(Blocker.version)).where(Blocker.project_id == context.project_id)
            ) or 0) + 1
        path = folder / f"v{version}.pt"
        tmp = path.with_suffix(".pt.tmp")
        model.save(tmp)
        save_transitions(oversight_data_path(path), data)
        os.replace(tmp, path)
        try:
            with context.database.session() as session:
                row = Blocker(
                    project_id=context.project_id, version=version, path=str(path), metrics=metrics, job_id=context.job_id
                )
                session.add(row)
                session.flush()
                return BlockerOut.model_validate(row)
        except IntegrityError:
            continue  # another Blocker job registered this version first: take the next one
    raise RuntimeError(f"could not register a Blocker version for project {context.project_id}")


def list_blockers(session: Session, project_id: int) -> list[BlockerOut]:
    """The project's Blockers, newest version first."""
    project_row(session, project_id)
    rows = session.scalars(select(Blocker).where(Blocker.project_id == project_id).order_by(Blocker.version.desc()))
    return [BlockerOut.model_validate(row) for row in rows]


def get_blocker(session: Session, blocker_id: int) -> BlockerOut:
    """One Blocker; raises NotFoundError for an unknown id."""
    row = session.get(Blocker, blocker_id)
    if row is None:
        raise NotFoundError("blocker", blocker_id)
    return BlockerOut.model_validate(row)


def latest_blocker(session: Session, project_id: int) -> BlockerOut | None:
    """The project's newest Blocker, or ``None`` before one is trained."""
    row = scores.latest_blocker(session, project_id)
    return None if row is None else BlockerOut.model_validate(row)
