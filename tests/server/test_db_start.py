"""Bad databases at start: a malformed or unreachable URL, or a schema newer than the code, is refused by
``mbhi db upgrade`` and ``mbhi serve`` with a message naming it (password masked), and nothing stored
changes; a schema at an older revision is upgraded, its rows kept."""

from __future__ import annotations

import socket
import subprocess
import sys

import pytest
from sqlalchemy import func, inspect, select, text
from typer.testing import CliRunner

from data_support import insert_project_row
from mbhi.cli import app
from server.db import Database, DatabaseRefusedError, alembic_config
from server.models import Label, Project
from server.schemas import ProjectCreate
from server.services import projects

runner = CliRunner()
FUTURE = "0999_from_a_newer_mbhi"


def _head() -> str:
    from alembic.script import ScriptDirectory

    return ScriptDirectory.from_config(alembic_config("sqlite://")).get_current_head()


def _closed_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _serve(url: str, tmp_path) -> subprocess.CompletedProcess:
    """``mbhi serve`` in its own process; a refused database must end it at once."""
    return subprocess.run(
        [sys.executable, "-m", "mbhi.cli", "serve", "--db", url, "--data-dir", str(tmp_path / "data"),
         "--port", "0", "--view-port", "0"],
        capture_output=True, text=True, timeout=120,
    )


BAD_URLS = [
    ("not a url", "malformed database URL 'not a url'"),
    ("postgresql+psycopg://mbhi:s3cret@127.0.0.1:notaport/x", "malformed database URL"),
    ("mysql://mbhi:s3cret@127.0.0.1/x", "backend 'mysql' is not supported"),
    ("postgresql+nodriver://mbhi:s3cret@127.0.0.1/x", "its driver is not installed"),
    ("sqlite:////proc/mbhi/x.db", "cannot create its folder"),
]


@pytest.mark.parametrize(("url", "message"), BAD_URLS)
def test_db_upgrade_refuses_a_bad_url_naming_it(url, message):
    result = runner.invoke(app, ["db", "upgrade", "--db", url])
    assert result.exit_code == 2, result.output
    assert message in result.output and "s3cret" not in result.output


def test_an_unreachable_server_is_refused_naming_it_with_the_password_masked(tmp_path):
    url = f"postgresql+psycopg://mbhi:s3cret@127.0.0.1:{_closed_port()}/mbhi"
    result = runner.invoke(app, ["db", "upgrade", "--db", url])
    assert result.exit_code == 2, result.output
    assert "cannot reach the database at postgresql+psycopg://mbhi:***@127.0.0.1" in result.output
    assert "s3cret" not in result.output
    served = _serve(url, tmp_path)
    assert served.returncode == 2, served.stdout + served.stderr
    assert "cannot reach the database" in served.stderr and "s3cret" not in served.stdout + served.stderr
    assert not (tmp_path / "data").exists()  # nothing started, nothing written


def test_a_bad_url_is_refused_by_the_database_handle_itself():
    with pytest.raises(DatabaseRefusedError, match=r"malformed database URL 'x://u:\*\*\*@h:p/d'"):
        Database("x://u:s3cret@h:p/d")


def test_an_older_schema_is_upgraded_keeping_its_rows(empty_database_url):
    database_url = empty_database_url
    old = Database(database_url)
    old.upgrade("0001")
    with old.session() as session:
        insert_project_row(session)
    old.dispose()
    result = runner.invoke(app, ["db", "upgrade", "--db", database_url])
    assert result.exit_code == 0, result.output
    upgraded = Database(database_url)
    assert upgraded.current_revision() == _head() and _head() in result.output
    with upgraded.session() as session:
        assert session.scalars(select(Project.name)).all() == ["kept"]
    upgraded.dispose()


def _snapshot(database: Database) -> tuple:
    with database.session() as session:
        revision = session.scalar(text("SELECT version_num FROM alembic_version"))
        return revision, sorted(inspect(session.connection()).get_table_names()), session.scalars(select(Project.name)).all(), session.scalar(select(func.count()).select_from(Label))


def test_a_newer_schema_is_refused_naming_both_revisions_and_nothing_changes(database, tmp_path):
    with database.session() as session:
        projects.create_project(session, None, ProjectCreate(name="precious", env_id="mbhi/PuckWorld-L-v0"))
        session.execute(text("UPDATE alembic_version SET version_num = :v"), {"v": FUTURE})
    before = _snapshot(database)
    database.dispose()
    result = runner.invoke(app, ["db", "upgrade", "--db", database.url])
    served = _serve(database.url, tmp_path)
    for status, output in ((result.exit_code, result.output), (served.returncode, served.stderr)):
        assert status == 2, output
        assert f"schema revision {FUTURE}" in output and f"its newest is {_head()}" in output
    assert not (tmp_path / "data").exists()
    with pytest.raises(DatabaseRefusedError, match=FUTURE):
        database.upgrade()
    assert _snapshot(database) == before == (FUTURE, before[1], ["precious"], 0)
