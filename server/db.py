"""The database: one engine per URL, short sessions, schema upgrades through Alembic.

SQLite (the embedded default) is opened in WAL mode with ``synchronous=NORMAL``, a busy timeout and
foreign keys on. In WAL mode a commit has reached the operating system before ``COMMIT`` returns, so a
transaction acknowledged to a client survives the server process being killed (``SIGKILL``); only a power
loss or kernel crash may roll back the last commits (https://sqlite.org/pragma.html#pragma_synchronous).
Any other SQLAlchemy URL (PostgreSQL) works unchanged: nothing below the pragmas is SQLite-only, and the
upsert construct used (:func:`dialect_insert`) is the dialect's ``INSERT .. ON CONFLICT``; on PostgreSQL
the upserts of many rows send arrays (``server.upsert_many``).
``postgresql://`` URLs use psycopg 3 (``postgresql+psycopg://``).

A database the service cannot use is refused before anything is written, with a
:class:`DatabaseRefusedError` that names its URL (password masked): a malformed URL, a backend other
than SQLite or PostgreSQL, a missing driver, a server that cannot be reached, or a schema at an Alembic
revision this code does not know (written by a newer version). A schema at an older revision is upgraded.
"""

from __future__ import annotations

import functools
import os
import re
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.engine import URL, make_url
from sqlalchemy.exc import ArgumentError, DBAPIError, NoSuchModuleError
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.pool import StaticPool

from server.db_outage import OutageTracker
from server.sqlite_writer import WriterLock, lock_path

DEFAULT_URL_ENV = "MBHI_DATABASE_URL"
DEFAULT_DATA_DIR = "mbhi-data"
BUSY_TIMEOUT_MS = 30_000
CONNECT_TIMEOUT_S = 10
POOL_SIZE = 16  # connections an engine keeps open (and as many more it may open at a burst)
BACKENDS = ("sqlite", "postgresql")
MIGRATIONS_DIR = Path(__file__).resolve().parent.parent / "migrations"


def default_url(data_dir: Path | str = DEFAULT_DATA_DIR) -> str:
    """``$MBHI_DATABASE_URL`` if set, else an SQLite file ``mbhi.db`` in ``data_dir``."""
    return os.environ.get(DEFAULT_URL_ENV) or f"sqlite:///{Path(data_dir).resolve() / 'mbhi.db'}"


def _set_sqlite_pragmas(dbapi_connection: Any, connection_record: Any, busy_timeout_ms: int = BUSY_TIMEOUT_MS) -> None:
    cursor = dbapi_connection.cursor()
    cursor.execute(f"PRAGMA busy_timeout={busy_timeout_ms}")
    cursor.execute("PRAGMA journal_mode=WAL")
    cursor.execute("PRAGMA synchronous=NORMAL")
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.close()


