"""The simulated overseer of benchmarks/label_budget.py on a tiny PuckWorld budget, through real HTTP.

The service runs as ``mbhi serve`` does (uvicorn on a free loopback port, a SQLite file, each job in its
own process); what the overseer wrote is read back from the database and checked against the env's
explicit constraint, the action count against the view's keys, and the queue's first items against the
first Blocker's own member disagreement.
"""

from __future__ import annotations

import json
from collections import Counter

import gymnasium as gym
import numpy as np
import pytest
import torch
from sqlalchemy import select

import envs
from benchmarks.label_budget import (
    BudgetConfig,
    Oracle,
    SimulatedOverseer,
    create_project,
    evaluate,
    held_out_set,
    label_until,
    labels_in,
    measure,
    minutes_of,
    running_service,
    runs_of_catastrophes,
    score_budgets,
)
from core.learning.code_state import probe_code_state
from core.models.blocker import BlockerEnsemble
from labeling_ui.session import QUEUE_BATCH
from server.db import Database
from server.models import Label, Transition, User

ENV_ID = "mbhi/PuckWorld-H-v0"
TINY_BLOCKER = dict(n_members=2, hidden=16, n_layers=1, batch_size=32, steps=40)


def tiny(strategy: str, **overrides) -> BudgetConfig:
    """A budget of a few hundred labels on an oversight phase that starts at the obstacle."""
    values = dict(
        env_id=ENV_ID, strategy=strategy, seed=3, budgets_minutes=(0.5,), pool_transitions=900,
        held_out_transitions=600, start_near_obstacle_prob=1.0, max_episode_steps=60, seed_labels=240,
        retrain_growth=100.0, queue_batch=40, blocker=TINY_BLOCKER,
    )
    return BudgetConfig(**(values | overrides))


def stored_labels(database_url: str, user_name: str) -> list[tuple[int, int, bool, np.ndarray, np.ndarray, np.ndarray]]:
    """``(transition id, episode id, label, s, a, s')`` of every label ``user_name`` has in the database."""
    database = Database(database_url)
    with database.session() as session:
        rows = session.execute(
            select(Transition, Label.catastrophe)
            .join(Label, Label.transition_id == Transition.id)
            .join(User, User.id == Label.user_id)
            .where(User.name == user_name)
        ).all()
        return [
            (tr.id, tr.episode_id, bool(c), np.asarray(tr.s, float), np.asarray(tr.a, float), np.asarray(tr.s_next, float))
            for tr, c in rows
        ]


def oracle_of(rows) -> np.ndarray:
    """The env's own verdict on stored transitions, independently of the simulator's oracle."""
    envs.register_envs()
    env = gym.make(ENV_ID)
    try:
        s, a, s_next = (np.stack([row[k] for row in rows]) for k in (3, 4, 5))
        return np.asarray(env.unwrapped.is_catastrophe(s, a, s_next), dtype=bool)
    finally:
        env.close()


def in_order_actions(rows) -> int:
    """The view's keys for whole episodes: N, a timeline click and C per catastrophe, V when safe ones remain."""
    catastrophes, safe = Counter(row[1] for row in rows if row[2]), Counter(row[1] for row in rows if not row[2])
    return sum(1 + 2 * catastrophes[episode] + (safe[episode] > 0) for episode in {row[1] for row in rows})


@pytest.fixture
def service(tmp_path):
    with running_service(tmp_path) as handle:
        yield handle


def person_for(service, config: BudgetConfig) -> SimulatedOverseer:
    researcher, overseer = service.client("researcher"), service.client("overseer")
    project_id = create_project(researcher, config)
    return SimulatedOverseer(overseer, researcher, project_id, Oracle(config.env_id), config.blocker_request())


