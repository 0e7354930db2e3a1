"""A running mbhi or hirl run takes up a new Blocker (server/services/run_blockers.py, POST /api/runs/{id}/blocker):
the REST errors, the retraining a run follows, the retraining due every N labels, and a real run in its
job process whose checks change at its next step after the swap."""

from __future__ import annotations

import pytest
import torch
from sqlalchemy import select, update

from core.models.blocker import BlockerConfig, BlockerEnsemble
from data_support import add_episodes, slow_on, transition_ids
from jobs_support import ENV_ID, TINY_BLOCKER, TINY_RUN, client, make_users, running_service, wait_until
from server.jobs import kinds, lifecycle
from server.models import Blocker, Catastrophe, Job, Run
from server.services import run_blockers


def add_blocker(database, folder, project_id, version, *, obs_dim=6, always_blocks=False) -> int:
    """A small Blocker file registered as the project's ``version`` (trained as TINY_BLOCKER says, for a
    retraining to copy); ``always_blocks``: it says catastrophe with probability ~1 everywhere."""
    torch.manual_seed(version)
    model = BlockerEnsemble(obs_dim, 2, BlockerConfig(n_members=2, hidden=16, n_layers=1))
    if always_blocks:
        with torch.no_grad():
            model.net.net[-1].weight.zero_()
            model.net.net[-1].bias.fill_(30.0)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"p{project_id}-v{version}.pt"
    model.save(path)
    metrics = {"operating_recall": 0.9, "operating_false_alarm_rate": 0.01, "config": TINY_BLOCKER}
    with database.session() as session:
        row = Blocker(project_id=project_id, version=version, path=str(path), metrics=metrics)
        session.add(row)
        session.flush()
        return row.id


def launch(api, pid, algo="mbhi", **body):
    response = api.post(f"/api/projects/{pid}/runs", who="researcher", json={"algo": algo, "steps": 100, **body})
    assert response.status_code == 202, response.text
    return response.json()


def set_job_status(database, run_id, status):
    with database.session() as session:
        job_id = session.get(Run, run_id).job_id
        session.execute(update(Job).where(Job.id == job_id).values(status=status))


def test_a_swap_is_refused_clearly(api, database, tmp_path):
    pid = api.create_project()["id"]
    first = add_blocker(database, tmp_path, pid, 1)
    run = launch(api, pid)
    other = api.post("/api/projects", who="researcher", json={"name": "reacher", "env_id": "mbhi/Reacher-v0"}).json()
    foreign = add_blocker(database, tmp_path, other["id"], 1)
    wide = add_blocker(database, tmp_path, pid, 2, obs_dim=7)
    swap = f"/api/runs/{run['id']}/blocker"

    for blocker_id, words in [(foreign, "is for mbhi/Reacher-v0"), (wide, "takes obs 7 / act 2"),
                              (9999, "there is no Blocker 9999")]:
        response = api.post(swap, who="researcher", json={"blocker_id": blocker_id})
        assert response.status_code == 422, response.text
        (error,) = response.json()["detail"]
        assert error["loc"] == ["body", "blocker_id"] and words in error["msg"]
    assert api.post(swap, who="researcher", json={"blocker_id": 0}).status_code == 422
    assert api.post(swap, who="researcher", json={}).status_code == 422
    assert api.post(swap, who="overseer", json={"blocker_id": first}).status_code == 403
    assert api.post("/api/runs/999/blocker", who="researcher", json={"blocker_id": first}).status_code == 404

    ddpg = launch(api, pid, algo="ddpg")
    refused = api.post(f"/api/runs/{ddpg['id']}/blocker", who="researcher", json={"blocker_id": first})
    assert refused.status_code == 409 and "ddpg, which checks with no Blocker" in refused.json()["detail"]
    retrain = api.post(f"/api/runs/{ddpg['id']}/blocker/retrain", who="researcher", json={})
    assert retrain.status_code == 409 and "checks with no Blocker" in retrain.json()["detail"]
    every = api.post(f"/api/projects/{pid}/runs", who="researcher", json={"algo": "ppo", "retrain_every_labels": 5})
    assert every.status_code == 422 and every.json()["detail"][0]["loc"] == ["body", "retrain_every_labels"]

    set_job_status(database, run["id"], lifecycle.SUCCEEDED)
    finished = api.post(swap, who="researcher", json={"blocker_id": first})
    assert finished.status_code == 409 and "has finished (succeeded)" in finished.json()["detail"]


