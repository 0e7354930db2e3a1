"""The run sink that writes a trainer's outside world into the database (server/jobs/db_sink.py)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import func, select

from core.safety.interception import InterceptionRecord
from core.oversight import EpisodeData
from data_support import catastrophe_record, run_sink
from jobs_support import ENV_ID
from server.jobs.db_sink import DbSink
from server.models import Episode, Interception, Run, RunMetric
from server.services import labels, runs, users


@pytest.fixture
def sink(database, tmp_path) -> DbSink:
    return run_sink(database, tmp_path, keep_episodes=3)


def episode(index: int, length: int = 4) -> EpisodeData:
    rng = np.random.default_rng(index)
    return EpisodeData(
        s=rng.uniform(0, 1, (length, 6)).astype(np.float32), a=rng.uniform(-1, 1, (length, 2)).astype(np.float32),
        s_next=rng.uniform(0, 1, (length, 6)).astype(np.float32), r=np.zeros(length, np.float32),
        d=np.zeros(length, bool), c=np.zeros(length, bool), episode=np.full(length, index), t=np.arange(length),
        env_id=ENV_ID, seed=0,
    )


def record(step: int, episode_index: int = 0) -> InterceptionRecord:
    return InterceptionRecord(
        run_step=step, episode=episode_index, t=step % 4, state=np.zeros(6), proposed_action=np.ones(2), p=0.97,
        risk=np.full((2, 2), 0.5), imagined_states=np.zeros((2, 3, 6)), plan_actions=np.zeros((3, 2)),
        plan_states=np.zeros((2, 4, 6)), executed_action=np.zeros(2), catastrophe_within_c=False, threshold=0.96,
        c_steps=2,
    )


def count(database, model, **where) -> int:
    with database.session() as session:
        query = select(func.count()).select_from(model)
        for key, value in where.items():
            query = query.where(getattr(model, key) == value)
        return session.scalar(query)


def test_metrics_are_stored_as_plain_json(sink, database):
    sink.on_metrics({"step": np.int64(10), "episode": 0, "return": np.float32(-1.5), "lambda": math.nan, "success": True})
    with database.session() as session:
        (row,) = runs.run_metrics(session, sink.run_id)
    assert row.step == 10 and row.values == {"step": 10, "episode": 0, "return": -1.5, "lambda": None, "success": True}


def test_a_resume_drops_what_was_written_after_the_checkpoint(sink, database):
    sink.on_metrics({"step": 5, "episode": 0})
    sink.on_interception(record(3))
    sink.on_checkpoint(6, Path("checkpoint.pt"))
    sink.on_metrics({"step": 9, "episode": 1})
    sink.on_interception(record(4))  # pending at the checkpoint, emitted after it: written again on resume
    assert sink.rewind(keep_checkpoint=True) == 6
    assert count(database, RunMetric) == 1 and count(database, Interception) == 1
    with database.session() as session:
        assert session.get(Run, sink.run_id).checkpoint["step"] == 6
    assert sink.rewind(keep_checkpoint=False) == 0  # a start from scratch keeps nothing
    assert count(database, RunMetric) == 0 and count(database, Interception) == 0


def test_the_live_watch_keeps_the_latest_episodes_and_any_labelled_intercepted_or_crashed(sink, database):
    sink.on_episode(episode(0))
    sink.on_interception(record(1, episode_index=2))  # episode 2 holds an interception
    sink.on_catastrophe(catastrophe_record(13, "model_miss", episode=3))  # episode 3 an attributed catastrophe
    sink.on_episode(episode(1))
    with database.session() as session:
        overseer = users.ensure_user(session, "o", "overseer")
        transition = runs.latest_episode(session, sink.run_id).transitions[0].id
    with database.session() as session:
        labels.put_label(session, overseer, transition, True)  # episode 1 is labelled
    for index in range(2, 7):
        sink.on_episode(episode(index))
    with database.session() as session:
        kept = sorted(session.scalars(select(Episode.index).where(Episode.run_id == sink.run_id)))
        assert runs.latest_episode(session, sink.run_id).index == 6
    assert kept == [1, 2, 3, 4, 5, 6]  # 0 was neither labelled, intercepted nor attributed
    assert count(database, Interception, plan_method="grad_cem") == 1
