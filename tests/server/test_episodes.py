"""Episodes and transitions over REST: pagination, the caller's labels, shapes checked on storage."""

import numpy as np
import pytest

from server.errors import InvalidInputError
from server.services import episodes
from data_support import add_episodes, random_episode, transition_ids


def test_episode_pages(api, database):
    project = api.create_project()
    ids = add_episodes(database, project["id"], 5, 4)
    first = api.get(f"/api/projects/{project['id']}/episodes", params={"limit": 2}).json()
    assert [e["id"] for e in first["items"]] == ids[:2] and first["next_after"] == ids[1]
    rest = api.get(f"/api/projects/{project['id']}/episodes", params={"limit": 10, "after": first["next_after"]}).json()
    assert [e["id"] for e in rest["items"]] == ids[2:] and rest["next_after"] is None
    assert rest["items"][0]["env_id"] == "mbhi/PuckWorld-L-v0" and rest["items"][0]["length"] == 4


def test_transition_pages_cover_everything_once(api, database):
    project = api.create_project()
    add_episodes(database, project["id"], 3, 5)
    seen, after = [], None
    while True:
        params = {"limit": 4, **({"after": after} if after is not None else {})}
        page = api.get(f"/api/projects/{project['id']}/transitions", params=params).json()
        seen += [t["id"] for t in page["items"]]
        after = page["next_after"]
        if after is None:
            break
    assert seen == transition_ids(database, project["id"])
    assert api.get(f"/api/projects/{project['id']}/transitions", params={"limit": 1001}).status_code == 422


def test_episode_holds_arrays_and_my_labels(api, database):
    project = api.create_project()
    rng = np.random.default_rng(3)
    data = random_episode(rng, 6)
    with database.session() as session:
        episode_id = episodes.add_episode(session, project["id"], data, index=7, seed=11).id
    first = api.get(f"/api/episodes/{episode_id}").json()["transitions"][0]
    assert api.put(f"/api/transitions/{first['id']}/label", json={"catastrophe": True}).status_code == 200
    episode = api.get(f"/api/episodes/{episode_id}").json()
    assert episode["index"] == 7 and episode["seed"] == 11 and episode["length"] == 6
    got = episode["transitions"]
    assert [t["t"] for t in got] == list(range(6))
    np.testing.assert_array_equal(np.array([t["s"] for t in got], dtype=np.float32), data["s"])
    np.testing.assert_array_equal(np.array([t["a"] for t in got], dtype=np.float32), data["a"])
    np.testing.assert_array_equal(np.array([t["s_next"] for t in got], dtype=np.float32), data["s_next"])
    assert [t["d"] for t in got] == data["d"].tolist()
    assert [t["label"] for t in got] == [True, None, None, None, None, None]
    # another overseer sees only their own labels
    assert all(t["label"] is None for t in api.get(f"/api/episodes/{episode_id}", who="overseer2").json()["transitions"])
    assert api.get("/api/episodes/424242").status_code == 404


@pytest.mark.parametrize(
    "key, bad, message",
    [
        ("s", np.zeros((4, 5)), "shape"),
        ("a", np.zeros((4, 3)), "shape"),
        ("s_next", np.full((4, 6), np.nan), "NaN"),
        ("r", np.array([0, np.inf, 0, 0]), "NaN or infinity"),
        ("d", np.array([0, 2, 0, 0]), "booleans"),
    ],
)
def test_add_episode_rejects_bad_arrays(api, database, key, bad, message):
    project = api.create_project()
    data = random_episode(np.random.default_rng(0), 4)
    data[key] = bad
    with database.session() as session, pytest.raises(InvalidInputError) as info:
        episodes.add_episode(session, project["id"], data)
    assert info.value.loc[-1] == key and message in info.value.message