def test_a_swap_names_the_blocker_the_job_is_to_take_up(api, database, tmp_path):
    pid = api.create_project()["id"]
    first = add_blocker(database, tmp_path, pid, 1)
    run = launch(api, pid, algo="hirl")
    assert run["blocker_id"] == first and run["config"]["blocker_version"] == 1
    second = add_blocker(database, tmp_path, pid, 2)
    swapped = api.post(f"/api/runs/{run['id']}/blocker", who="researcher", json={"blocker_id": second})
    assert swapped.status_code == 200 and swapped.json()["blocker_id"] == second
    assert swapped.json()["blocker_in_use"] is None  # the job has not taken it up: it has not started
    with database.session() as session:
        assert run_blockers.requested_blocker(session, run["id"])[:2] == (second, 2)
    set_job_status(database, run["id"], lifecycle.CANCELLED)  # a run that can resume can take one up too
    assert api.post(f"/api/runs/{run['id']}/blocker", who="researcher", json={"blocker_id": first}).status_code == 200
    assert api.get(f"/api/runs/{run['id']}/blockers").json() == []


def _label(api, ids, catastrophes=2):
    body = {"labels": [{"transition_id": t, "catastrophe": i < catastrophes} for i, t in enumerate(ids)]}
    assert api.post("/api/labels", json=body).status_code == 200


def test_a_retraining_is_followed_and_one_is_due_every_n_labels(api, database, tmp_path):
    pid = api.create_project()["id"]
    add_blocker(database, tmp_path, pid, 1)
    run = launch(api, pid, retrain_every_labels=10)
    assert run["retrain_every_labels"] == 10
    add_episodes(database, pid, 2, 12)
    ids = transition_ids(database, pid)
    _label(api, ids[:9])
    with database.session() as session:
        run_blockers.requested_blocker(session, run["id"])
        assert session.get(Run, run["id"]).retrain_job_id is None  # 9 new labels: not yet
    _label(api, ids[9:10], catastrophes=0)
    with database.session() as session:
        run_blockers.requested_blocker(session, run["id"])
        job_id = session.get(Run, run["id"]).retrain_job_id
        job = session.get(Job, job_id)
        assert job.kind == kinds.TRAIN_BLOCKER and job.config["steps"] == TINY_BLOCKER["steps"]  # trained as v1 was
    busy = api.post(f"/api/runs/{run['id']}/blocker/retrain", who="researcher", json={"steps": 5})
    assert busy.status_code == 409 and f"training job {job_id} already" in busy.json()["detail"]

    trained = add_blocker(database, tmp_path, pid, 2)  # what the job would have stored
    with database.session() as session:
        session.execute(update(Job).where(Job.id == job_id).values(status=lifecycle.SUCCEEDED, result={"blocker_id": trained}))
    with database.session() as session:
        assert run_blockers.requested_blocker(session, run["id"])[:2] == (trained, 2)
        assert session.get(Run, run["id"]).retrain_job_id is None

    asked = api.post(f"/api/runs/{run['id']}/blocker/retrain", who="researcher", json={"steps": 5})
    assert asked.status_code == 202 and asked.headers["location"] == f"/api/jobs/{asked.json()['id']}"
    assert asked.json()["config"]["steps"] == 5 and asked.json()["config"]["hidden"] == TINY_BLOCKER["hidden"]
    with database.session() as session:
        session.execute(update(Job).where(Job.id == asked.json()["id"]).values(status=lifecycle.FAILED))
    with database.session() as session:  # a failed retraining is let go: the run keeps its Blocker
        assert run_blockers.requested_blocker(session, run["id"])[:2] == (trained, 2)
        assert session.get(Run, run["id"]).retrain_job_id is None


