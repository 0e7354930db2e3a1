"""A run's attributed catastrophes (core.safety.attribution) through the sink into the database and out over
REST: listed by cause, read whole, dropped with what a resume writes again."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from data_support import catastrophe_record, run_sink
from server.jobs.db_sink import DbSink


@pytest.fixture
def sink(api, tmp_path) -> DbSink:
    return run_sink(api.database, tmp_path)


def test_catastrophes_are_listed_by_cause_and_read_with_their_window(api, sink):
    sink.on_catastrophe(catastrophe_record(120, "model_miss"))
    sink.on_catastrophe(catastrophe_record(150, "blocker_miss", score=0.3))
    listed = api.get(f"/api/runs/{sink.run_id}/catastrophes")
    assert listed.status_code == 200
    assert [(c["run_step"], c["cause"]) for c in listed.json()] == [(120, "model_miss"), (150, "blocker_miss")]
    only = api.get(f"/api/runs/{sink.run_id}/catastrophes", params={"cause": "blocker_miss"}).json()
    assert [c["run_step"] for c in only] == [150] and only[0]["blocker_score"] == pytest.approx(0.3)
    one = api.get(f"/api/catastrophes/{listed.json()[0]['id']}").json()
    assert one["cause"] == "model_miss" and one["blocker_member_scores"] == [0.99] * 4
    assert [step["run_step"] for step in one["window"]] == [119, 120]
    assert np.shape(one["window"][0]["risk"]) == (2, 3) and np.shape(one["window"][0]["imagined_states"]) == (3, 3, 6)


def test_bad_requests_are_named(api, sink):
    bad = api.get(f"/api/runs/{sink.run_id}/catastrophes", params={"cause": "gremlins"})
    assert bad.status_code == 422 and "cause" in bad.text
    assert api.get("/api/catastrophes/999").status_code == 404
    assert api.get("/api/runs/999/catastrophes").status_code == 404
    assert api.client.get(f"/api/runs/{sink.run_id}/catastrophes").status_code == 401


def test_a_resume_drops_the_catastrophes_written_after_the_checkpoint(api, sink):
    sink.on_catastrophe(catastrophe_record(120, "model_miss"))
    sink.on_checkpoint(130, Path("checkpoint.pt"))
    sink.on_catastrophe(catastrophe_record(140, "model_miss"))  # the resumed trainer writes it again
    assert sink.rewind(keep_checkpoint=True) == 130
    assert [c["run_step"] for c in api.get(f"/api/runs/{sink.run_id}/catastrophes").json()] == [120]
    sink.rewind(keep_checkpoint=False)
    assert api.get(f"/api/runs/{sink.run_id}/catastrophes").json() == []


def test_migration_0006_splits_the_blocked_catastrophes_released_before_they_happened(api, sink):
    """Rows written before ``released_after_block`` existed say ``blocked_not_saved`` for both kinds; the
    upgrade tells them apart by their windows, the downgrade merges them back."""
    from alembic import command
    from sqlalchemy import select

    from server.db import alembic_config
    from server.models import Catastrophe

    released, held = catastrophe_record(120, "released_after_block"), catastrophe_record(150, "blocked_not_saved")
    released.window[0].blocked = True  # blocked, then pi's action executed at the catastrophe's own step
    held.window[0].blocked = held.window[1].blocked = True  # the plans in charge to the end
    sink.on_catastrophe(released)
    sink.on_catastrophe(held)
    database = api.database

    def causes():
        with database.session() as session:
            # the two columns, not the row: the schema at 0005 lacks the columns later migrations add
            rows = session.execute(select(Catastrophe.cause, Catastrophe.record).order_by(Catastrophe.run_step)).all()
            return [(cause, record["cause"]) for cause, record in rows]

    with database.connect() as connection:
        config = alembic_config(database.url)
        config.attributes["connection"] = connection
        command.downgrade(config, "0005")
        connection.commit()
    assert causes() == [("blocked_not_saved", "blocked_not_saved")] * 2  # as the older code wrote them
    database.upgrade()
    assert causes() == [("released_after_block", "released_after_block"), ("blocked_not_saved", "blocked_not_saved")]