class Database:
    """An engine for ``url`` and a session factory.

    Args:
        url: any SQLAlchemy URL, e.g. ``sqlite:////abs/path/mbhi.db`` or ``postgresql+psycopg://...``.
        busy_timeout_ms: how long an SQLite writer waits for another's lock before "database is locked".

    ``outage`` (:class:`server.db_outage.OutageTracker`) says once in the log when the database stops
    answering and once when it is back.
    """

    def __init__(self, url: str, *, busy_timeout_ms: int = BUSY_TIMEOUT_MS) -> None:
        parsed = parse_url(url)
        self.url = parsed.render_as_string(hide_password=False)
        self.shown_url = masked(url)
        self.outage = OutageTracker(self.shown_url, parsed.password)
        self.is_sqlite = parsed.get_backend_name() == "sqlite"
        kwargs: dict[str, Any] = {}
        self._writer_lock: WriterLock | None = None
        if self.is_sqlite:
            database = parsed.database or ""
            lock_file = None if database in ("", ":memory:") else lock_path(Path(database).resolve())
            if lock_file is None:
                kwargs["poolclass"] = StaticPool
                kwargs["connect_args"] = {"check_same_thread": False}
            else:
                try:
                    Path(database).parent.mkdir(parents=True, exist_ok=True)
                except OSError as exc:
                    raise DatabaseRefusedError(f"database URL {self.shown_url}: cannot create its folder ({exc})") from None
                kwargs["pool_size"] = POOL_SIZE
                kwargs["max_overflow"] = POOL_SIZE
        else:
            # As many kept connections as SQLite's: with the default five, eight overseers' requests
            # kept opening new PostgreSQL connections (a backend started, four set-up queries), the
            # tail of the queue's latency (docs/decisions.md, "Figures behind the code's choices").
            kwargs["pool_size"] = POOL_SIZE
            kwargs["max_overflow"] = POOL_SIZE
            kwargs["pool_pre_ping"] = True
            kwargs["connect_args"] = {"connect_timeout": CONNECT_TIMEOUT_S}
        try:
            self.engine: Engine = create_engine(parsed, **kwargs)
        except (ImportError, NoSuchModuleError) as exc:
            raise DatabaseRefusedError(
                f"database URL {self.shown_url}: its driver is not installed ({exc}); PostgreSQL takes "
                'postgresql+psycopg:// with pip install -e ".[postgres]"'
            ) from None
        if self.is_sqlite:
            event.listen(self.engine, "connect", functools.partial(_set_sqlite_pragmas, busy_timeout_ms=busy_timeout_ms))
            self._writer_lock = WriterLock(busy_timeout_ms / 1000, lock_file)
            self._writer_lock.install(self.engine)
        self.outage.install(self.engine)
        self._sessions = sessionmaker(self.engine, expire_on_commit=False)

    @contextmanager
    def session(self) -> Iterator[Session]:
        """A session that commits when the block ends normally and rolls back on an exception."""
        session = self._sessions()
        try:
            yield session
            session.commit()
        except BaseException:
            session.rollback()
            raise
        finally:
            session.close()

    def upgrade(self, revision: str = "head") -> None:
        """Run the Alembic migrations of ``migrations/`` up to ``revision`` on this database.

        Raises:
            DatabaseRefusedError: the database cannot be reached, or its schema is at a revision these
                migrations do not know (nothing is changed then).
        """
        from alembic import command

        with self.connect() as connection:
            config = alembic_config(self.url)
            self._refuse_unknown_revision(connection, config)
            config.attributes["connection"] = connection
            command.upgrade(config, revision)
            connection.commit()

    @contextmanager
    def connect(self):
        """A connection, or a :class:`DatabaseRefusedError` naming the URL when the database cannot be
        reached (server down, wrong credentials, an SQLite file that cannot be opened)."""
        try:
            connection = self.engine.connect()
        except DBAPIError as exc:
            reason = str(exc.orig).strip() or type(exc.orig).__name__
            raise DatabaseRefusedError(f"cannot reach the database at {self.shown_url}: {reason}") from None
        with connection:
            yield connection

    def _refuse_unknown_revision(self, connection, config) -> None:
        from alembic.runtime.migration import MigrationContext
        from alembic.script import ScriptDirectory

        scripts = ScriptDirectory.from_config(config)
        known = {script.revision for script in scripts.walk_revisions()}
        current = MigrationContext.configure(connection).get_current_heads()
        unknown = [revision for revision in current if revision not in known]
        if unknown:
            raise DatabaseRefusedError(
                f"the database at {self.shown_url} has schema revision {', '.join(unknown)}, which this version "
                f"of mbhi does not know (its newest is {scripts.get_current_head()}): it was written by a newer "
                "version. Upgrade mbhi, or use another database; nothing was changed."
            )

    def current_revision(self) -> str | None:
        """The Alembic revision the database is at (``None`` before the first upgrade)."""
        from alembic.runtime.migration import MigrationContext

        with self.connect() as connection:
            return MigrationContext.configure(connection).get_current_revision()

    def dispose(self) -> None:
        """Close every pooled connection (and SQLite's writer lock file)."""
        self.engine.dispose()
        if self._writer_lock is not None:
            self._writer_lock.close()


class DatabaseRefusedError(Exception):
    """A database the service will not start on; the message names its URL, password masked."""


def masked(url: str) -> str:
    """``url`` with its password replaced by ``***``, also when it does not parse."""
    try:
        return make_url(url).render_as_string(hide_password=True)
    except (ArgumentError, ValueError):
        return re.sub(r"(://[^:/@]*:)[^@]*@", r"\1***@", url)


def parse_url(url: str) -> URL:
    """``url`` as an SQLAlchemy URL of a supported backend (``postgresql://`` means psycopg 3).

    Raises:
        DatabaseRefusedError: a malformed URL or an unsupported backend, naming it (password masked).
    """
    try:
        parsed = make_url(url)
    except (ArgumentError, ValueError) as exc:
        raise DatabaseRefusedError(f"malformed database URL {masked(url)!r}: {exc}") from None
    backend = parsed.get_backend_name()
    if backend not in BACKENDS:
        raise DatabaseRefusedError(
            f"database URL {masked(url)}: backend {backend!r} is not supported; use sqlite:///PATH or "
            "postgresql+psycopg://USER:PASSWORD@HOST:5432/NAME"
        )
    if parsed.drivername == "postgresql":
        parsed = parsed.set(drivername="postgresql+psycopg")
    return parsed


def alembic_config(url: str):
    """An Alembic ``Config`` for the shipped ``migrations/alembic.ini`` pointed at ``url``."""
    from alembic.config import Config

    config = Config(str(MIGRATIONS_DIR / "alembic.ini"))
    config.set_main_option("script_location", str(MIGRATIONS_DIR))
    config.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return config


IN_CHUNK = 5000


def chunks(items: Sequence, size: int = IN_CHUNK) -> Iterator[Sequence]:
    """``items`` in slices of ``size``: keeps ``IN (...)`` lists under every backend's parameter limit."""
    for start in range(0, len(items), size):
        yield items[start : start + size]


def _insert_function(dialect: str):
    """``sqlite.insert`` or ``postgresql.insert``; other backends are refused."""
    if dialect not in BACKENDS:
        raise RuntimeError(f"the service runs on SQLite or PostgreSQL; database backend {dialect!r} is not supported")
    return sqlite.insert if dialect == "sqlite" else postgresql.insert


@functools.cache
def dialect_insert(dialect: str, table):
    """The ``INSERT`` into ``table`` of the dialect named ``dialect`` (``sqlite`` or ``postgresql``), one
    shared construct per dialect and table: its ``excluded`` columns, which an upsert's ``SET`` reads,
    are built once, and so are the upserts built on it (``functools.cache`` per dialect) rather than
    for every statement (a tenth of a labelling request's CPU time, measured)."""
    return _insert_function(dialect)(table)
