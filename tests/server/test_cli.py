"""``mbhi db upgrade`` and ``mbhi user add NAME --role ROLE`` on a real SQLite file."""

from typer.testing import CliRunner

from mbhi.cli import app
from server.db import Database
from server.services.users import user_for_token

runner = CliRunner()


def test_db_upgrade_then_user_add(tmp_path):
    url = f"sqlite:///{tmp_path / 'cli.db'}"
    upgraded = runner.invoke(app, ["db", "upgrade", "--db", url])
    assert upgraded.exit_code == 0, upgraded.output
    database = Database(url)
    assert database.current_revision() is not None and database.current_revision() in upgraded.output
    added = runner.invoke(app, ["user", "add", "alice", "--role", "researcher", "--db", url])
    assert added.exit_code == 0, added.output
    token = added.output.strip()
    with database.session() as session:
        user = user_for_token(session, token)
    assert user is not None and (user.name, user.role) == ("alice", "researcher")
    again = runner.invoke(app, ["user", "add", "alice", "--role", "overseer", "--db", url])
    assert again.exit_code == 1 and "already exists" in again.output
    bad = runner.invoke(app, ["user", "add", "bob", "--role", "boss", "--db", url])
    assert bad.exit_code == 2 and "role" in bad.output
    database.dispose()


def test_default_database_lives_in_data_dir(tmp_path, monkeypatch):
    monkeypatch.delenv("MBHI_DATABASE_URL", raising=False)
    result = runner.invoke(app, ["user", "add", "root", "--role", "admin", "--data-dir", str(tmp_path / "d")])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "d" / "mbhi.db").is_file()


def test_database_url_from_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("MBHI_DATABASE_URL", f"sqlite:///{tmp_path / 'env.db'}")
    assert runner.invoke(app, ["db", "upgrade"]).exit_code == 0
    assert (tmp_path / "env.db").is_file()
