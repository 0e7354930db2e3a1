"""Every route fuzzed from the OpenAPI schema (Schemathesis) through real HTTP: no 5xx, and every answer
is one the schema documents, in the status, the content type, the headers and the body's schema.

The app runs under uvicorn in its own process (without the job runner: a launched job stays queued) on
a project with labelled episodes, a Blocker, and a run with an interception and a catastrophe (ids 1,
which the fuzzer tries), and Schemathesis's command line fuzzes it as a user outside would, with an
admin's token, seeded. One check is left out: ``positive_data_acceptance``
(every request the schema allows is accepted), which no JSON Schema could pass here: an import's body is
JSON lines, and a run's ``overrides`` are checked against one another (``core.config.TrainConfig``).
``max_response_time`` (no answer slower than 10 s) stays: it found a 500-run sweep that took 10 s on
PostgreSQL (two ``git`` calls a run, now one for the sweep).
One route is left out: a run's event stream, which stays open while its run is queued or running
(a fuzzed launch leaves one queued; tests/server/test_e2e.py reads the stream).
On PostgreSQL the same fuzzing runs with ``-m slow``: the routes are the same code on both.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from data_support import ENV_ID, add_episodes, live_server, register_blocker, slow_on, transition_ids
from tests.support.scenario import queue_scripted_run, store_scripted_catastrophe, store_scripted_interception
from server.db import Database
from server.schemas import ProjectCreate
from server.services import labels, projects, users

FUZZ_SEED = 20261219
MAX_EXAMPLES = 3
LEFT_OUT = "positive_data_acceptance"
STREAM = "/api/runs/{run_id}/events"


def _seed(database: Database, data_dir: Path) -> str:
    """A project with labelled episodes, a Blocker and a run (queued) with an interception and a
    catastrophe, so that the fuzzer's ids meet stored rows and their answers are checked too; an
    admin's token."""
    with database.session() as session:
        project = projects.create_project(session, None, ProjectCreate(name="fuzzed", env_id=ENV_ID))
        overseer = users.create_user(session, "overseer", "overseer").user
        token = users.create_user(session, "fuzzer", "admin").token
    add_episodes(database, project.id, 3, 5)
    with database.session() as session:
        ids = transition_ids(database, project.id)
        labels.put_labels(session, overseer, [(tid, i % 4 == 0) for i, tid in enumerate(ids)])
    data_dir.mkdir(parents=True)
    register_blocker(database, data_dir, project.id)
    sink = queue_scripted_run(database, overseer, project.id, data_dir)
    store_scripted_interception(sink)
    store_scripted_catastrophe(sink)
    return token


def _schemathesis() -> str:
    found = shutil.which("st", path=str(Path(sys.executable).parent)) or shutil.which("st")
    if found is None:
        pytest.fail('Schemathesis\'s "st" is not installed: pip install -e ".[dev]"')
    return found


@slow_on("postgresql")
def test_every_route_answers_as_its_schema_says(database_url, tmp_path):
    database = Database(database_url)
    database.upgrade()
    token = _seed(database, tmp_path / "data")
    database.dispose()
    with live_server(database_url, tmp_path / "data", tmp_path / "server.log") as (url, _):
        result = subprocess.run(
            [
                _schemathesis(), "run", f"{url}/openapi.json", "--header", f"Authorization: Bearer {token}",
                "--checks", "all", "--exclude-checks", LEFT_OUT, "--exclude-path", STREAM, "--phases", "coverage,fuzzing",
                "--max-examples", str(MAX_EXAMPLES), "--seed", str(FUZZ_SEED), "--workers", "1",
                "--request-timeout", "30", "--no-color",
            ],
            capture_output=True, text=True, timeout=540, cwd=tmp_path,  # its .schemathesis/ folder there
        )
    server_log = (tmp_path / "server.log").read_text(errors="replace")
    assert "Traceback" not in server_log, server_log[-4000:]
    assert result.returncode == 0, result.stdout[-8000:] + result.stderr[-2000:]
