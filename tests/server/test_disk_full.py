"""A full disk, real: a size-limited tmpfs the test mounts and fills. Under labelling (the SQLite file on
it) a label the disk cannot take is refused with 507 and a message naming the full disk; nothing stored
is lost or corrupted, and labels are taken again once there is space. Under a run (the data folder on
it) the checkpoint that does not fit fails the run saying why, the last good one stays, and the run
resumes once there is space."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
import torch
from fastapi.testclient import TestClient
from sqlalchemy import text

from jobs_support import ENV_ID, TINY_RUN, client, make_users, running_service, wait_until
from tests.support.scenario import seed_labelling_project
from server.app import create_app
from server.db import Database
from server.services import labels
from server.services.episodes import get_episode


def test_labels_on_a_full_disk_are_refused_clearly_and_nothing_is_lost(tmp_path, small_filesystem, filler):
    disk = small_filesystem(8)
    url = f"sqlite:///{disk / 'mbhi.db'}"
    seeding = Database(url)
    seeding.upgrade()
    seeded = seed_labelling_project(seeding, n_episodes=1, length=60)
    seeding.dispose()  # the last connection folds the WAL into the file: the next write must grow it
    database = Database(url)
    app = create_app(database, tmp_path / "data", upgrade=False)
    with database.session() as s:
        ids = [tr.id for tr in get_episode(s, seeded.episode_ids[0]).transitions]
    headers = {"Authorization": f"Bearer {seeded.token}"}
    acknowledged: dict[int, bool] = {}
    with TestClient(app, headers=headers) as client:
        first = client.put(f"/api/transitions/{ids[0]}/label", json={"catastrophe": True})
        assert first.status_code == 200
        acknowledged[ids[0]] = True
        space = filler(disk, leave_bytes=0)
        refused = []
        for transition_id in ids[1:]:
            answer = client.put(f"/api/transitions/{transition_id}/label", json={"catastrophe": False})
            if answer.status_code == 200:
                acknowledged[transition_id] = False
            else:
                refused.append(answer)
        space.unlink()
        again = client.put(f"/api/transitions/{ids[-1]}/label", json={"catastrophe": True})
        acknowledged[ids[-1]] = True
    assert refused, "the full disk refused no label"
    for answer in refused:
        assert answer.status_code == 507, answer.text
        detail = answer.json()["detail"]
        assert "is full" in detail and "database or disk is full" in detail and "nothing was written" in detail
    assert again.status_code == 200
    with database.session() as s:
        assert s.execute(text("PRAGMA integrity_check")).scalar() == "ok"
        stored = {label.transition_id: label.catastrophe for t in ids for label in labels.list_labels(s, t)}
    assert stored == acknowledged
    database.dispose()



@pytest.mark.slow
def test_a_run_whose_disk_fills_at_a_checkpoint_fails_saying_why_and_resumes(tmp_path, small_filesystem, filler):
    database = Database(f"sqlite:///{tmp_path / 'mbhi.db'}")
    database.upgrade()
    tokens = make_users(database)
    data_dir = small_filesystem(16)
    with running_service(database, data_dir) as service:
        http = client(service, tokens["researcher"])
        pid = http.post("/api/projects", json={"name": "puck", "env_id": ENV_ID}).json()["id"]
        # a long random phase: fast env steps, a checkpoint every 2,000 of them
        overrides = {**TINY_RUN, "random_frames": 1_000_000, "checkpoint_every": 2_000}
        run = http.post(f"/api/projects/{pid}/runs", json={"algo": "ddpg", "steps": 1_000_000, "overrides": overrides}).json()
        detail = lambda: http.get(f"/api/runs/{run['id']}").json()  # noqa: E731
        wait_until(lambda: (detail()["checkpoint_step"] or 0) >= 2_000, 120, "the first checkpoint")
        space = filler(data_dir, leave_bytes=16_384)
        failed = wait_until(lambda: (d := detail())["status"] == "failed" and d, 120, "the run to fail")
        folder = Path(failed["out_dir"])
        kept = torch.load(folder / "checkpoint.pt", weights_only=False)
        assert "the disk of the run folder" in failed["error"] and "is full" in failed["error"], failed["error"]
        assert kept["step"] == failed["checkpoint_step"] >= 2_000 and not list(folder.glob("*.tmp"))
        assert all(line.endswith(b"\n") for line in (folder / "metrics.csv").read_bytes().splitlines(keepends=True))
        space.unlink()
        assert http.post(f"/api/runs/{run['id']}/resume").status_code == 202
        wait_until(lambda: (detail()["checkpoint_step"] or 0) > kept["step"], 120, "the resumed run's next checkpoint")
        http.post(f"/api/runs/{run['id']}/cancel")
        done = wait_until(lambda: (d := detail())["status"] == "cancelled" and d, 60, "the cancel")
        metrics = http.get(f"/api/runs/{run['id']}/metrics", params={"limit": 10_000}).json()
    with open(folder / "metrics.csv", newline="") as handle:
        rows = [(int(r["step"]), int(r["episode"])) for r in csv.DictReader(handle)]
    assert [(m["step"], m["episode"]) for m in metrics] == rows and rows[-1][0] <= done["checkpoint_step"]
    database.dispose()
