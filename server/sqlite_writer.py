"""One writer at a time within a process, in a Python lock rather than in SQLite's busy handler.

SQLite lets one connection write at a time; another that wants to write meanwhile is told "busy", and
its busy handler sleeps and retries, in growing steps (1, 2, 5, 10 ... 100 ms), until the busy timeout.
Under a burst of writes from the threads of one server (eight overseers asking the queue and labelling)
those sleeps dominate: a request that needs a few milliseconds of work waited 100 ms and more. So
every connection of an engine takes :class:`WriterLock` before its transaction's first write and
gives it back when the transaction ends: the threads of a process queue for SQLite's write lock in
Python, each woken the moment the previous writer is done. Reads never take it (WAL readers do not
block). Other processes (the job workers) still meet SQLite's own lock, rarely.
"""

from __future__ import annotations

import re
import threading
from typing import Any

from sqlalchemy import Engine, event
from sqlalchemy.exc import OperationalError

_WRITES = re.compile(r"\s*(INSERT|UPDATE|DELETE|REPLACE|CREATE|DROP|ALTER)\b", re.IGNORECASE)
_HELD = "mbhi_sqlite_writer"


class WriterLock:
    """The lock of one engine's writers; :meth:`install` hooks it into the engine's events.

    Args:
        timeout_s: how long a writer waits for the lock before failing as SQLite would ("database is
            locked"), e.g. a thread that writes in a second transaction while its first is still open.
    """

    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = timeout_s
        self._lock = threading.Lock()

    def install(self, engine: Engine) -> None:
        """Take the lock before each transaction's first write; give it back at commit, rollback or
        when the pool resets the connection."""
        event.listen(engine, "before_cursor_execute", self._before_execute)
        event.listen(engine, "commit", self._transaction_ended)
        event.listen(engine, "rollback", self._transaction_ended)
        event.listen(engine, "reset", self._connection_reset)

    def _before_execute(self, conn, cursor, statement: str, parameters, context, executemany) -> None:
        if conn.info.get(_HELD) or not _WRITES.match(statement):
            return
        if not self._lock.acquire(timeout=self.timeout_s):
            raise OperationalError(statement, parameters, RuntimeError(
                f"database is locked: no write lock within {self.timeout_s:.0f} s (another transaction of this process holds it)"
            ))
        conn.info[_HELD] = True

    def _release(self, info: dict[str, Any]) -> None:
        if info.pop(_HELD, False):
            self._lock.release()

    def _transaction_ended(self, conn) -> None:
        self._release(conn.info)

    def _connection_reset(self, dbapi_connection, connection_record, reset_state=None) -> None:
        self._release(connection_record.info)
