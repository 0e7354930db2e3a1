"""Sweeps over REST (server/services/sweeps.py, server/api/routes_sweeps.py, migration 0005): a tiny grid
trained to the end by the job runner, cancel and resume, bad requests refused with nothing stored."""

from __future__ import annotations

import pytest
from alembic import command
from alembic.script import ScriptDirectory
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import func, inspect, select

from jobs_support import ENV_ID, TINY_RUN, client, make_users, running_service, wait_until
from server.db import alembic_config
from server.models import Base, Blocker, Job, Run, Sweep
from server.run_schemas import MAX_SWEEP_RUNS


def _stored(database) -> tuple[int, int, int]:
    """How many sweeps, runs and jobs the database holds."""
    with database.session() as session:
        return tuple(session.scalar(select(func.count()).select_from(table)) for table in (Sweep, Run, Job))


# -- a sweep trained to the end --------------------------------------------------------------------


def test_a_tiny_sweep_trains_one_run_per_cell_named_as_mbhi_sweep_names_them(database, tmp_path):
    tokens = make_users(database)
    data_dir = tmp_path / "data"
    with running_service(database, data_dir) as service:
        http = client(service, tokens["researcher"])
        pid = http.post("/api/projects", json={"name": "puck", "env_id": ENV_ID}).json()["id"]
        body = {"algos": ["ddpg", "steve"], "seeds": [4], "steps": 100, "overrides": TINY_RUN,
                "variants": {"narrow": {"hidden": 8}}}
        launched = http.post(f"/api/projects/{pid}/sweeps", json=body)
        assert launched.status_code == 202, launched.text
        sweep = launched.json()
        assert sweep["spec"]["algos"] == ["ddpg", "steve"] and sweep["n_runs"] == 2
        assert [run["name"] for run in sweep["runs"]] == ["PuckWorld-L-v0/ddpg-narrow-4", "PuckWorld-L-v0/steve-narrow-4"]

        def ended():
            got = http.get(f"/api/sweeps/{sweep['id']}").json()
            return got if got["status"] not in ("queued", "running") else None

        done = wait_until(ended, 300, "the sweep's runs to end", poll_s=0.5)
        assert done["status"] == "succeeded" and done["counts"] == {"succeeded": 2}, done
        assert all(run["progress"] == 1.0 and run["summary"]["steps"] == 100 for run in done["runs"])

        listed = {run["id"]: run for run in http.get(f"/api/projects/{pid}/runs").json()}
        assert set(listed) == {run["id"] for run in done["runs"]}  # the sweep's runs are the project's runs
        for run in done["runs"]:
            full = listed[run["id"]]
            assert (full["sweep_id"], full["variant"], full["seed"]) == (sweep["id"], "narrow", 4)
            assert full["config"]["overrides"] == {**TINY_RUN, "hidden": 8}  # the sweep's, then the variant's
            folder = data_dir.resolve() / "sweeps" / f"sweep-{sweep['id']}" / "PuckWorld-L" / run["name"].split("/")[1]
            assert full["out_dir"] == str(folder) and (folder / "metrics.csv").is_file()  # mbhi sweep's layout
        assert [s["id"] for s in http.get(f"/api/projects/{pid}/sweeps").json()] == [sweep["id"]]
        assert http.post(f"/api/sweeps/{sweep['id']}/cancel").status_code == 409  # nothing left to cancel
        assert http.post(f"/api/sweeps/{sweep['id']}/resume").status_code == 409  # nor to resume


# -- cancel and resume (the app alone: its jobs stay queued) ---------------------------------------


