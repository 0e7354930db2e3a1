"""A :class:`core.learning.sink.RunSink` that writes a training run's outside world into the database.

The trainer (``core.learning.trainer.train``) runs in a job's worker process and calls this sink in its loop:
progress goes on the job row, each metrics row into ``run_metrics``, each finished training episode
into ``episodes``/``transitions`` (the live watch, and where an overseer flags a missed catastrophe),
each interception (Eq. 11's look-ahead and Algorithm 1's plan) into ``interceptions``, each attributed
catastrophe (``core.safety.attribution``) into ``catastrophes``, each Blocker the run checks with into
``run_blockers``; both records name the Blocker version of their check. Before the checks it reads, at most
every ``blocker_poll_s`` seconds, which Blocker the run is to check with
(``server.services.run_blockers.requested_blocker``). Every callback is one short transaction.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from sqlalchemy import delete, exists, func, select, update

from server.jobs.context import JobContext
from core.safety.blocker_version import BlockerFile, BlockerVersion, blocker_version_of
from server.models import Catastrophe, Episode, Interception, Label, Run, RunBlocker, RunMetric, Transition
from server.services import run_blockers
from server.services.episodes import add_episode

if TYPE_CHECKING:
    from core.safety.attribution import CatastropheRecord
    from core.safety.interception import InterceptionRecord
    from core.oversight import EpisodeData

RUN_EPISODE_SOURCE = "run"
BLOCKER_POLL_S = 1.0


def blocker_columns(version: BlockerVersion | None) -> dict[str, Any]:
    """The columns that name the Blocker of a check (all None for a record without one)."""
    if version is None:
        return {"blocker_id": None, "blocker_version": None, "blocker_sha256": None}
    return {"blocker_id": version.id, "blocker_version": version.version, "blocker_sha256": version.sha256}


def json_safe(value: Any) -> Any:
    """A metrics value as plain JSON: numpy scalars unwrapped, NaN and infinities as ``None``."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Path):
        return str(value)
    return value


