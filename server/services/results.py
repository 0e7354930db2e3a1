"""A project's results from its runs in the database: the table ``mbhi compare`` prints and the curves of
Figures 5 and 6, computed as ``core.evaluation.run_compare`` computes them from run folders.

Each run's records (:class:`core.evaluation.run_compare.RunRecords`) are built from its rows: its stored
``TrainConfig`` (and the random frames its hyper-parameters resolve to), its metrics rows (the columns of
``metrics.csv``, one per finished episode) and, for runs with a safety layer (mbhi, hirl), the counts per
cause of its catastrophes table. Unfinished runs count with what they have written so far; a run
without a finished episode is left out and named in :attr:`ProjectResults.waiting`.
:func:`results_version` is the cheap check a poller makes before recomputing.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from core.config import SAFE_ALGOS, TrainConfig
from core.evaluation.run_compare import GroupCurves, RunRecords, RunResult, compare, group_curves, summarize
from core.safety.attribution import CAUSES
from server.models import Catastrophe, Run, RunMetric
from server.services.catastrophes import count_by_cause
from server.services.projects import project_row

WINDOW = 20
"""Episodes the final return, the success rate and the return curve average over (``mbhi compare``'s default)."""


@dataclass(frozen=True)
class ProjectResults:
    """A project's runs compared (see the module docstring).

    Attributes:
        project_id: the project.
        window: episodes the final figures and the return curve average over.
        run_ids: the runs with a finished episode, in the order of ``results``.
        results: their end states so far.
        rows: ``core.evaluation.run_compare.compare`` of them (one per algorithm and variant).
        curves: their return and cumulative catastrophes per algorithm and variant, the seeds' mean and
            95% bootstrap band, on a grid up to the group's shortest run so far.
        waiting: the runs without a finished episode yet.
    """

    project_id: int
    window: int
    run_ids: list[int]
    results: list[RunResult]
    rows: list[dict]
    curves: list[GroupCurves]
    waiting: list[int]


def run_records(session: Session, run: Run) -> RunRecords:
    """The records of one run as a run folder would hold them (``config.json``'s payload with its code's
    version, commit and clean tree, the metrics rows in step order, the catastrophes per cause for mbhi
    and hirl)."""
    hyperparams = TrainConfig.model_construct(**run.config).hyperparams()  # stored at launch, validated then
    metrics = session.scalars(
        select(RunMetric.values).where(RunMetric.run_id == run.id).order_by(RunMetric.step, RunMetric.id)
    ).all()
    causes = None
    if run.algo in SAFE_ALGOS:
        causes = dict.fromkeys(CAUSES, 0) | count_by_cause(session, run.id)
    return RunRecords(
        out_dir=Path(run.out_dir),
        config={"config": run.config, "hyperparams": {"random_frames": hyperparams.random_frames},
                "code_version": run.code_version, "commit": run.commit, "clean": run.clean},
        metrics=metrics,
        causes=causes,
    )


def project_results(session: Session, project_id: int, window: int = WINDOW, points: int = 200) -> ProjectResults:
    """The project's runs compared across seeds, finished or not (see :class:`ProjectResults`).

    Raises:
        NotFoundError: unknown project.
    """
    project_row(session, project_id)
    runs = session.scalars(select(Run).where(Run.project_id == project_id).order_by(Run.id)).all()
    records = {run.id: run_records(session, run) for run in runs}
    kept = [run_id for run_id, record in records.items() if record.metrics]
    results = [summarize(records[run_id], window) for run_id in kept]
    return ProjectResults(
        project_id=project_id,
        window=window,
        run_ids=kept,
        results=results,
        rows=compare(results),
        curves=group_curves([records[run_id] for run_id in kept], window, points),
        waiting=[run_id for run_id in records if run_id not in kept],
    )


def results_version(session: Session, project_id: int) -> tuple[tuple[int, int, int, int], ...]:
    """What the project's results are computed from, in brief: per run, its id, its number of metrics rows,
    its latest metrics row's id and its number of catastrophes. Equal versions give equal results.

    Raises:
        NotFoundError: unknown project.
    """
    project_row(session, project_id)
    rows, latest, catastrophes = (
        select(aggregate).where(column == Run.id).correlate(Run).scalar_subquery()
        for aggregate, column in (
            (func.count(RunMetric.id), RunMetric.run_id),
            (func.coalesce(func.max(RunMetric.id), 0), RunMetric.run_id),
            (func.count(Catastrophe.id), Catastrophe.run_id),
        )
    )
    query = select(Run.id, rows, latest, catastrophes).where(Run.project_id == project_id).order_by(Run.id)
    return tuple(tuple(row) for row in session.execute(query))
