"""No input makes a 500: malformed bodies, ids and parameters across the routes are 4xx."""

import pytest

from data_support import add_episodes, transition_ids

BIG = 10**30


@pytest.fixture
def project(api, database):
    project = api.create_project()
    add_episodes(database, project["id"], 1, 3)
    return project


def _cases(pid: int, tid: int):
    return [
        ("put", f"/api/transitions/{tid}/label", {"json": {"catastrophe": None}}),
        ("put", f"/api/transitions/{tid}/label", {"json": [1, 2]}),
        ("put", f"/api/transitions/{tid}/label", {"content": b"\xff\xfe", "headers": {"Content-Type": "application/json"}}),
        ("put", f"/api/transitions/{tid}/label", {"content": b"catastrophe=1", "headers": {"Content-Type": "text/plain"}}),
        ("put", f"/api/transitions/{BIG}/label", {"json": {"catastrophe": True}}),
        ("put", "/api/transitions/-3/label", {"json": {"catastrophe": True}}),
        ("post", "/api/labels", {"json": {"labels": [{"transition_id": BIG, "catastrophe": True}]}}),
        ("post", "/api/labels", {"json": {"labels": "all"}}),
        ("post", "/api/labels", {"json": {"labels": [{"transition_id": tid, "catastrophe": True}] * 10_001}}),
        ("post", f"/api/projects/{pid}/queue", {"params": {"n": BIG}}),
        ("post", f"/api/projects/{pid}/queue", {"params": {"lock_seconds": "nan"}}),
        ("post", f"/api/projects/{pid}/queue", {"params": {"lock_seconds": "inf"}}),
        ("post", f"/api/projects/{BIG}/queue/episode", {}),
        ("get", f"/api/projects/{pid}/transitions", {"params": {"after": BIG}}),
        ("get", f"/api/projects/{pid}/transitions", {"params": {"after": -1}}),
        ("get", f"/api/projects/{pid}/episodes", {"params": {"run_id": "x"}}),
        ("get", f"/api/episodes/{BIG}", {}),
        ("post", "/api/projects", {"json": {"name": "x" * 1000, "env_id": "mbhi/PuckWorld-L-v0"}}),
        ("post", "/api/projects", {"json": {"name": "x", "env_id": "mbhi/PuckWorld-L-v0", "overrides": [1]}}),
        ("post", "/api/projects", {"json": {"name": "x", "env_id": "../../etc/passwd"}}),
        ("post", "/api/projects", {"json": {"name": "x", "env_id": "envs:nothing/Here-v0"}}),
        ("post", "/api/projects", {"json": {"name": "x", "env_id": "Ant-v5"}}),  # MuJoCo not installed
        ("post", f"/api/projects/{pid}/import", {"params": {"format": "jsonl"}, "content": b'{"s": [1e999]}\n'}),
        ("post", f"/api/projects/{pid}/import", {"params": {"format": "jsonl"}, "content": b"[]\n"}),
        ("post", f"/api/projects/{pid}/import", {"params": {"format": "jsonl"}, "content": b'{"s":[0,0,0,0,0,0],"a":[0,0],"s_next":[0,0,0,0,0,0],"r":0,"d":false,"episode":99999999999}\n'}),
        ("post", f"/api/projects/{pid}/import", {"params": {"format": "npz"}, "content": b""}),
        ("post", "/api/users", {"json": {"name": "a b/c", "role": "overseer"}}),
        ("post", f"/api/users/{BIG}/tokens", {}),
    ]


def test_no_bad_input_is_a_server_error(api, database, project):
    tid = transition_ids(database, project["id"])[0]
    for method, path, kwargs in _cases(project["id"], tid):
        response = getattr(api, method)(path, who="admin", **kwargs)
        assert 400 <= response.status_code < 500, (method, path, response.status_code, response.text[:300])


def test_npz_with_pickled_objects_is_refused(api, project):
    import io

    import numpy as np

    buffer = io.BytesIO()
    np.savez(buffer, s=np.array([{"x": 1}], dtype=object))
    response = api.post(f"/api/projects/{project['id']}/import", who="researcher", params={"format": "npz"},
                        content=buffer.getvalue())
    assert response.status_code == 422


def test_a_value_of_another_json_type_is_refused_not_coerced(api, project):
    body = {"n_transitions": 10, "label_with_oracle": 0}  # 0 is no boolean
    response = api.post(f"/api/projects/{project['id']}/generate", who="researcher", json=body)
    assert response.status_code == 422 and response.json()["detail"][0]["loc"] == ["body", "label_with_oracle"]
    response = api.post(f"/api/projects/{project['id']}/generate", who="researcher", json={"n_transitions": "10"})
    assert response.status_code == 422 and response.json()["detail"][0]["loc"] == ["body", "n_transitions"]


def test_a_wrong_method_names_every_method_of_its_path(api):
    response = api.client.request("OPTIONS", "/api/projects")  # GET and POST are two routes of one path
    assert response.status_code == 405 and response.headers["allow"] == "GET, POST"
    response = api.delete("/api/projects/1")
    assert response.status_code == 405 and response.headers["allow"] == "GET"


def test_the_schema_documents_the_errors_a_route_can_answer(api):
    paths = api.client.get("/openapi.json").json()["paths"]
    assert sorted(paths["/api/transitions/{transition_id}/label"]["put"]["responses"]) == ["200", "400", "401", "403", "404", "422", "503", "507"]
    assert sorted(paths["/api/projects/{project_id}"]["get"]["responses"]) == ["200", "401", "404", "422", "503"]  # any role
    assert "409" in paths["/api/projects"]["post"]["responses"] and "401" not in paths["/api/health"]["get"]["responses"]


def test_the_schema_names_the_override_keys_a_launch_accepts(api, project):
    schemas = api.client.get("/openapi.json").json()["components"]["schemas"]
    keys = schemas["RunLaunch"]["properties"]["overrides"]["propertyNames"]["enum"]
    assert "hidden" in keys and "gama" not in keys
    assert schemas["SweepLaunch"]["properties"]["variants"]["additionalProperties"]["propertyNames"]["enum"] == keys
    # a key outside the list is refused as the schema says, naming it
    response = api.post(f"/api/projects/{project['id']}/runs", who="researcher", json={"algo": "ddpg", "overrides": {"gama": 0.9}})
    assert response.status_code == 422 and "unknown override key(s) gama" in response.text