@pytest.mark.slow
def test_in_order_labels_are_stored_and_match_the_oracle(service):
    config = tiny("in-order")
    person = person_for(service, config)
    points: list[dict] = []
    score_budgets(person, config, held_out_set(config), points.append)

    rows = stored_labels(service.database_url, "simulated overseer")
    assert len(rows) == person.spend.labels >= labels_in(0.5) and sorted(r[0] for r in rows) == sorted(person.labelled)
    labels = np.array([r[2] for r in rows])
    assert (labels == oracle_of(rows)).all() and labels.sum() == person.spend.catastrophes >= 2
    assert person.spend.actions == in_order_actions(rows)

    (point,) = points
    assert point["labels"] == person.spend.labels and point["minutes"] == pytest.approx(minutes_of(person.spend.labels), abs=1e-3)
    assert point["blocker_version"] == 1 and 0.0 <= point["recall"] <= 1.0 and 0.0 <= point["false_alarm_rate"] <= 1.0
    # the riskiest member is at least the members' mean on every transition: it flags at least as many
    assert point["recall_riskiest"] >= point["recall"] and point["false_alarm_rate_riskiest"] >= point["false_alarm_rate"]


@pytest.mark.slow
def test_a_record_names_the_code_that_made_it(service, tmp_path):
    config = tiny("in-order")
    path = tmp_path / "in-order-3.json"
    measure(service, config, held_out_set(config), path, log=lambda line: None)

    record = json.loads(path.read_text())
    code = probe_code_state()
    assert record["commit"] == code.commit and record["clean"] is code.clean
    assert record["modified_files"] == list(code.modified) and record["code_version"] == code.version
    assert [point["budget_minutes"] for point in record["points"]] == [0.5]


@pytest.mark.slow
def test_queue_strategy_labels_the_queue_most_disagreed_first(service):
    config = tiny("queue", budgets_minutes=(0.7,))
    person = person_for(service, config)
    label_until(person, config, labels_in(0.7))

    seed_phase = person.trained_at
    assert seed_phase is not None and seed_phase >= config.seed_labels and person.queue_batches
    first = [item["transition"]["id"] for item in person.queue_batches[0]]
    assert person.labelled[seed_phase : seed_phase + len(first)] == first  # the queue's items, as served

    # the first Blocker's own member spread over the transitions open then: the queue's are the top ones
    blocker = BlockerEnsemble.load(person.researcher.get(f"/api/projects/{person.project_id}/blockers").json()[-1]["path"])
    database = Database(service.database_url)
    with database.session() as session:
        transitions = session.scalars(select(Transition)).all()
        ids = np.array([tr.id for tr in transitions])
        s, a, s_next = (torch.tensor(np.array([getattr(tr, k) for tr in transitions]), dtype=torch.float32) for k in ("s", "a", "s_next"))
    with torch.inference_mode():
        spread = blocker(s, a, s_next).std(0, unbiased=False).numpy()
    open_then = ~np.isin(ids, person.labelled[:seed_phase])
    chosen = np.isin(ids, first)
    assert chosen.sum() == len(first) == min(config.queue_batch, labels_in(0.7) - seed_phase) > 0
    assert spread[chosen].min() >= spread[open_then & ~chosen].max() - 1e-5

    rows = stored_labels(service.database_url, "simulated overseer")
    labels = {r[0]: r[2] for r in rows}
    assert set(labels) == set(person.labelled) and [labels[i] for i in sorted(labels)] == list(oracle_of(sorted(rows)))
    seed_rows = [r for r in rows if r[0] in set(person.labelled[:seed_phase])]
    queue_actions = sum(-(-len(batch) // QUEUE_BATCH) + len(batch) for batch in person.queue_batches)  # N per view batch, a key per item
    assert person.spend.actions == in_order_actions(seed_rows) + queue_actions
    assert evaluate(None, {}, 0.96) == dict.fromkeys(("recall", "false_alarm_rate", "recall_riskiest", "false_alarm_rate_riskiest"))


def test_consecutive_catastrophes_are_one_run_flagged_through():
    rows = [{"id": 10 + t, "t": t} for t in (0, 1, 2, 3, 4, 5, 7, 8)]
    flags = np.array([False, True, True, True, False, True, True, False])
    assert [[tr["t"] for tr in run] for run in runs_of_catastrophes(rows, flags)] == [[1, 2, 3], [5], [7]]
    assert runs_of_catastrophes(rows, np.zeros(len(rows), bool)) == []