def test_a_sweep_is_cancelled_and_resumed_run_by_run(api):
    pid = api.create_project()["id"]
    sweep = api.post(f"/api/projects/{pid}/sweeps", who="researcher",
                     json={"algos": ["ppo"], "seeds": [0, 1, 2], "steps": 50}).json()
    assert sweep["status"] == "queued" and sweep["counts"] == {"queued": 3}
    assert [run["name"] for run in sweep["runs"]] == [f"PuckWorld-L-v0/ppo-{seed}" for seed in (0, 1, 2)]
    assert all(run["variant"] is None for run in sweep["runs"])
    first = sweep["runs"][0]["id"]
    assert api.post(f"/api/runs/{first}/cancel", who="researcher").status_code == 200  # one run alone
    assert api.get(f"/api/sweeps/{sweep['id']}").json()["counts"] == {"cancelled": 1, "queued": 2}

    cancelled = api.post(f"/api/sweeps/{sweep['id']}/cancel", who="researcher")
    assert cancelled.status_code == 200 and cancelled.json()["status"] == "cancelled"
    assert cancelled.json()["counts"] == {"cancelled": 3}
    again = api.post(f"/api/sweeps/{sweep['id']}/cancel", who="researcher")
    assert again.status_code == 409 and "no queued or running run" in again.json()["detail"]

    jobs_before = {run["id"]: run["job_id"] for run in api.get(f"/api/projects/{pid}/runs").json()}
    resumed = api.post(f"/api/sweeps/{sweep['id']}/resume", who="researcher")
    assert resumed.status_code == 202 and resumed.json()["status"] == "queued"
    assert resumed.json()["counts"] == {"queued": 3}
    jobs_after = {run["id"]: run["job_id"] for run in api.get(f"/api/projects/{pid}/runs").json()}
    assert jobs_after.keys() == jobs_before.keys()
    assert all(jobs_after[run] != jobs_before[run] for run in jobs_before)  # each run in a new job
    again = api.post(f"/api/sweeps/{sweep['id']}/resume", who="researcher")
    assert again.status_code == 409 and "no run to resume" in again.json()["detail"]


def test_a_sweep_asks_for_the_code_version_once_and_records_it_on_every_run(api, monkeypatch):
    from core.learning.code_state import CodeState
    from server.services import runs

    asked = []
    code = CodeState("0.1.0", "abc1234" + "0" * 33, ("core/config.py",))
    monkeypatch.setattr(runs, "current_code_state", lambda: asked.append(1) or code)
    pid = api.create_project()["id"]
    api.post(f"/api/projects/{pid}/sweeps", who="researcher", json={"algos": ["ppo", "ddpg"], "seeds": [0, 1, 2]})
    assert len(asked) == 1  # two git calls a run made a 500-run sweep take 10 s
    recorded = {(run["code_version"], run["commit"], run["clean"]) for run in api.get(f"/api/projects/{pid}/runs").json()}
    assert recorded == {("0.1.0+abc1234+dirty", code.commit, False)}


def test_the_safe_algorithms_of_a_sweep_use_the_projects_latest_blocker(api, tmp_path):
    pid = api.create_project()["id"]
    blocker_file = tmp_path / "blocker.pt"
    blocker_file.write_bytes(b"")
    with api.database.session() as session:
        blocker = Blocker(project_id=pid, version=1, path=str(blocker_file), metrics={})
        session.add(blocker)
        session.flush()
        blocker_id = blocker.id
    sweep = api.post(f"/api/projects/{pid}/sweeps", who="researcher",
                     json={"algos": ["mbhi", "ddpg"], "seeds": [0], "steps": 50}).json()
    runs = {run["algo"]: run for run in api.get(f"/api/projects/{pid}/runs").json()}
    assert runs["mbhi"]["blocker_id"] == blocker_id and runs["ddpg"]["blocker_id"] is None
    assert {run["sweep_id"] for run in runs.values()} == {sweep["id"]}


# -- refused requests ------------------------------------------------------------------------------


@pytest.mark.parametrize("body, loc, message", [
    ({"algos": ["sac"], "seeds": [0]}, ["body", "algos", 0], "Input should be"),
    ({"algos": [], "seeds": [0]}, ["body", "algos"], "at least 1"),
    ({"algos": ["ddpg", "ddpg"], "seeds": [0]}, ["body", "algos"], "algos repeat"),
    ({"algos": ["ddpg"], "seeds": [1, 1]}, ["body", "seeds"], "seeds repeat"),
    ({"algos": ["ddpg"], "seeds": [-1]}, ["body", "seeds", 0], "greater than or equal to 0"),
    ({"algos": ["ddpg"], "seeds": [10**30]}, ["body", "seeds", 0], "less than or equal to"),
    ({"algos": ["ddpg"], "seeds": [0], "variants": {"a/b": {}}}, ["body", "variants"], "variant name 'a/b'"),
    ({"algos": ["ddpg"], "seeds": [0], "steps": 0}, ["body", "steps"], "greater than or equal to 1"),
    ({"algos": ["ddpg"], "seeds": [0], "colour": "red"}, ["body", "colour"], "Extra inputs"),
    ({"algos": ["ddpg"], "seeds": [0], "overrides": {"gama": 0.9}}, ["body", "overrides"],
     "run PuckWorld-L-v0/ddpg-0: Value error, unknown override key(s) gama"),
    ({"algos": ["ddpg", "steve"], "seeds": [0], "variants": {"plain": {}, "odd": {"hiden": 8}}},
     ["body", "variants", "odd"], "run PuckWorld-L-v0/ddpg-odd-0: Value error, unknown override key(s) hiden"),
    ({"algos": ["ddpg", "steve", "ppo", "mbhi", "hirl"], "seeds": list(range(10)),
      "variants": {f"v{i}": {} for i in range(11)}}, ["body"], f"550 runs (5 algos x 11 variants x 10 seeds), "
     f"more than MAX_SWEEP_RUNS = {MAX_SWEEP_RUNS}"),
])
def test_a_bad_sweep_is_a_422_naming_the_field_and_nothing_is_stored(api, body, loc, message):
    pid = api.create_project()["id"]
    response = api.post(f"/api/projects/{pid}/sweeps", who="researcher", json={"steps": 50, **body})
    assert response.status_code == 422, response.text
    (error,) = [e for e in response.json()["detail"] if e["loc"] == loc]
    assert message in error["msg"], error
    assert _stored(api.database) == (0, 0, 0)


