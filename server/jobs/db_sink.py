"""A :class:`core.learning.sink.RunSink` that writes a training run's outside world into the database.

The trainer (``core.learning.trainer.train``) runs in a job's worker process and calls this sink in its loop:
progress goes on the job row, each metrics row into ``run_metrics``, each finished training episode
into ``episodes``/``transitions`` (the live watch, and where an overseer flags a missed catastrophe),
each interception (Eq. 11's look-ahead and Algorithm 1's plan) into ``interceptions``, each attributed
catastrophe (``core.safety.attribution``) into ``catastrophes``, each Blocker the run checks with into
``run_blockers``; both records name the Blocker version of their check. Before the checks it reads, at most
every ``blocker_poll_s`` seconds, which Blocker the run is to check with
(``server.services.run_blockers.requested_blocker``; while the database is away, the one it has). Every
write is one short transaction, sent through the job's :class:`~server.jobs.db_outbox.Outbox`: while the
database is away the writes wait there, in order, and the run trains on; :meth:`DbSink.drain` writes them
before the job ends.
"""

from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from sqlalchemy import delete, exists, func, select, update

from server.jobs.context import JobContext
from core.safety.blocker_version import BlockerFile, BlockerVersion, blocker_version_of
from server.db_outage import is_outage
from server.jobs.db_outbox import Outbox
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
        self.outbox = Outbox(self.database)

    def drain(self) -> None:
        """Wait until every write the run made is in the database (the job's last act, also on failure)."""
        self.outbox.drain()

    def rewind(self, *, keep_checkpoint: bool) -> int:
        """Before an attempt of the run: drop the metrics rows and interceptions written after the last
        checkpoint (a resume: the trainer writes those steps again, as it cuts its own files back to
        it), or all of them (a start from scratch); a resume first stores what the run folder's
        checkpoint counts and the database lacks (:meth:`_catch_up`). Returns the step the attempt
        starts from."""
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
            if keep_checkpoint:
                checkpoint = self._catch_up(session, Path(run.out_dir), checkpoint)
        return int(checkpoint.get("step", 0))

    def _catch_up(self, session, folder: Path, checkpoint: dict) -> dict:
        """Store the records the run folder's checkpoint counts that the database lacks; returns the
        checkpoint the database then holds.

        The folder's checkpoint is ahead of the database's when the worker stopped while writes made
        before it still waited for the database (``server.jobs.db_outbox``: killed during an outage).
        The database's rows are then a prefix of the folder's records (the outbox keeps their order), so
        the missing ones are the folder's next lines up to the counts its checkpoint kept."""
        path = folder / "checkpoint.pt"
        if not path.is_file():
            return checkpoint
        import torch  # the worker of a run has it loaded; mmap reads the counters, not the tensors

        saved = torch.load(path, map_location="cpu", weights_only=False, mmap=True)
        if int(saved["step"]) <= int(checkpoint.get("step", 0)):
            return checkpoint
        from core.safety.attribution import CatastropheRecord
        from core.safety.interception import InterceptionRecord

        with open(folder / "metrics.csv", newline="") as handle:
            rows = list(csv.DictReader(handle))
        for row in rows[self._count(session, RunMetric) : saved["metric_rows"]]:
            values = json_safe({key: _number(value) for key, value in row.items()})
            session.add(RunMetric(run_id=self.run_id, step=values["step"], episode=values["episode"], values=values))
        for line in _lines(folder / "interceptions.jsonl")[self._count(session, Interception) : saved["interception_lines"]]:
            session.add(self._interception(InterceptionRecord(**json.loads(line))))
        catastrophes = _lines(folder / "catastrophes.jsonl")
        for line in catastrophes[self._count(session, Catastrophe) : saved.get("catastrophe_lines", 0)]:
            session.add(self._catastrophe(CatastropheRecord(**json.loads(line))))
        session.flush()
        return self._record_checkpoint(session, int(saved["step"]), path)

    def _count(self, session, model) -> int:
        return session.scalar(select(func.count()).select_from(model).where(model.run_id == self.run_id)) or 0

    # -- core.learning.sink.RunSink -------------------------------------------------------------------------

    def on_progress(self, step: int, total: int) -> None:
        """Env steps done of the run's total, on the job row (throttled by the context)."""
        self.context.progress(step, total)

    def on_metrics(self, row: dict) -> None:
        """One row of metrics.csv (an episode's end)."""
        values = json_safe(dict(row))
        step, episode = int(row["step"]), int(row["episode"])
        self.outbox.put(
            f"metrics of episode {episode}",
            lambda session: session.add(RunMetric(run_id=self.run_id, step=step, episode=episode, values=values)),
            lambda session: self._stored(session, RunMetric, RunMetric.step == step, RunMetric.episode == episode),
        )

    def on_episode(self, episode: EpisodeData) -> None:
        """A finished training episode, stored for the live watch (and for flagging missed catastrophes)."""
        index = int(episode.episode[0]) if len(episode) else 0
        arrays = {key: value for key, value in episode.arrays().items() if key not in ("c", "episode")}
        seed = episode.seed
        self.outbox.put(
            f"episode {index}",
            lambda session: add_episode(
                session, self.project_id, arrays, index=index, source=RUN_EPISODE_SOURCE, seed=seed, run_id=self.run_id
            ),
            lambda session: self._stored(session, Episode, Episode.index == index),
        )
        self.outbox.put("pruning the run's old episodes", self._prune_episodes)

    def on_interception(self, record: InterceptionRecord) -> None:
        """An interception whose outcome (``catastrophe_within_c``) is known."""
        self._put_record("interception", lambda: self._interception(record), Interception, record.run_step)

    def _interception(self, record: InterceptionRecord) -> Interception:
        return Interception(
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

    def on_catastrophe(self, record: CatastropheRecord) -> None:
        """A catastrophe after the random frames with its cause and its window's checks."""
        self._put_record("catastrophe", lambda: self._catastrophe(record), Catastrophe, record.run_step)

    def _catastrophe(self, record: CatastropheRecord) -> Catastrophe:
        return Catastrophe(
            run_id=self.run_id, run_step=record.run_step, episode=record.episode, t=record.t,
            cause=record.cause, blocker_score=float(record.blocker_score), threshold=float(record.threshold),
            c_steps=int(record.c_steps), record=json_safe(record.to_dict()), **blocker_columns(record.blocker),
        )

    def on_checkpoint(self, step: int, path: Path) -> None:
        """A checkpoint at ``step``: what a resume continues from, and the last rows written before it
        (after every write the run made before it: the outbox keeps their order)."""
        self.outbox.put(f"checkpoint at step {step}", lambda session: self._record_checkpoint(session, step, path))

    def _record_checkpoint(self, session, step: int, path: Path) -> dict:
        last_metric = session.scalar(select(func.max(RunMetric.id)).where(RunMetric.run_id == self.run_id))
        last_interception = session.scalar(select(func.max(Interception.id)).where(Interception.run_id == self.run_id))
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
        return checkpoint

    def should_stop(self) -> bool:
        """A cancel (or the server's shutdown) was requested: the trainer checkpoints and returns."""
        return self.context.should_stop()

    def requested_blocker(self, current: BlockerVersion) -> BlockerFile | None:
        """The Blocker the run is to check with (``server.services.run_blockers.requested_blocker``), read
        at most every ``blocker_poll_s`` seconds; None while it is ``current``."""
        now = time.monotonic()
        if self._polled_at is None or now - self._polled_at >= self.blocker_poll_s:
            self._polled_at = now
            try:
                with self.database.session() as session:
                    found = run_blockers.requested_blocker(session, self.run_id)
            except Exception as error:  # noqa: BLE001 -- the database away: check on with the Blocker it has
                if not is_outage(error):
                    raise
                return None
            self._requested = None if found is None else self._file(*found)
        requested = self._requested
        return None if requested is None or requested.version == current else requested

    def _file(self, blocker_id: int, version: int, path: Path) -> BlockerFile:
        if blocker_id not in self._versions:
            self._versions[blocker_id] = blocker_version_of(path, id=blocker_id, version=version)
        return BlockerFile(version=self._versions[blocker_id], path=path)

    def on_blocker(self, step: int, version: BlockerVersion) -> None:
        """The run checks with ``version`` from ``step`` on."""
        self._put_record("Blocker", lambda: RunBlocker(run_id=self.run_id, run_step=int(step), **blocker_columns(version)),
                         RunBlocker, step)

    # -- housekeeping ------------------------------------------------------------------------------

    def _put_record(self, what: str, row, model, run_step: int) -> None:
        """Store ``row()``, a ``model`` row of the record at ``run_step``, through the outbox (once)."""
        self.outbox.put(
            f"{what} at step {run_step}",
            lambda session: session.add(row()),
            lambda session: self._stored(session, model, model.run_step == run_step),
        )

    def _stored(self, session, model, *where) -> bool:
        """Whether a row of ``model`` of this run matching ``where`` is stored (a retried write's check)."""
        return session.scalar(select(exists().where(model.run_id == self.run_id, *where))) is True

    def _prune_episodes(self, session) -> None:
        latest = (
            select(Episode.id)
            .where(Episode.run_id == self.run_id)
            .order_by(Episode.id.desc())
            .limit(self.keep_episodes)
        )
        labelled = exists().where(Label.transition_id == Transition.id, Transition.episode_id == Episode.id)
        intercepted = exists().where(Interception.run_id == self.run_id, Interception.episode == Episode.index)
        crashed = exists().where(Catastrophe.run_id == self.run_id, Catastrophe.episode == Episode.index)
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


def _number(text: str) -> int | float | None:
    """A metrics.csv cell as the number the trainer wrote (an int where it has no point; None where it
    wrote none, as ``blocker_version`` of a run without a versioned Blocker)."""
    if text == "":
        return None
    try:
        return int(text)
    except ValueError:
        return float(text)


def _lines(path: Path) -> list[str]:
    """The whole lines of a records file (none when it does not exist)."""
    if not path.is_file():
        return []
    return [line for line in path.read_text().splitlines(keepends=True) if line.endswith("\n")]
