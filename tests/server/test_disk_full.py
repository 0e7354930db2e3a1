"""A full disk under labelling: the SQLite file on a size-limited tmpfs the test mounts and fills. A label
the disk cannot take is refused with 507 and a message naming the full disk; nothing stored is lost or
corrupted, and labels are taken again once there is space."""

from __future__ import annotations

from fastapi.testclient import TestClient
from sqlalchemy import text

from labeling_ui.scenario import seed_labelling_project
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

