"""A new Blocker re-ranks the labelling queue in chunks (``server.services.scores.rerank``): meanwhile the
queue and the views serve the previous Blocker's ranking, whole, and answer without waiting for the
re-rank; once it is done they follow the new Blocker. ``mbhi bench --section queue-rerank`` measures the
same at a million transitions."""

import numpy as np
import pytest
import torch
from sqlalchemy import func, select, text

from data_support import add_episodes, insert_project_row, register_blocker
from server.db import Database
from server.models import Blocker, BlockerScore, Transition
from server.services import scores

N_EPISODES, LENGTH, CHUNK = 12, 1000, 4096  # 12,000 transitions: three chunks


def _spread_order(database, project_id, model) -> tuple[list[int], dict[int, float], dict[int, float]]:
    """The project's transition ids by ``model``'s member disagreement (Eq. 7), highest first, and its
    disagreement and mean probability by id."""
    with database.session() as session:
        rows = session.execute(
            select(Transition.id, Transition.s, Transition.a, Transition.s_next)
            .where(Transition.project_id == project_id).order_by(Transition.id)
        ).all()
    s, a, s2 = (torch.from_numpy(np.stack([getattr(r, k) for r in rows])) for k in ("s", "a", "s_next"))
    with torch.inference_mode():
        members = model(s, a, s2).numpy().astype(np.float64)
    spread, mean = members.std(axis=0), members.mean(axis=0)
    ids = [r.id for r in rows]
    order = [ids[i] for i in np.lexsort((ids, -spread))]  # the queue's order: disagreement, then id
    return order, dict(zip(ids, spread)), dict(zip(ids, mean))


def _queue(api, project_id, who, n=10):
    response = api.post(f"/api/projects/{project_id}/queue", who=who, params={"n": n})
    assert response.status_code == 200, response.text
    return response.json()


def _blocker_p(api, items) -> dict[int, float]:
    """The ``blocker_p`` the episode views show for the queue's ``items``, by transition id."""
    episodes = {}
    for item in items:
        episodes.setdefault(item["episode_id"], []).append(item["transition"]["id"])
    out = {}
    for episode_id, ids in episodes.items():
        for t in api.get(f"/api/episodes/{episode_id}").json()["transitions"]:
            if t["id"] in ids:
                out[t["id"]] = t["blocker_p"]
    return out


def _scored(database, blocker_id) -> int:
    with database.session() as session:
        return session.scalar(select(func.count()).select_from(BlockerScore).where(BlockerScore.blocker_id == blocker_id))


def _blocker_ids(database, project_id) -> list[int]:
    with database.session() as session:
        return list(session.scalars(select(Blocker.id).where(Blocker.project_id == project_id).order_by(Blocker.version)))


def test_the_queue_serves_the_previous_ranking_during_a_rerank_and_the_new_one_after(api, database, tmp_path):
    project = api.create_project()
    pid = project["id"]
    add_episodes(database, pid, N_EPISODES, LENGTH)
    first = register_blocker(database, tmp_path, pid, version=1, ranked=False)
    (first_id,) = _blocker_ids(database, pid)
    assert scores.rerank(database, first_id, chunk=CHUNK) == N_EPISODES * LENGTH
    old_order, old_spread, old_p = _spread_order(database, pid, first)
    held = _queue(api, pid, "overseer")
    assert [i["transition"]["id"] for i in held] == old_order[:10]

    second = register_blocker(database, tmp_path, pid, version=2, ranked=False)
    second_id = _blocker_ids(database, pid)[1]
    new_order, new_spread, new_p = _spread_order(database, pid, second)
    assert new_order[:20] != old_order[:20]  # the two Blockers rank differently: the test can tell them apart
    during = []

    def between_chunks(scored: int) -> None:
        """The re-rank has committed a chunk and goes on after this: a request now must be answered."""
        if during:
            return
        items = _queue(api, pid, "overseer2")
        during.append((scored, _scored(database, second_id), items, _blocker_p(api, items),
                       api.get(f"/api/projects/{pid}/blockers").json()))
        labelled = api.post("/api/labels", who="overseer2",
                            json={"labels": [{"transition_id": i["transition"]["id"], "catastrophe": False} for i in items]})
        assert labelled.status_code == 200, labelled.text

    assert scores.rerank(database, second_id, chunk=CHUNK, after_chunk=between_chunks) == N_EPISODES * LENGTH
    ((scored, stored, items, shown_p, listed),) = during
    assert scored == stored == CHUNK  # part-way, and the queue's request scored nothing for the new Blocker
    ids = [i["transition"]["id"] for i in items]
    assert ids == old_order[10:20]  # the previous ranking, whole (the first overseer holds its first ten)
    np.testing.assert_allclose([i["disagreement"] for i in items], [old_spread[t] for t in ids], rtol=1e-5)
    np.testing.assert_allclose([shown_p[t] for t in ids], [old_p[t] for t in ids], rtol=1e-5)
    assert [(b["version"], b["ranked_at"] is None) for b in listed] == [(2, True), (1, False)]

    after = _queue(api, pid, "overseer2")
    taken = set(old_order[:20])  # held by the first overseer, labelled by the second
    expected = [t for t in new_order if t not in taken][:10]
    assert [i["transition"]["id"] for i in after] == expected
    np.testing.assert_allclose([i["disagreement"] for i in after], [new_spread[t] for t in expected], rtol=1e-5)
    shown = _blocker_p(api, after)
    np.testing.assert_allclose([shown[t] for t in expected], [new_p[t] for t in expected], rtol=1e-5)
    assert api.get(f"/api/projects/{pid}/blockers").json()[0]["ranked_at"] is not None


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_a_blocker_whose_file_cannot_be_loaded_is_never_ranked(api, database, tmp_path):
    project = api.create_project()
    add_episodes(database, project["id"], 2, 50)
    first = register_blocker(database, tmp_path, project["id"], version=1)
    order, _, _ = _spread_order(database, project["id"], first)
    register_blocker(database, tmp_path, project["id"], version=2, ranked=False)
    broken = tmp_path / "blocker-2.pt"
    broken.write_bytes(b"not a Blocker")
    with pytest.raises((OSError, ValueError, RuntimeError)):
        scores.rerank(database, _blocker_ids(database, project["id"])[1])
    assert [i["transition"]["id"] for i in _queue(api, project["id"], "overseer")] == order[:10]


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_blockers_stored_before_the_rerank_column_stay_ranked(empty_database_url):
    old = Database(empty_database_url)
    old.upgrade("0008")
    with old.session() as session:
        insert_project_row(session, 1)
        session.execute(text(
            "INSERT INTO blockers (project_id, version, path, metrics, created_at) "
            "VALUES (1, 1, 'v1.pt', '{}', '2026-01-02 03:04:05')"
        ))
    old.upgrade()
    with old.session() as session:
        (blocker,) = session.scalars(select(Blocker)).all()
        assert blocker.ranked_at == blocker.created_at and blocker.path == "v1.pt"
    old.dispose()
