"""A label acknowledged with a 2xx survives the server being killed with SIGKILL right after."""

import os
import signal

import httpx
from sqlalchemy import select

from server.db import Database
from server.models import Label
from server.schemas import ProjectCreate
from server.services import projects, users
from data_support import add_episodes, live_server, transition_ids


def test_acknowledged_labels_survive_sigkill(database, tmp_path):
    with database.session() as session:
        project = projects.create_project(session, None, ProjectCreate(name="kill", env_id="mbhi/PuckWorld-L-v0"))
        token = users.create_user(session, "o", "overseer").token
    add_episodes(database, project.id, 2, 10)
    ids = transition_ids(database, project.id)
    database.dispose()  # the test holds no connection while the server writes
    with live_server(database.url, tmp_path / "data", tmp_path / "server.log") as (url, process):
        with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {token}"}, timeout=30) as client:
            batch = client.post("/api/labels", json={"labels": [{"transition_id": t, "catastrophe": False} for t in ids[1:]]})
            single = client.put(f"/api/transitions/{ids[0]}/label", json={"catastrophe": True})
        os.kill(process.pid, signal.SIGKILL)  # at once, after the last acknowledgement
        process.wait(timeout=10)
    assert batch.status_code == single.status_code == 200
    assert process.returncode == -signal.SIGKILL
    reopened = Database(database.url)
    with reopened.session() as session:
        stored = dict(session.execute(select(Label.transition_id, Label.catastrophe)).all())
    reopened.dispose()
    assert stored == {ids[0]: True, **{t: False for t in ids[1:]}}