class DbSink:
    """Writes one run's progress, metrics, episodes, interceptions and checkpoints to the database.

    Args:
        context: the job's context (its database, progress writes and stop event).
        run_id: the ``runs`` row. project_id: the run's project (its episodes are stored there).
        plan_method: the MPC optimiser of the run (``InterceptionRecord`` does not carry it).
        keep_episodes: the live watch keeps this many of the run's latest episodes; older ones go unless
            they hold a label, an interception or an attributed catastrophe (what review, the replays
            and the next Blocker need).
        blocker_poll_s: the least time between two reads of the Blocker the run is to check with.
    """

    def __init__(
        self, context: JobContext, run_id: int, project_id: int, *, plan_method: str | None, keep_episodes: int = 100,
        blocker_poll_s: float = BLOCKER_POLL_S,
    ) -> None:
        self.context = context
        self.blocker_poll_s = blocker_poll_s
        self._polled_at: float | None = None
        self._requested: BlockerFile | None = None
        self._versions: dict[int, BlockerVersion] = {}  # by Blocker id: its file's checksum read once
        self.database = context.database
        self.run_id = run_id
        self.project_id = project_id
        self.plan_method = plan_method
        self.keep_episodes = keep_episodes

    def rewind(self, *, keep_checkpoint: bool) -> int:
        """Before an attempt of the run: drop the metrics rows and interceptions written after the last
        checkpoint (a resume: the trainer writes those steps again, as it cuts its own files back to
        it), or all of them (a start from scratch). Returns the step the attempt starts from."""
        with self.database.session() as session:
            run = session.get(Run, self.run_id)
            checkpoint = (run.checkpoint or {}) if keep_checkpoint else {}
            if not keep_checkpoint:
                run.checkpoint = None
            last_metric = checkpoint.get("last_metric_id") or 0
            last_interception = checkpoint.get("last_interception_id") or 0
            last_catastrophe = checkpoint.get("last_catastrophe_id") or 0
            last_blocker = checkpoint.get("last_run_blocker_id") or 0
            session.execute(delete(RunBlocker).where(RunBlocker.run_id == self.run_id, RunBlocker.id > last_blocker))
            session.execute(delete(RunMetric).where(RunMetric.run_id == self.run_id, RunMetric.id > last_metric))
            session.execute(
                delete(Interception).where(Interception.run_id == self.run_id, Interception.id > last_interception)
            )
            session.execute(
                delete(Catastrophe).where(Catastrophe.run_id == self.run_id, Catastrophe.id > last_catastrophe)
            )
        return int(checkpoint.get("step", 0))

    # -- core.learning.sink.RunSink -------------------------------------------------------------------------

    def on_progress(self, step: int, total: int) -> None:
        """Env steps done of the run's total, on the job row (throttled by the context)."""
        self.context.progress(step, total)

    def on_metrics(self, row: dict) -> None:
        """One row of metrics.csv (an episode's end)."""
        values = json_safe(dict(row))
        with self.database.session() as session:
            session.add(
                RunMetric(run_id=self.run_id, step=int(row["step"]), episode=int(row["episode"]), values=values)
            )

    def on_episode(self, episode: EpisodeData) -> None:
        """A finished training episode, stored for the live watch (and for flagging missed catastrophes)."""
        index = int(episode.episode[0]) if len(episode) else 0
        arrays = {key: value for key, value in episode.arrays().items() if key not in ("c", "episode")}
        with self.database.session() as session:
            add_episode(
                session,
                self.project_id,
                arrays,
                index=index,
                source=RUN_EPISODE_SOURCE,
                seed=episode.seed,
                run_id=self.run_id,
            )
        self._prune_episodes()

    def on_interception(self, record: InterceptionRecord) -> None:
        """An interception whose outcome (``catastrophe_within_c``) is known."""
        with self.database.session() as session:
            session.add(
                Interception(
                    run_id=self.run_id,
                    run_step=record.run_step,
                    episode=record.episode,
                    t=record.t,
                    state=np.asarray(record.state),
                    proposed_action=np.asarray(record.proposed_action),
                    p=float(record.p),
                    risk=np.asarray(record.risk),
                    imagined_states=np.asarray(record.imagined_states),
                    plan_actions=np.asarray(record.plan_actions),
                    plan_states=np.asarray(record.plan_states),
                    executed_action=np.asarray(record.executed_action),
                    catastrophe_within_c=record.catastrophe_within_c,
                    threshold=float(record.threshold),
                    c_steps=int(record.c_steps),
                    plan_method=self.plan_method,
                    **blocker_columns(record.blocker),
                )
            )

    def on_catastrophe(self, record: CatastropheRecord) -> None:
        """A catastrophe after the random frames with its cause and its window's checks."""
        with self.database.session() as session:
            session.add(
                Catastrophe(
                    run_id=self.run_id, run_step=record.run_step, episode=record.episode, t=record.t,
                    cause=record.cause, blocker_score=float(record.blocker_score), threshold=float(record.threshold),
                    c_steps=int(record.c_steps), record=json_safe(record.to_dict()), **blocker_columns(record.blocker),
                )
            )

    def on_checkpoint(self, step: int, path: Path) -> None:
        """A checkpoint at ``step``: what a resume continues from, and the last rows written before it."""
        with self.database.session() as session:
            last_metric = session.scalar(select(func.max(RunMetric.id)).where(RunMetric.run_id == self.run_id))
            last_interception = session.scalar(
                select(func.max(Interception.id)).where(Interception.run_id == self.run_id)
            )
            last_catastrophe = session.scalar(select(func.max(Catastrophe.id)).where(Catastrophe.run_id == self.run_id))
            last_blocker = session.scalar(select(func.max(RunBlocker.id)).where(RunBlocker.run_id == self.run_id))
            checkpoint = {
                "step": int(step),
                "path": str(path),
                "last_metric_id": last_metric,
                "last_interception_id": last_interception,
                "last_catastrophe_id": last_catastrophe,
                "last_run_blocker_id": last_blocker,
            }
            session.execute(update(Run).where(Run.id == self.run_id).values(checkpoint=checkpoint))

    def should_stop(self) -> bool:
        """A cancel (or the server's shutdown) was requested: the trainer checkpoints and returns."""
        return self.context.should_stop()

    def requested_blocker(self, current: BlockerVersion) -> BlockerFile | None:
        """The Blocker the run is to check with (``server.services.run_blockers.requested_blocker``), read
        at most every ``blocker_poll_s`` seconds; None while it is ``current``."""
        now = time.monotonic()
        if self._polled_at is None or now - self._polled_at >= self.blocker_poll_s:
            self._polled_at = now
            with self.database.session() as session:
                found = run_blockers.requested_blocker(session, self.run_id)
            self._requested = None if found is None else self._file(*found)
        requested = self._requested
        return None if requested is None or requested.version == current else requested

    def _file(self, blocker_id: int, version: int, path: Path) -> BlockerFile:
        if blocker_id not in self._versions:
            self._versions[blocker_id] = blocker_version_of(path, id=blocker_id, version=version)
        return BlockerFile(version=self._versions[blocker_id], path=path)

    def on_blocker(self, step: int, version: BlockerVersion) -> None:
        """The run checks with ``version`` from ``step`` on."""
        with self.database.session() as session:
            session.add(RunBlocker(run_id=self.run_id, run_step=int(step), **blocker_columns(version)))

    # -- housekeeping ------------------------------------------------------------------------------

    def _prune_episodes(self) -> None:
        latest = (
            select(Episode.id)
            .where(Episode.run_id == self.run_id)
            .order_by(Episode.id.desc())
            .limit(self.keep_episodes)
        )
        labelled = exists().where(Label.transition_id == Transition.id, Transition.episode_id == Episode.id)
        intercepted = exists().where(Interception.run_id == self.run_id, Interception.episode == Episode.index)
        crashed = exists().where(Catastrophe.run_id == self.run_id, Catastrophe.episode == Episode.index)
        with self.database.session() as session:
            session.execute(
                delete(Episode).where(
                    Episode.run_id == self.run_id,
                    Episode.id.not_in(latest),
                    ~labelled,
                    ~intercepted,
                    ~crashed,
                )
                .execution_options(synchronize_session=False)
            )
