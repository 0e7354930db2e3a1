"""server/db.py and the migrations: pragmas, schema equal to the models, arrays round-trip."""

import numpy as np
import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import inspect, text

from server.db import Database
from server.models import Base, decode_array, encode_array


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_sqlite_pragmas(database):
    with database.engine.connect() as connection:
        assert connection.execute(text("PRAGMA journal_mode")).scalar() == "wal"
        assert connection.execute(text("PRAGMA foreign_keys")).scalar() == 1
        assert connection.execute(text("PRAGMA busy_timeout")).scalar() == 30_000
        assert connection.execute(text("PRAGMA synchronous")).scalar() == 1  # NORMAL


def test_migrations_create_exactly_the_models(database):
    with database.engine.connect() as connection:
        diff = compare_metadata(MigrationContext.configure(connection, opts={"compare_type": True}), Base.metadata)
    assert diff == []
    assert set(inspect(database.engine).get_table_names()) >= set(Base.metadata.tables)


def test_upgrade_is_idempotent_and_reports_head(database):
    head = database.current_revision()
    database.upgrade()
    assert database.current_revision() == head is not None


def test_fresh_database_has_no_revision(tmp_path):
    db = Database(f"sqlite:///{tmp_path / 'new' / 'x.db'}")
    assert db.current_revision() is None
    db.upgrade()
    assert db.current_revision() is not None
    db.dispose()


def test_session_rolls_back_on_error(database):
    from server.models import User

    with pytest.raises(RuntimeError):
        with database.session() as session:
            session.add(User(name="ghost", role="overseer"))
            session.flush()
            raise RuntimeError("boom")
    with database.session() as session:
        assert session.query(User).filter_by(name="ghost").count() == 0


def test_foreign_keys_are_enforced(database):
    from sqlalchemy.exc import IntegrityError

    from server.models import Episode

    with pytest.raises(IntegrityError):
        with database.session() as session:
            session.add(Episode(project_id=999, index=0, source="import", length=1))


@pytest.mark.parametrize("shape", [(3,), (4, 5), (2, 3, 4), (0, 6)])
def test_float32_arrays_round_trip(shape):
    array = np.random.default_rng(0).normal(size=shape).astype(np.float32)
    back = decode_array(encode_array(array))
    assert back.dtype == np.float32 and back.shape == shape
    np.testing.assert_array_equal(back, array)


def test_decode_rejects_foreign_bytes():
    with pytest.raises(ValueError):
        decode_array(b"nope")


def test_migrations_render_for_postgresql(capsys):
    """Nothing SQLite-only in the schema: Alembic's offline mode writes the PostgreSQL DDL."""
    from alembic import command

    from server.db import alembic_config

    command.upgrade(alembic_config("postgresql://mbhi@localhost/mbhi"), "head", sql=True)
    ddl = capsys.readouterr().out
    assert "CREATE TABLE labels" in ddl and "BYTEA" in ddl and "TIMESTAMP WITH TIME ZONE" in ddl
    assert "PRAGMA" not in ddl
