"""server/sqlite_writer.py: the threads of a process, and the processes on one file, queue for SQLite's
write lock in the service's own locks, not in SQLite's busy handler."""

import multiprocessing
import threading
import time

import pytest
from sqlalchemy import create_engine, event, func, select, text
from sqlalchemy.exc import OperationalError

from server.db import Database
from server.models import User
from server.sqlite_writer import WriterLock, lock_path


@pytest.fixture
def sqlite_db(tmp_path):
    db = Database(f"sqlite:///{tmp_path / 'w.db'}")
    db.upgrade()
    yield db
    db.dispose()


def _without_busy_wait(db: Database) -> None:
    """SQLite's busy timeout at 0 on every new connection of ``db``: a write that meets SQLite's own lock
    fails at once ("database is locked") instead of sleeping in the busy handler."""

    @event.listens_for(db.engine, "connect")
    def no_busy_wait(dbapi_connection, _record):
        dbapi_connection.execute("PRAGMA busy_timeout=0")

    db.engine.dispose()  # new connections, each with the pragma above


def test_a_waiting_writer_goes_the_moment_the_first_commits(sqlite_db):
    """A second writer that asks while the first holds the write waits in the service's lock and writes
    once the first has committed. With SQLite's busy timeout at 0 a write that reached SQLite while the
    first still held its lock would fail at once, so the second's success shows it never met SQLite's
    busy handler (whose retries would keep it waiting until 0.428 s); no wall-clock bound is needed."""
    _without_busy_wait(sqlite_db)
    committed, finished = {}, {}
    holding = threading.Event()

    def first():
        with sqlite_db.session() as session:
            session.add(User(name="first", role="overseer"))
            session.flush()
            holding.set()
            time.sleep(0.34)  # the second writer asks meanwhile
        committed["at"] = time.perf_counter()

    def second():
        holding.wait()
        with sqlite_db.session() as session:
            session.add(User(name="second", role="overseer"))
        finished["at"] = time.perf_counter()

    threads = [threading.Thread(target=first), threading.Thread(target=second)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    # "committed" is stamped after the first session's exit, so the second may finish a hair before it
    assert finished["at"] - committed["at"] >= -0.005
    with sqlite_db.session() as session:
        assert session.scalar(select(func.count()).select_from(User)) == 2


def test_readers_do_not_wait_for_a_writer(sqlite_db):
    holding, release = threading.Event(), threading.Event()

    def writer():
        with sqlite_db.session() as session:
            session.add(User(name="w", role="overseer"))
            session.flush()
            holding.set()
            release.wait(5)

    thread = threading.Thread(target=writer)
    thread.start()
    holding.wait(5)
    started = time.perf_counter()
    with sqlite_db.session() as session:
        assert session.scalar(select(func.count()).select_from(User)) == 0  # the writer has not committed
    assert time.perf_counter() - started < 0.5
    release.set()
    thread.join()


def test_a_writer_that_cannot_get_the_lock_fails_like_sqlite(tmp_path):
    engine = create_engine(f"sqlite:///{tmp_path / 'x.db'}")
    WriterLock(timeout_s=0.2).install(engine)
    with engine.begin() as connection:
        connection.execute(text("CREATE TABLE t (x INTEGER)"))
    with engine.connect() as holder:
        holder.execute(text("INSERT INTO t VALUES (1)"))  # holds the lock: its transaction is open
        errors = []

        def blocked():
            try:
                with engine.begin() as other:
                    other.execute(text("INSERT INTO t VALUES (2)"))
            except OperationalError as exc:
                errors.append(exc)

        thread = threading.Thread(target=blocked)
        started = time.perf_counter()
        thread.start()
        thread.join(5)
        waited = time.perf_counter() - started
        holder.rollback()
    assert len(errors) == 1 and "database is locked" in str(errors[0]) and 0.2 <= waited < 2
    with engine.begin() as connection:  # the rollback gave the lock back
        connection.execute(text("INSERT INTO t VALUES (3)"))
        assert connection.execute(text("SELECT x FROM t")).scalars().all() == [3]
    engine.dispose()


def _write_and_hold(url: str, holding, committed_at, hold_s: float) -> None:
    """In another process: add a user, hold the transaction open ``hold_s``, commit; stamp the commit."""
    database = Database(url)
    with database.session() as session:
        session.add(User(name="other process", role="overseer"))
        session.flush()
        holding.set()
        time.sleep(hold_s)
    committed_at.value = time.perf_counter()  # CLOCK_MONOTONIC: one clock for both processes
    database.dispose()


def _spawn_holder(url: str, hold_s: float):
    context = multiprocessing.get_context("spawn")
    holding, committed_at = context.Event(), context.Value("d", 0.0)
    process = context.Process(target=_write_and_hold, args=(url, holding, committed_at, hold_s))
    process.start()
    assert holding.wait(60), "the other process did not start writing"
    return process, committed_at


def test_a_writer_in_another_process_goes_the_moment_the_first_commits(sqlite_db, tmp_path):
    """``mbhi serve --workers N`` on SQLite: the API processes queue for the file's lock (flock), so a
    waiting writer is not left to SQLite's busy handler, whose retry after 0.328 s comes at 0.428 s."""
    process, committed_at = _spawn_holder(sqlite_db.url, hold_s=0.37)
    with sqlite_db.session() as session:
        session.add(User(name="this process", role="overseer"))
    finished = time.perf_counter()
    process.join(30)
    assert process.exitcode == 0
    assert lock_path(tmp_path / "w.db").exists()
    assert -0.005 <= finished - committed_at.value < 0.03
    with sqlite_db.session() as session:
        assert session.scalar(select(func.count()).select_from(User)) == 2


def test_a_writer_that_another_process_keeps_waiting_fails_naming_the_lock_file(tmp_path):
    url = f"sqlite:///{tmp_path / 'p.db'}"
    Database(url).upgrade()
    engine = create_engine(url)
    WriterLock(timeout_s=0.2, path=lock_path(tmp_path / "p.db")).install(engine)
    process, _ = _spawn_holder(url, hold_s=1.5)
    with pytest.raises(OperationalError, match="another process holds .*p.db-writer.lock"):
        with engine.begin() as connection:
            connection.execute(text("INSERT INTO users (name, role, created_at) VALUES ('x', 'overseer', '2026-01-01 00:00:00')"))
    process.join(30)
    with engine.begin() as connection:  # the lock is free again once the other process committed
        connection.execute(text("DELETE FROM users"))
    engine.dispose()


def test_a_lock_file_that_cannot_be_opened_fails_each_write_naming_it_and_blocks_no_other(tmp_path):
    engine = create_engine(f"sqlite:///{tmp_path / 'x.db'}")
    missing = tmp_path / "no such folder" / "x.db-writer.lock"
    WriterLock(timeout_s=0.2, path=missing).install(engine)
    for _ in range(2):  # the second fails the same way: the first gave the thread lock back
        with pytest.raises(OperationalError, match="cannot open the writer lock file .*no such folder"):
            with engine.begin() as connection:
                connection.execute(text("CREATE TABLE t (x INTEGER)"))
    engine.dispose()


def test_the_next_writer_never_meets_sqlites_own_lock(sqlite_db):
    """The lock is given back only once SQLite's transaction has ended: a writer it lets go must find
    SQLite's write lock free, not be left to the busy handler (whose first sleep is a millisecond). With
    the busy timeout at 0 such a write fails at once ("database is locked")."""
    _without_busy_wait(sqlite_db)
    errors: list[Exception] = []

    def writer(index: int) -> None:
        try:
            for k in range(150):
                with sqlite_db.session() as session:
                    session.add(User(name=f"w{index}-{k}", role="overseer"))
        except OperationalError as exc:
            errors.append(exc)

    threads = [threading.Thread(target=writer, args=(i,)) for i in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert not errors, errors[0]
    with sqlite_db.session() as session:
        assert session.scalar(select(func.count()).select_from(User)) == 600
