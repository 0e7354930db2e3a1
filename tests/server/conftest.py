"""Fixtures of the server tests: a real SQLite file under tmp_path, the real app, users with tokens."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from data_support import Api
from server.app import create_app
from server.db import Database
from server.services import users


@pytest.fixture
def database(tmp_path) -> Database:
    db = Database(f"sqlite:///{tmp_path / 'mbhi.db'}")
    db.upgrade()
    yield db
    db.dispose()


@pytest.fixture
def api(database, tmp_path) -> Api:
    app = create_app(database, tmp_path / "data")
    tokens, ids = {}, {}
    with database.session() as session:
        for name, role in [("admin", "admin"), ("researcher", "researcher"), ("overseer", "overseer"),
                           ("overseer2", "overseer")]:
            created = users.create_user(session, name, role)
            tokens[name], ids[name] = created.token, created.user.id
    with TestClient(app) as client:
        yield Api(client, database, tokens, ids)
