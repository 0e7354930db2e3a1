"""The labelling queue over REST: episode order, soft locks, Blocker-disagreement ranking."""

import time

import numpy as np
import pytest
import torch
from sqlalchemy import select

from server.models import Blocker, Transition
from data_support import add_episodes, register_blocker, transition_ids


def _queue(api, project_id, who="overseer", **params):
    response = api.post(f"/api/projects/{project_id}/queue", who=who, params=params)
    assert response.status_code == 200, response.text
    return [item["transition"]["id"] for item in response.json()], response.json()


def test_episode_order_and_locks(api, database):
    project = api.create_project()
    add_episodes(database, project["id"], 3, 4)
    ids = transition_ids(database, project["id"])
    mine, _ = _queue(api, project["id"], n=5)
    assert mine == ids[:5]
    assert _queue(api, project["id"], n=5)[0] == ids[:5]  # asking again renews the same locks
    theirs, _ = _queue(api, project["id"], who="overseer2", n=5)
    assert theirs == ids[5:10]  # not shown what the first overseer holds
    api.post("/api/labels", json={"labels": [{"transition_id": t, "catastrophe": False} for t in mine]})
    assert _queue(api, project["id"], n=3)[0] == ids[10:12]  # labelled ones are done, held ones skipped
    assert _queue(api, project["id"], who="overseer2", n=20)[0] == ids[:5] + ids[5:10]  # can label the same too


@pytest.mark.parametrize("backend", ["postgresql"], indirect=True)
def test_asking_again_returns_held_items_another_request_has_row_locked(api, database):
    """Another request may row-lock a transition this overseer holds (it read it as open just before the
    overseer's lock committed; its upsert then refused it). ``SKIP LOCKED`` must not drop it from the
    overseer's next answer: CI once saw the second of two asks differ."""
    project = api.create_project()
    add_episodes(database, project["id"], 2, 5)
    ids = transition_ids(database, project["id"])
    mine, _ = _queue(api, project["id"], n=5)
    with database.session() as other:  # the other request, mid-choice, holding a row lock
        other.execute(select(Transition.id).where(Transition.id == mine[0]).with_for_update(key_share=True))
        assert _queue(api, project["id"], n=5)[0] == ids[:5]
        assert _queue(api, project["id"], who="overseer2", n=5)[0] == ids[5:10]


def test_locks_expire(api, database):
    project = api.create_project()
    add_episodes(database, project["id"], 1, 4)
    ids = transition_ids(database, project["id"])
    assert _queue(api, project["id"], n=4, lock_seconds=0.3)[0] == ids
    assert _queue(api, project["id"], who="overseer2", n=4)[0] == []
    time.sleep(0.4)
    assert _queue(api, project["id"], who="overseer2", n=4)[0] == ids


def test_next_episode(api, database):
    project = api.create_project()
    episode_ids = add_episodes(database, project["id"], 3, 3)
    first = api.post(f"/api/projects/{project['id']}/queue/episode")
    assert first.status_code == 200 and first.json()["id"] == episode_ids[0]
    assert api.post(f"/api/projects/{project['id']}/queue/episode", who="overseer2").json()["id"] == episode_ids[1]
    labels = [{"transition_id": t["id"], "catastrophe": False} for t in first.json()["transitions"]]
    api.post("/api/labels", json={"labels": labels})
    assert api.post(f"/api/projects/{project['id']}/queue/episode").json()["id"] == episode_ids[2]
    for episode in episode_ids[1:]:
        ts = api.get(f"/api/episodes/{episode}").json()["transitions"]
        api.post("/api/labels", json={"labels": [{"transition_id": t["id"], "catastrophe": True} for t in ts]})
    assert api.post(f"/api/projects/{project['id']}/queue/episode").status_code == 204


def test_ranked_by_blocker_disagreement(api, database, tmp_path):
    project = api.create_project()
    add_episodes(database, project["id"], 4, 10)
    model = register_blocker(database, tmp_path, project["id"])
    with database.session() as session:
        rows = session.query(Transition).filter_by(project_id=project["id"]).order_by(Transition.id).all()
        s, a, s2 = (np.stack([getattr(r, k) for r in rows]) for k in ("s", "a", "s_next"))
    with torch.inference_mode():
        members = model(torch.from_numpy(s), torch.from_numpy(a), torch.from_numpy(s2)).numpy()
    spread = members.std(axis=0)
    expected = [rows[i].id for i in np.argsort(-spread, kind="stable")[:8]]
    got, items = _queue(api, project["id"], n=8)
    assert got == expected
    np.testing.assert_allclose([i["disagreement"] for i in items], np.sort(spread)[::-1][:8], rtol=1e-5)
    episode = api.get(f"/api/episodes/{rows[0].episode_id}").json()
    np.testing.assert_allclose([t["blocker_p"] for t in episode["transitions"]], members.mean(axis=0)[:10], rtol=1e-5)
    # new transitions arriving after scoring are scored on the next request
    add_episodes(database, project["id"], 1, 5, seed=9)
    _queue(api, project["id"], who="overseer2", n=1)
    latest = api.get(f"/api/projects/{project['id']}/transitions", params={"after": rows[-1].id}).json()["items"]
    assert len(latest) == 5 and all(t["blocker_p"] is not None for t in latest)


def test_agreement_with_blocker(api, database, tmp_path):
    project = api.create_project()
    add_episodes(database, project["id"], 1, 20)
    register_blocker(database, tmp_path, project["id"], threshold=0.5)
    _queue(api, project["id"], n=1)  # scores the project
    items = api.get(f"/api/projects/{project['id']}/transitions", params={"limit": 20}).json()["items"]
    flagged = [t["blocker_p"] >= 0.5 for t in items]
    verdicts = [f if i % 4 else not f for i, f in enumerate(flagged)]  # disagree on every fourth
    api.post("/api/labels", json={"labels": [{"transition_id": t["id"], "catastrophe": v} for t, v in zip(items, verdicts)]})
    progress = api.get(f"/api/projects/{project['id']}/progress").json()
    assert progress["labelled"] == 20 and abs(progress["blocker_agreement"] - 15 / 20) < 1e-9


def test_missing_blocker_file_falls_back_to_episode_order(api, database, tmp_path):
    project = api.create_project()
    add_episodes(database, project["id"], 1, 5)
    with database.session() as session:
        session.add(Blocker(project_id=project["id"], version=1, path=str(tmp_path / "gone.pt"), metrics={}))
    assert _queue(api, project["id"], n=3)[0] == transition_ids(database, project["id"])[:3]


def test_queue_bad_input(api, database):
    project = api.create_project()
    assert api.post("/api/projects/9999/queue").status_code == 404
    assert api.post(f"/api/projects/{project['id']}/queue", params={"n": 0}).status_code == 422
    assert api.post(f"/api/projects/{project['id']}/queue", params={"lock_seconds": -1}).status_code == 422
    assert api.post(f"/api/projects/{project['id']}/queue").json() == []


def test_an_interception_reviews_episode_is_not_labelling_work(api, database):
    from data_support import random_episode
    from server.services import episodes
    from server.services.interceptions import REVIEW_SOURCE

    project = api.create_project()
    with database.session() as session:
        episodes.add_episode(session, project["id"], random_episode(np.random.default_rng(1), 1), source=REVIEW_SOURCE)
    generated = add_episodes(database, project["id"], 1, 4)
    assert api.post(f"/api/projects/{project['id']}/queue/episode").json()["id"] == generated[0]