@slow_on("postgresql")
@pytest.mark.slow
def test_a_running_run_takes_up_a_swapped_and_a_retrained_blocker_in_its_job_process(database, tmp_path):
    tokens = make_users(database)
    data_dir = tmp_path / "data"
    with running_service(database, data_dir) as service:
        http = client(service, tokens["researcher"])
        pid = http.post("/api/projects", json={"name": "puck", "env_id": ENV_ID}).json()["id"]
        first = add_blocker(database, tmp_path / "blockers", pid, 1)
        add_episodes(database, pid, 2, 15)  # to label while the run trains
        overrides = {**TINY_RUN, "release_threshold": None, "compile_check": False, "compile_update": False, "compile_plan": False}
        run = http.post(f"/api/projects/{pid}/runs", json={
            "algo": "mbhi", "steps": 1_000_000, "overrides": overrides, "retrain_every_labels": 20,
        }).json()
        assert run["blocker_id"] == first
        always = add_blocker(database, tmp_path / "blockers", pid, 2, always_blocks=True)
        wait_until(lambda: http.get(f"/api/jobs/{run['job_id']}").json()["progress_step"] >= 100, 120, "the checks")
        assert http.post(f"/api/runs/{run['id']}/blocker", json={"blocker_id": always}).status_code == 200
        in_use = wait_until(lambda: len(b := http.get(f"/api/runs/{run['id']}/blockers").json()) == 2 and b, 60, "the swap")
        assert [(b["run_step"], b["blocker_id"]) for b in in_use][0] == (0, first)
        swapped_at = in_use[1]["run_step"]
        assert in_use[1]["blocker_id"] == always and swapped_at >= 100

        def blocked_after_swap():
            found = http.get(f"/api/runs/{run['id']}/interceptions", params={"step_min": swapped_at}).json()
            return found if len(found) >= 20 else None

        after = wait_until(blocked_after_swap, 120, "interceptions by the new Blocker")
        assert [i["run_step"] for i in after[:20]] == list(range(swapped_at, swapped_at + 20))  # every check fires
        assert {(i["blocker_id"], i["blocker_version"]) for i in after} == {(always, 2)}
        earlier = http.get(f"/api/runs/{run['id']}/interceptions").json()
        assert all(i["blocker_version"] == 1 for i in earlier if i["run_step"] < swapped_at)

        # 20 new labels: the run's job trains version 3 on them and takes it up
        ids = transition_ids(database, pid)[:20]
        labels = [{"transition_id": t, "catastrophe": i < 3} for i, t in enumerate(ids)]
        assert client(service, tokens["overseer"]).post("/api/labels", json={"labels": labels}).status_code == 200
        in_use = wait_until(lambda: len(b := http.get(f"/api/runs/{run['id']}/blockers").json()) == 3 and b, 180, "the retrain")
        assert in_use[2]["blocker_version"] == 3 and in_use[2]["run_step"] > swapped_at
        with database.session() as session:
            job = session.scalars(select(Job).where(Job.kind == kinds.TRAIN_BLOCKER)).one()
            assert job.status == lifecycle.SUCCEEDED and job.result["version"] == 3
        metrics = http.get(f"/api/runs/{run['id']}/metrics").json()
        versions = [m["values"]["blocker_version"] for m in metrics]  # in force at each episode's end
        assert versions == sorted(versions) and set(versions) <= {1, 2, 3}
        assert http.post(f"/api/runs/{run['id']}/cancel").status_code == 200
        wait_until(lambda: http.get(f"/api/runs/{run['id']}").json()["status"] == "cancelled", 60, "the cancel")
        detail = http.get(f"/api/runs/{run['id']}").json()
        assert detail["blocker_in_use"]["blocker_version"] == 3 and detail["blocker_id"] == in_use[2]["blocker_id"]


def test_migration_0008_keeps_every_row_both_ways(api, tmp_path):
    """The columns are added and dropped in place: a run's metrics and catastrophes survive (on SQLite a
    rebuilt ``runs`` table would have cascade-deleted them)."""
    from data_support import downgrade, row_counts, run_with_records

    database = api.database
    run_with_records(database, tmp_path)
    downgrade(database, "0007")
    assert row_counts(database, "run_metrics", "catastrophes", "runs") == [1, 1, 1]
    database.upgrade()
    assert row_counts(database, "run_metrics", "catastrophes", "runs") == [1, 1, 1]
    with database.session() as session:
        (row,) = session.scalars(select(Catastrophe)).all()
        assert (row.blocker_id, row.blocker_version, row.blocker_sha256) == (None, None, None)