def test_a_sweep_refused_for_its_project_or_role_stores_nothing(api):
    pid = api.create_project()["id"]
    body = {"algos": ["ddpg", "mbhi"], "seeds": [0], "steps": 50}
    no_blocker = api.post(f"/api/projects/{pid}/sweeps", who="researcher", json=body)
    assert no_blocker.status_code == 409 and "algo 'mbhi' needs a Blocker" in no_blocker.json()["detail"]
    assert api.post("/api/projects/999/sweeps", who="researcher", json=body).status_code == 404
    for path, json in [(f"/api/projects/{pid}/sweeps", {**body, "algos": ["ddpg"]}), ("/api/sweeps/1/cancel", None),
                       ("/api/sweeps/1/resume", None)]:
        response = api.post(path, who="overseer", json=json)
        assert response.status_code == 403 and "overseer" in response.json()["detail"], path
    assert _stored(api.database) == (0, 0, 0)
    for path in ["/api/sweeps/999", "/api/projects/999/sweeps"]:
        assert api.get(path).status_code == 404, path
    assert api.get(f"/api/sweeps/{10**30}").status_code == 422  # no id overflows a column
    for path in ["/api/sweeps/999/cancel", "/api/sweeps/999/resume"]:
        assert api.post(path, who="researcher").status_code == 404, path
    assert api.get(f"/api/projects/{pid}/sweeps").json() == []


# -- migration 0005 --------------------------------------------------------------------------------


def test_migration_0005_downgrades_to_0004_keeping_the_runs_and_upgrades_again(api):
    database = api.database
    pid = api.create_project()["id"]
    sweep = api.post(f"/api/projects/{pid}/sweeps", who="researcher",
                     json={"algos": ["ddpg"], "seeds": [0], "steps": 50, "variants": {"v": {}}}).json()
    with database.connect() as connection:
        config = alembic_config(database.url)
        config.attributes["connection"] = connection
        command.downgrade(config, "0004")
        connection.commit()
    assert database.current_revision() == "0004"
    schema = inspect(database.engine)
    assert "sweeps" not in schema.get_table_names()
    assert not {"sweep_id", "variant"} & {column["name"] for column in schema.get_columns("runs")}
    with database.engine.connect() as connection:
        assert connection.exec_driver_sql("SELECT count(*) FROM runs").scalar() == 1  # the run itself stays

    database.upgrade()
    assert database.current_revision() == ScriptDirectory.from_config(alembic_config(database.url)).get_current_head()
    with database.engine.connect() as connection:
        assert compare_metadata(MigrationContext.configure(connection, opts={"compare_type": True}), Base.metadata) == []
    (run,) = api.get(f"/api/projects/{pid}/runs").json()
    assert run["id"] == sweep["runs"][0]["id"] and (run["sweep_id"], run["variant"]) == (None, None)


def test_migrations_through_0005_keep_every_row_that_references_a_run(api, tmp_path):
    """0005 rebuilds ``runs`` on SQLite (a batch copy, to add its foreign key): with the connection's
    foreign keys on, dropping the old table would cascade-delete every run's metrics and records."""
    from data_support import downgrade, row_counts, run_with_records

    database = api.database
    run_with_records(database, tmp_path)
    downgrade(database, "0004")
    assert row_counts(database, "runs", "run_metrics", "catastrophes") == [1, 1, 1]
    database.upgrade()
    assert row_counts(database, "runs", "run_metrics", "catastrophes") == [1, 1, 1]
    if database.url.startswith("sqlite"):
        with database.connect() as connection:  # the pool's connections check foreign keys again
            assert connection.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
