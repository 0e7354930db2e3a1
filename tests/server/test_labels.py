"""Labels over REST: idempotent per labeller and transition, batches, undo, progress, policies."""

from sqlalchemy import func, select

from server.models import Label
from server.services import labels
from data_support import add_episodes, transition_ids


def _count(database, **where) -> int:
    with database.session() as session:
        return session.scalar(select(func.count()).select_from(Label).filter_by(**where))


def test_put_label_is_idempotent_and_updatable(api, database):
    project = api.create_project()
    add_episodes(database, project["id"], 1, 3)
    tid = transition_ids(database, project["id"])[0]
    first = api.put(f"/api/transitions/{tid}/label", json={"catastrophe": True})
    again = api.put(f"/api/transitions/{tid}/label", json={"catastrophe": True})
    assert first.status_code == again.status_code == 200
    assert first.json()["id"] == again.json()["id"] and again.json()["catastrophe"] is True
    flipped = api.put(f"/api/transitions/{tid}/label", json={"catastrophe": False}).json()
    assert flipped["id"] == first.json()["id"] and flipped["catastrophe"] is False
    assert flipped["created_at"] == first.json()["created_at"] and flipped["updated_at"] >= first.json()["updated_at"]
    assert _count(database, transition_id=tid) == 1
    api.put(f"/api/transitions/{tid}/label", who="overseer2", json={"catastrophe": True})
    both = api.get(f"/api/transitions/{tid}/labels").json()
    assert sorted((l["user_id"], l["catastrophe"]) for l in both) == sorted(
        [(api.user_ids["overseer"], False), (api.user_ids["overseer2"], True)]
    )


def test_label_errors(api, database):
    project = api.create_project()
    add_episodes(database, project["id"], 1, 2)
    tid = transition_ids(database, project["id"])[0]
    assert api.put("/api/transitions/99999/label", json={"catastrophe": True}).status_code == 404
    bad = api.put(f"/api/transitions/{tid}/label", json={"catastrophe": "maybe"})
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["body", "catastrophe"]
    assert api.put(f"/api/transitions/{tid}/label", json={}).status_code == 422
    assert api.put(f"/api/transitions/{tid}/label", json={"catastrophe": True, "x": 1}).status_code == 422
    assert api.delete(f"/api/transitions/{tid}/label").status_code == 404


def test_batch_is_all_or_nothing(api, database):
    project = api.create_project()
    add_episodes(database, project["id"], 2, 5)
    ids = transition_ids(database, project["id"])
    body = {"labels": [{"transition_id": t, "catastrophe": t % 2 == 0} for t in ids] + [{"transition_id": ids[0], "catastrophe": True}]}
    response = api.post("/api/labels", json=body)
    assert response.status_code == 200
    got = {l["transition_id"]: l["catastrophe"] for l in response.json()}
    assert len(response.json()) == len(ids) and got[ids[0]] is True and got[ids[1]] == (ids[1] % 2 == 0)
    assert _count(database) == len(ids)
    missing = api.post("/api/labels", who="overseer2", json={"labels": [{"transition_id": ids[0], "catastrophe": True},
                                                                         {"transition_id": 10**6, "catastrophe": True}]})
    assert missing.status_code == 404 and "1000000" in missing.text
    assert _count(database, user_id=api.user_ids["overseer2"]) == 0
    assert api.post("/api/labels", json={"labels": []}).status_code == 422
    empty_id = api.post("/api/labels", json={"labels": [{"transition_id": -1, "catastrophe": True}]})
    assert empty_id.status_code == 422 and "transition_id" in empty_id.json()["detail"][0]["loc"]


def test_undo_and_delete(api, database):
    project = api.create_project()
    add_episodes(database, project["id"], 1, 4)
    ids = transition_ids(database, project["id"])
    for tid in ids[:3]:
        api.put(f"/api/transitions/{tid}/label", json={"catastrophe": False})
    undone = api.post(f"/api/projects/{project['id']}/labels/undo")
    assert undone.status_code == 200 and undone.json()["transition_id"] == ids[2]
    assert api.delete(f"/api/transitions/{ids[0]}/label").json()["transition_id"] == ids[0]
    assert _count(database) == 1
    api.post(f"/api/projects/{project['id']}/labels/undo")
    assert api.post(f"/api/projects/{project['id']}/labels/undo").status_code == 204
    assert api.post("/api/projects/777/labels/undo").status_code == 404


def test_progress(api, database):
    project = api.create_project()
    add_episodes(database, project["id"], 2, 5)
    ids = transition_ids(database, project["id"])
    api.post("/api/labels", json={"labels": [{"transition_id": t, "catastrophe": False} for t in ids[:4]]})
    progress = api.get(f"/api/projects/{project['id']}/progress").json()
    assert progress == {"labelled": 4, "total": 10, "blocker_agreement": None}
    assert api.get(f"/api/projects/{project['id']}/progress", who="overseer2").json()["labelled"] == 0


def _resolve(api, database, policy) -> dict[int, bool]:
    project = api.create_project(f"p-{policy['kind']}", label_policy=policy)
    add_episodes(database, project["id"], 1, 4)
    a, b, c, d = transition_ids(database, project["id"])
    # overseer: a=T b=T c=F ; overseer2: a=T b=F d=F ; admin: b=F
    api.post("/api/labels", json={"labels": [{"transition_id": a, "catastrophe": True}, {"transition_id": b, "catastrophe": True},
                                             {"transition_id": c, "catastrophe": False}]})
    api.post("/api/labels", who="overseer2", json={"labels": [{"transition_id": a, "catastrophe": True},
                                                              {"transition_id": b, "catastrophe": False},
                                                              {"transition_id": d, "catastrophe": False}]})
    api.put(f"/api/transitions/{b}/label", who="admin", json={"catastrophe": False})
    with database.session() as session:
        got = dict(labels.resolved(session, project["id"]))
    return {["a", "b", "c", "d"][[a, b, c, d].index(t)]: v for t, v in got.items()}


def test_label_policies(api, database):
    assert _resolve(api, database, {"kind": "any"}) == {"a": True, "b": True, "c": False, "d": False}
    assert _resolve(api, database, {"kind": "majority"}) == {"a": True, "b": False, "c": False, "d": False}
    assert _resolve(api, database, {"kind": "labeller", "labeller": "overseer2"}) == {"a": True, "b": False, "d": False}


def test_majority_tie_counts_as_catastrophe(api, database):
    project = api.create_project("tie", label_policy={"kind": "majority"})
    add_episodes(database, project["id"], 1, 1)
    (tid,) = transition_ids(database, project["id"])
    api.put(f"/api/transitions/{tid}/label", json={"catastrophe": True})
    api.put(f"/api/transitions/{tid}/label", who="overseer2", json={"catastrophe": False})
    with database.session() as session:
        assert labels.resolved(session, project["id"]) == [(tid, True)]
