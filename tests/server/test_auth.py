"""Bearer tokens and roles (server/auth.py, server/services/users.py), through the real app."""

import pytest
from sqlalchemy import text

from server.services import users


def test_health_needs_no_token(api):
    response = api.client.get("/api/health")
    assert response.status_code == 200
    assert response.json()["status"] == "ok" and response.json()["schema_revision"]


@pytest.mark.parametrize("path", ["/api/projects", "/api/users/me", "/api/users", "/api/projects/1/progress"])
def test_routes_need_a_token(api, path):
    assert api.client.get(path).status_code == 401
    assert api.client.get(path, headers={"Authorization": "Bearer mbhi_wrong"}).status_code == 401
    assert api.client.get(path, headers={"Authorization": "Basic abc"}).status_code == 401


def test_me_names_the_token_owner(api):
    assert api.get("/api/users/me", who="overseer2").json()["name"] == "overseer2"


def test_roles_gate_routes(api):
    body = {"name": "p", "env_id": "mbhi/PuckWorld-L-v0"}
    assert api.post("/api/projects", who="overseer", json=body).status_code == 403
    assert api.get("/api/users", who="researcher").status_code == 403
    assert api.post("/api/users", who="researcher", json={"name": "x", "role": "admin"}).status_code == 403
    project = api.create_project()
    assert api.put("/api/transitions/1/label", who="researcher", json={"catastrophe": True}).status_code == 403
    assert api.post(f"/api/projects/{project['id']}/queue", who="researcher").status_code == 403
    # an admin passes every role check
    assert api.post("/api/projects", who="admin", json={**body, "name": "q"}).status_code == 201


def test_admin_creates_user_whose_token_works(api):
    response = api.post("/api/users", who="admin", json={"name": "carol", "role": "overseer"})
    assert response.status_code == 201
    token = response.json()["token"]
    me = api.client.get("/api/users/me", headers={"Authorization": f"Bearer {token}"})
    assert me.json()["name"] == "carol" and me.json()["role"] == "overseer"
    assert api.post("/api/users", who="admin", json={"name": "carol", "role": "overseer"}).status_code == 409
    bad = api.post("/api/users", who="admin", json={"name": "dave", "role": "boss"})
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["body", "role"]


def test_extra_tokens_and_unknown_user(api):
    response = api.post(f"/api/users/{api.user_ids['overseer']}/tokens", who="admin")
    assert response.status_code == 201
    token = response.json()["token"]
    assert api.client.get("/api/users/me", headers={"Authorization": f"Bearer {token}"}).json()["name"] == "overseer"
    assert api.post("/api/users/9999/tokens", who="admin").status_code == 404


def test_no_route_returns_tokens_and_tokens_are_hashed(api):
    listing = api.get("/api/users", who="admin")
    assert listing.status_code == 200
    assert {u["name"] for u in listing.json()} >= {"admin", "researcher", "overseer"}
    text_out = listing.text + api.get("/api/users/me", who="admin").text
    for token in api.tokens.values():
        assert token not in text_out
    with api.database.engine.connect() as connection:
        stored = [row[0] for row in connection.execute(text("SELECT token_hash FROM tokens"))]
    assert users.hash_token(api.tokens["overseer"]) in stored
    assert not set(api.tokens.values()) & set(stored)


def test_revoked_token_is_refused(api):
    with api.database.engine.begin() as connection:
        connection.execute(text("UPDATE tokens SET revoked_at = CURRENT_TIMESTAMP WHERE user_id = :u"),
                           {"u": api.user_ids["overseer2"]})
    assert api.get("/api/users/me", who="overseer2").status_code == 401
