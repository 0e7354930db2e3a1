"""server/jobs/db_outbox.py through the run sink: while the database is locked past its busy timeout by
another process, a run's writes wait in order; once it is free they are written, in order and once."""

from __future__ import annotations

import csv
import itertools
import sqlite3

import pytest
from sqlalchemy import func, select
from sqlalchemy.exc import OperationalError

from data_support import run_sink
from server.db import Database
from server.jobs.db_outbox import Outbox
from server.models import Run, RunMetric


@pytest.fixture
def locked_database(tmp_path):
    path = tmp_path / "mbhi.db"
    database = Database(f"sqlite:///{path}", busy_timeout_ms=200)
    database.upgrade()
    yield path, database
    database.dispose()


def _metrics(step: int, episode: int) -> dict:
    return {"step": step, "episode": episode, "return": float(episode), "success": 0}


def test_a_run_s_writes_wait_for_a_locked_database_and_land_in_order(locked_database, tmp_path, sqlite_write_lock):
    path, database = locked_database
    sink = run_sink(database, tmp_path / "run")
    sink.on_metrics(_metrics(10, 0))
    with sqlite_write_lock(path):
        for episode in (1, 2):
            sink.on_metrics(_metrics(10 * (episode + 1), episode))  # returns at once: the write waits
        sink.on_checkpoint(30, tmp_path / "run" / "checkpoint.pt")
        assert len(sink.outbox) == 3
        with database.session() as session:  # reads go on under the lock (WAL)
            assert session.scalar(select(func.count()).select_from(RunMetric)) == 1
    sink.drain()
    assert len(sink.outbox) == 0
    with database.session() as session:
        rows = session.execute(select(RunMetric.id, RunMetric.episode).order_by(RunMetric.id)).all()
        checkpoint = session.scalar(select(Run.checkpoint).where(Run.id == sink.run_id))
    assert [episode for _, episode in rows] == [0, 1, 2]
    assert checkpoint["step"] == 30 and checkpoint["last_metric_id"] == rows[-1][0]  # written after the rows


def test_a_write_whose_commit_landed_before_the_error_is_not_repeated(locked_database, tmp_path):
    _, database = locked_database
    run_id = run_sink(database, tmp_path / "run").run_id
    row = dict(run_id=run_id, step=1, episode=0, values={})
    ticks = itertools.count(0, 100)
    outbox = Outbox(database, clock=lambda: next(ticks))  # each try well after the pause
    calls = []

    def write(session):
        calls.append(len(calls))
        if len(calls) == 1:  # the commit reaches the file, then the connection fails before it answers
            with database.session() as other:
                other.add(RunMetric(**row))
            raise OperationalError("COMMIT", None, sqlite3.OperationalError("disk I/O error"))
        session.add(RunMetric(**row))

    def written(session):
        return session.scalar(select(func.count()).select_from(RunMetric).where(RunMetric.step == 1)) > 0

    outbox.put("metrics", write, written)
    assert len(outbox) == 1
    assert outbox.flush() and len(calls) == 1
    with database.session() as session:
        assert session.scalar(select(func.count()).select_from(RunMetric)) == 1


def test_an_error_that_is_not_an_outage_is_raised(locked_database):
    _, database = locked_database
    outbox = Outbox(database)

    def broken(session):
        raise ValueError("a bug in the write")

    with pytest.raises(ValueError, match="a bug"):
        outbox.put("metrics", broken)


class _LockedAfterFirstCheckpoint:
    """Wraps a run's sink: once its first checkpoint is recorded, another process locks the database for
    the rest of the run, so every later write waits in the outbox; the run then ends without draining
    it, as a worker killed during an outage would."""

    def __init__(self, sink, lock):
        self.sink, self.lock, self.held = sink, lock, False

    def __getattr__(self, name):
        return getattr(self.sink, name)

    def on_checkpoint(self, step, path) -> None:
        self.sink.on_checkpoint(step, path)
        if not self.held:
            self.lock.__enter__()
            self.held = True


def test_a_resume_stores_what_a_worker_killed_during_an_outage_left_in_its_folder(
    locked_database, tmp_path, sqlite_write_lock
):
    from core.config import TrainConfig
    from core.learning.trainer import train

    path, database = locked_database
    out = tmp_path / "run"
    sink = run_sink(database, out)
    quick = dict(random_frames=1_000, checkpoint_every=250, hidden=16, n_layers=1, buffer_size=5_000)
    config = TrainConfig(env_id="mbhi/PuckWorld-L-v0", algo="steve", steps=700, seed=3, out_dir=out, overrides=quick)
    lock = sqlite_write_lock(path)
    wrapped = _LockedAfterFirstCheckpoint(sink, lock)
    train(config, wrapped)
    lock.__exit__(None, None, None)
    assert len(sink.outbox) > 0  # the writes after step 250 never reached the database
    with database.session() as session:
        assert session.scalar(select(Run.checkpoint).where(Run.id == sink.run_id))["step"] == 250

    again = type(sink)(sink.context, sink.run_id, sink.project_id, plan_method=None)  # the resumed job's sink
    assert again.rewind(keep_checkpoint=True) == 700
    with open(out / "metrics.csv", newline="") as handle:
        folder = [(int(r["step"]), int(r["episode"]), float(r["return"])) for r in csv.DictReader(handle)]
    with database.session() as session:
        stored = session.execute(select(RunMetric.step, RunMetric.episode, RunMetric.values)
                                 .where(RunMetric.run_id == sink.run_id).order_by(RunMetric.id)).all()
        checkpoint = session.scalar(select(Run.checkpoint).where(Run.id == sink.run_id))
    assert len(folder) == 3 and [(s, e, v["return"]) for s, e, v in stored] == folder
    assert checkpoint["step"] == 700
