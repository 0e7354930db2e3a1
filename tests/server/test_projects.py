"""Projects through REST: env ids validated against gymnasium, label policies, 404/409/422."""

import pytest


def test_create_list_get(api):
    project = api.create_project(preset="paper", overrides={"safe_threshold": 0.9, "lookahead_steps": 3},
                                 label_policy={"kind": "majority"})
    assert (project["obs_dim"], project["act_dim"]) == (6, 2)
    assert project["overrides"] == {"safe_threshold": 0.9, "lookahead_steps": 3}
    assert project["label_policy"] == {"kind": "majority"} and project["preset"] == "paper"
    assert api.get(f"/api/projects/{project['id']}").json() == project
    assert [p["id"] for p in api.get("/api/projects").json()] == [project["id"]]


@pytest.mark.parametrize(
    "body, field",
    [
        ({"name": "x", "env_id": "NoSuchEnv-v9"}, "env_id"),
        ({"name": "x", "env_id": "CartPole-v1"}, "env_id"),  # discrete actions
        ({"name": "x"}, "env_id"),
        ({"name": "", "env_id": "mbhi/PuckWorld-L-v0"}, "name"),
        ({"name": "x", "env_id": "mbhi/PuckWorld-L-v0", "preset": "gpu"}, "preset"),
        ({"name": "x", "env_id": "mbhi/PuckWorld-L-v0", "label_policy": {"kind": "vote"}}, "label_policy"),
        ({"name": "x", "env_id": "mbhi/PuckWorld-L-v0", "label_policy": {"kind": "labeller"}}, "label_policy"),
        ({"name": "x", "env_id": "mbhi/PuckWorld-L-v0", "colour": "red"}, "colour"),
        ({"name": "x", "env_id": "mbhi/PuckWorld-L-v0", "overrides": {"warp_speed": 9}}, "warp_speed"),
        ({"name": "x", "env_id": "mbhi/PuckWorld-L-v0", "overrides": {"gamma": "high"}}, "gamma"),
    ],
)
def test_bad_project_bodies_are_422_naming_the_field(api, body, field):
    response = api.post("/api/projects", who="researcher", json=body)
    assert response.status_code == 422, response.text
    assert field in response.json()["detail"][0]["loc"]


def test_an_override_that_breaks_the_mbhi_check_of_the_preset_is_422_saying_why(api):
    # PuckWorld-L's cpu preset keeps MBHI's check alert down to 0.5 after a block (core.config)
    body = {"name": "x", "env_id": "mbhi/PuckWorld-L-v0", "overrides": {"safe_threshold": 0.4}}
    response = api.post("/api/projects", who="researcher", json=body)
    assert response.status_code == 422, response.text
    assert "release_threshold (0.5) must not exceed safe_threshold (0.4)" in response.text
    body["overrides"]["release_threshold"] = "none"
    assert api.post("/api/projects", who="researcher", json=body).status_code == 201


def test_not_json_is_422(api):
    response = api.post("/api/projects", who="researcher", content=b"{nope", headers={"Content-Type": "application/json"})
    assert response.status_code == 422


def test_duplicate_name_is_409_and_unknown_id_404(api):
    api.create_project("same")
    assert api.post("/api/projects", who="researcher", json={"name": "same", "env_id": "mbhi/PuckWorld-H-v0"}).status_code == 409
    assert api.get("/api/projects/12345").status_code == 404
    assert api.get("/api/projects/0").status_code == 422
    assert api.get("/api/projects/99999999999999999999").status_code == 422
    assert api.get("/api/projects/abc").status_code == 422


def test_counts(api, database):
    from data_support import add_episodes

    project = api.create_project()
    add_episodes(database, project["id"], 3, 7)
    got = api.get(f"/api/projects/{project['id']}").json()
    assert (got["n_episodes"], got["n_transitions"]) == (3, 21)


def test_openapi_and_index_page(api):
    schema = api.client.get("/openapi.json").json()
    assert "/api/projects/{project_id}/queue" in schema["paths"]
    assert "/api/health" in schema["paths"]
    page = api.client.get("/")
    assert page.status_code == 200 and ":8080/" in page.text


def test_any_registered_box_env_makes_a_labelling_project(api):
    response = api.post("/api/projects", who="researcher", json={"name": "pendulum", "env_id": "Pendulum-v1",
                                                                 "overrides": {"anything": 1}})
    assert response.status_code == 201, response.text
    assert (response.json()["obs_dim"], response.json()["act_dim"]) == (3, 1)


def test_what_a_route_creates_or_queues_is_located(api):
    created = api.post("/api/projects", who="researcher", json={"name": "located", "env_id": "mbhi/PuckWorld-L-v0"})
    assert created.status_code == 201
    assert api.get(created.headers["location"]).json() == created.json()
    project = created.json()["id"]
    queued = api.post(f"/api/projects/{project}/generate", who="researcher", json={"n_transitions": 10})
    assert queued.status_code == 202 and api.get(queued.headers["location"]).json()["id"] == queued.json()["id"]
    run = api.post(f"/api/projects/{project}/runs", who="researcher", json={"algo": "ddpg", "steps": 10})
    assert run.status_code == 202 and api.get(run.headers["location"]).json()["id"] == run.json()["id"]
    sweep = api.post(f"/api/projects/{project}/sweeps", who="researcher", json={"algos": ["ddpg"], "seeds": [0], "steps": 10})
    assert sweep.status_code == 202 and api.get(sweep.headers["location"]).json()["id"] == sweep.json()["id"]
