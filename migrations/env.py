"""Alembic environment: runs the migrations on the connection ``Database.upgrade()`` hands over, or on
an engine built from ``sqlalchemy.url``. ``render_as_batch`` because SQLite's ALTER TABLE is limited.

On SQLite a batch operation copies a table and drops the old one; with foreign keys on (the project's
connections turn them on) dropping ``runs`` would cascade-delete every row that references a run. The
migrations therefore run with SQLite's foreign keys off, as SQLite's own procedure for altering a table
says (https://sqlite.org/lang_altertable.html), check the keys before they commit, and turn them on again."""

from alembic import context
from sqlalchemy import engine_from_config, pool

from server.models import Base

config = context.config
target_metadata = Base.metadata


def run_migrations_offline() -> None:
    context.configure(
        url=config.get_main_option("sqlalchemy.url"),
        target_metadata=target_metadata,
        literal_binds=True,
        render_as_batch=True,
    )
    with context.begin_transaction():
        context.run_migrations()


def _run_on(connection) -> None:
    if connection.dialect.name != "sqlite":
        _migrate(connection)
        return
    connection.exec_driver_sql("PRAGMA foreign_keys=OFF")  # outside a transaction, where SQLite ignores it
    try:
        _migrate(connection)
        broken = connection.exec_driver_sql("PRAGMA foreign_key_check").fetchall()
        if broken:
            raise RuntimeError(f"the migration left rows whose foreign keys point nowhere: {broken[:5]}")
    except BaseException:
        connection.rollback()
        raise
    else:
        connection.commit()
    finally:  # after the transaction ended: the connection goes back to its pool checking keys again
        connection.exec_driver_sql("PRAGMA foreign_keys=ON")


def _migrate(connection) -> None:
    context.configure(connection=connection, target_metadata=target_metadata, render_as_batch=True)
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:
        _run_on(connection)
        return
    engine = engine_from_config(config.get_section(config.config_ini_section, {}), prefix="sqlalchemy.",
                                poolclass=pool.NullPool)
    with engine.connect() as connection:
        _run_on(connection)


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
