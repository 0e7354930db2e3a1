"""A server-started run records its code as ``mbhi train`` does (server/services/runs.py, migration
0007): the row's commit and clean, the job's config.json the same; rows from before are filled from
their ``code_version``."""

from __future__ import annotations

import json
from pathlib import Path

from alembic import command
from sqlalchemy import text

from core.learning.code_state import probe_code_state
from jobs_support import ENV_ID, TINY_RUN, client, make_users, running_service, wait_until
from server.db import alembic_config


def test_a_server_run_records_its_commit_and_clean_tree_on_its_row_and_in_its_config_json(database, tmp_path):
    tokens = make_users(database)
    code = probe_code_state()
    with running_service(database, tmp_path / "data") as service:
        http = client(service, tokens["researcher"])
        pid = http.post("/api/projects", json={"name": "puck", "env_id": ENV_ID}).json()["id"]
        run = http.post(f"/api/projects/{pid}/runs", json={"algo": "ddpg", "steps": 80, "overrides": TINY_RUN}).json()
        assert (run["code_version"], run["commit"], run["clean"]) == (code.version, code.commit, code.clean)
        wait_until(lambda: http.get(f"/api/runs/{run['id']}").json()["status"] == "succeeded", 120, "the run to end")
    recorded = json.loads((Path(run["out_dir"]) / "config.json").read_text())
    assert (recorded["code_version"], recorded["commit"], recorded["clean"]) == (code.version, code.commit, code.clean)


def test_migration_0007_fills_the_commit_and_clean_of_older_rows_from_their_code_version(api):
    database = api.database
    pid = api.create_project()["id"]
    api.post(f"/api/projects/{pid}/sweeps", who="researcher", json={"algos": ["ppo"], "seeds": [0, 1, 2]})
    with database.connect() as connection:
        config = alembic_config(database.url)
        config.attributes["connection"] = connection
        command.downgrade(config, "0006")
        connection.commit()
    versions = ["0.1.0+89879b5+dirty", "0.1.0+0577d35", "0.1.0"]
    with database.engine.begin() as connection:
        ids = [row[0] for row in connection.execute(text("SELECT id FROM runs ORDER BY id"))]
        for run_id, version in zip(ids, versions):
            connection.execute(text("UPDATE runs SET code_version = :v WHERE id = :id"), {"v": version, "id": run_id})
    database.upgrade()
    rows = sorted(api.get(f"/api/projects/{pid}/runs").json(), key=lambda r: r["id"])
    assert [(r["commit"], r["clean"]) for r in rows] == [("89879b5", False), ("0577d35", True), (None, False)]
