"""One writer at a time, queued in the service's own locks rather than in SQLite's busy handler.

SQLite lets one connection write at a time; another that wants to write meanwhile is told "busy", and
its busy handler sleeps and retries, in growing steps (1, 2, 5, 10 ... 100 ms), until the busy timeout.
Under a burst of writes (eight overseers asking the queue and labelling) those sleeps dominate: a request
that needs a few milliseconds of work waited 100 ms and more. So every connection of an engine takes
:class:`WriterLock` before its transaction's first write and gives it back when the transaction ends.
The lock has two levels: a ``threading.Lock`` that queues the threads of a process, each woken the moment
the previous writer is done, and an ``flock`` on a file beside the database (``<db>-writer.lock``) that
does the same across processes: the API workers of ``mbhi serve --workers N``, several servers on one
file, the training jobs. A process that dies, even by ``SIGKILL``, drops its ``flock`` with its files.
Reads never take it (WAL readers do not block).

The Python ``sqlite3`` module begins a transaction only at its first data-changing statement, so
everything a transaction reads after that statement is read under the lock.

SQLAlchemy announces a commit or rollback (its ``commit``, ``rollback`` and pool ``reset`` events) before
it calls the driver. Giving the lock back there let the next writer reach SQLite while the first still
held SQLite's own write lock, and meet the busy handler's sleeps after all (found with the busy timeout
at 0, where such a write fails at once: ``tests/server/test_sqlite_writer.py``). So the lock's events
end SQLite's transaction themselves, then give the lock back; the driver call SQLAlchemy makes after
them finds no transaction open, and does nothing.
"""

from __future__ import annotations

import fcntl
import functools
import os
import re
import sqlite3
import threading
import time
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, event
from sqlalchemy.exc import DBAPIError, OperationalError

WRITE_STATEMENT = re.compile(r"\s*(INSERT|UPDATE|DELETE|REPLACE|CREATE|DROP|ALTER)\b", re.IGNORECASE)
_HELD = "mbhi_sqlite_writer"
_POLL_S = (0.0002, 0.002)  # the file lock is polled from the first to the second, doubling


def _locked(statement: str, parameters, reason: str) -> OperationalError:
    """The error SQLite would raise ("database is locked"), with why."""
    return OperationalError(statement, parameters, RuntimeError(f"database is locked: {reason}"))


def lock_path(database: Path | str) -> Path:
    """The file whose ``flock`` the writers of the SQLite file ``database`` queue for."""
    return Path(f"{database}-writer.lock")


class WriterLock:
    """The lock of one engine's writers; :meth:`install` hooks it into the engine's events.

    Args:
        timeout_s: how long a writer waits for the lock before failing as SQLite would ("database is
            locked"), e.g. a thread that writes in a second transaction while its first is still open.
        path: the lock file shared with other processes (:func:`lock_path`); ``None`` (an in-memory
            database) locks within this process only.
    """

    def __init__(self, timeout_s: float, path: Path | None = None) -> None:
        self.timeout_s = timeout_s
        self.path = path
        self._lock = threading.Lock()
        self._fd: int | None = None
        self._fd_pid: int | None = None  # a forked child opens its own: an inherited flock is shared

    def install(self, engine: Engine) -> None:
        """Take the lock before each transaction's first write; give it back at commit, rollback or
        when the pool resets the connection."""
        event.listen(engine, "before_cursor_execute", self._before_execute)
        event.listen(engine, "commit", functools.partial(self._transaction_ended, end="commit"))
        event.listen(engine, "rollback", functools.partial(self._transaction_ended, end="rollback"))
        event.listen(engine, "reset", self._connection_reset)

    def close(self) -> None:
        """Close the lock file (a lock still held is dropped with it)."""
        if self._fd is not None and self._fd_pid == os.getpid():
            os.close(self._fd)
        self._fd = self._fd_pid = None

    def _before_execute(self, conn, cursor, statement: str, parameters, context, executemany) -> None:
        if conn.info.get(_HELD) or not WRITE_STATEMENT.match(statement):
            return
        deadline = time.monotonic() + self.timeout_s
        if not self._lock.acquire(timeout=self.timeout_s):
            raise _locked(statement, parameters, f"no write lock within {self.timeout_s:.0f} s (another transaction of this process holds it)")
        if self.path is not None:
            try:
                self._lock_file(deadline, statement, parameters)
            except BaseException:  # the write fails; the process's next writers are not kept waiting
                self._lock.release()
                raise
        conn.info[_HELD] = True

    def _lock_file(self, deadline: float, statement: str, parameters) -> None:
        """Take the file's ``flock``, polling until ``deadline``; an ``OperationalError`` if the file cannot
        be opened or the lock was not had by then."""
        if self._fd_pid != os.getpid():
            try:
                self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as error:
                raise _locked(statement, parameters, f"cannot open the writer lock file {self.path}: {error}") from None
            self._fd_pid = os.getpid()
        pause = _POLL_S[0]
        while True:
            try:
                fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                return
            except BlockingIOError:
                if time.monotonic() > deadline:
                    raise _locked(statement, parameters, f"no write lock within {self.timeout_s:.0f} s (another process holds {self.path})") from None
                time.sleep(pause)
                pause = min(2 * pause, _POLL_S[1])

    def _release(self, info: dict[str, Any]) -> None:
        if info.pop(_HELD, False):
            if self.path is not None:
                fcntl.flock(self._fd, fcntl.LOCK_UN)
            self._lock.release()

    def _end_then_release(self, dbapi_connection, info: dict[str, Any], end: str) -> None:
        """``end`` ("commit" or "rollback") the driver's transaction, then give the lock back (see the
        module docstring); a failed commit is raised as SQLAlchemy raises the driver's errors."""
        if not info.get(_HELD):
            return
        try:
            getattr(dbapi_connection, end)()
        except sqlite3.Error as error:
            raise DBAPIError.instance(end.upper(), None, error, sqlite3.Error) from error
        finally:
            self._release(info)

    def _transaction_ended(self, conn, end: str) -> None:
        if conn.invalidated:  # its driver connection is gone, and SQLite's transaction with it
            self._release(conn.info)
        else:
            self._end_then_release(conn.connection.dbapi_connection, conn.info, end)

    def _connection_reset(self, dbapi_connection, connection_record, reset_state=None) -> None:
        """A connection back in the pool with its write transaction still open: rolled back (what the
        pool's reset on return does next), then the lock given back; one only being closed, released."""
        if reset_state is not None and reset_state.terminate_only:
            self._release(connection_record.info)
        else:
            self._end_then_release(dbapi_connection, connection_record.info, "rollback")
