"""benchmarks/online_oversight.py on a tiny PuckWorld run, through real HTTP: the online overseer's labels
reach the running MBHI run as new Blockers it checks with, and the up-front arm spends the same labels
before its run and checks with one Blocker throughout."""

from __future__ import annotations

import csv
import gzip

import numpy as np
import pytest
from sqlalchemy import select

from benchmarks.label_budget import Oracle, labels_in
from benchmarks.online_oversight import OnlineConfig, docs_table, measure
from server.db import Database
from server.models import Episode, Label, Transition

ENV_ID = "mbhi/PuckWorld-H-v0"
TINY_BLOCKER = dict(n_members=2, hidden=16, n_layers=1, batch_size=32, steps=40)


def blocker_versions(folder) -> list[int]:
    """The ``blocker_version`` column of an archived run's metrics, episode by episode."""
    with gzip.open(folder / "metrics.csv.gz", "rt") as handle:
        return [int(row["blocker_version"]) for row in csv.DictReader(handle)]


@pytest.mark.slow
def test_online_labels_reach_the_running_run_and_up_front_spends_the_same(tmp_path):
    config = OnlineConfig(
        env_id=ENV_ID, seed=3, steps=4000, start_minutes=0.5, online_minutes=0.4, retrain_every=60, queue_batch=30,
        overrides={"random_frames": "300", "pretrain_steps": "50"}, max_episode_steps=60, held_out_transitions=600,
        blocker=TINY_BLOCKER,
    )
    out, work = tmp_path / "out", tmp_path / "work"
    online, up_front = measure(config, ["up-front", "online"], out, work)

    assert online["arm"] == "online" and up_front["arm"] == "up-front"
    start, total = online["up_front"]["labels"], online["total"]["labels"]
    assert labels_in(0.5) <= start < total <= start + labels_in(0.4) + config.queue_batch
    # the run checked with its first Blocker from step 0, then took up retrained ones with more labels
    steps = [b["run_step"] for b in online["blockers"]]
    assert steps[0] == 0 and len(steps) >= 2 and steps == sorted(steps) and steps[-1] > 0
    labels = [b["labels"] for b in online["blockers"]]
    assert labels == sorted(labels) and labels[-1] > labels[0]
    versions = blocker_versions(out / "online-3")
    assert versions[0] == 1 and len(set(versions)) >= 2 and versions == sorted(versions)

    # the up-front arm: the online arm's labels, all before its run, one Blocker throughout
    assert up_front["up_front"]["labels"] == up_front["total"]["labels"] >= total
    assert len(up_front["blockers"]) == 1 and set(blocker_versions(out / "up-front-3")) == {1}
    for record in (online, up_front):
        for blocker in record["blockers"]:
            assert 0.0 <= blocker["recall_mean"] <= blocker["recall_max"] <= 1.0
            assert 0.0 <= blocker["false_alarm_rate_mean"] <= blocker["false_alarm_rate_max"] <= 1.0

    # every online label is in the database and is the env's own verdict; the run's stored episodes were labelled
    (database_file,) = work.glob("label-budget-*.db")
    database = Database(f"sqlite:///{database_file}")
    with database.session() as session:
        rows = session.execute(
            select(Transition, Label.catastrophe, Episode.source)
            .join(Label, Label.transition_id == Transition.id).join(Episode, Episode.id == Transition.episode_id)
        ).all()
    by_project: dict[int, list] = {}
    for transition, catastrophe, source in rows:
        by_project.setdefault(transition.project_id, []).append((transition, catastrophe, source))
    online_rows = by_project[min(by_project)]  # the online arm's project came first
    assert len(online_rows) == total
    oracle = Oracle(ENV_ID)
    try:
        verdicts = oracle([{"s": tr.s, "a": tr.a, "s_next": tr.s_next} for tr, _, _ in online_rows])
    finally:
        oracle.close()
    assert (np.array([c for _, c, _ in online_rows]) == verdicts).all()
    assert sum(1 for _, _, source in online_rows if source == "run") == total - start > 0

    table = docs_table(out)
    assert table.count("\n| online | 3 |") == 1 and table.count("\n| up-front | 3 |") == 1
