"""When the database cannot be used: which errors mean that, and one log line as an outage starts and ends.

An error from the database is an *outage* when it says nothing about the request and everything about
the ground under it: PostgreSQL down, shutting down, starting up or its connection gone (psycopg's
``OperationalError`` family, ``InterfaceError``), the pool out of connections, SQLite's file locked past
the busy timeout or unreadable (``database is locked``, ``unable to open database file``, ``disk I/O
error``, ``file is not a database``). A *full disk* is its own case (SQLite's ``database or disk is full``,
PostgreSQL's ``DiskFull``, ``ENOSPC``): the request was refused and nothing was written.

:func:`classify` names the case and its cause in words, password masked; the service answers the first
503 and the second 507 (``server.app``), and the view and the jobs keep what they could not write.

:class:`OutageTracker` (one per :class:`server.db.Database`, hooked into its engine) logs one warning
when the first such error of an outage arrives, and one line when a statement succeeds again, with how
long it lasted and how many errors it took (after a server went away, a statement on a connection opened
since: a server shutting down ends its sessions one by one, and one not ended yet proves nothing). Every
process that shares the database (the API, the job runner, a job's worker, the viser view) thus says so
once, not a traceback per request.
"""

from __future__ import annotations

import logging
import re
import threading
import time
from dataclasses import dataclass
from typing import Any

from sqlalchemy import Engine, event
from sqlalchemy.exc import DBAPIError, OperationalError, TimeoutError as PoolTimeoutError

from core.learning.run_folder import out_of_space
from server.sqlite_writer import WRITE_STATEMENT

log = logging.getLogger("server.db")

_CONNECTED_AT = "mbhi_connected_at"  # when a pooled connection was opened (time.monotonic())
RETRY_AFTER_S = 5  # the Retry-After of a 503: PostgreSQL restarts in about this long
UNAVAILABLE = "unavailable"
DISK_FULL = "disk_full"

_SQLITE_UNAVAILABLE = re.compile(
    r"database is locked|database table is locked|unable to open database file|disk I/O error|"
    r"file is not a database|database disk image is malformed|readonly database",
    re.IGNORECASE,
)
_FULL = re.compile(r"database or disk is full|no space left on device|disk quota exceeded|could not extend file",
                   re.IGNORECASE)
_PASSWORD_FIELD = re.compile(r"(password\s*=\s*)\S+", re.IGNORECASE)


@dataclass(frozen=True)
class Fault:
    """What kind of fault a database error is (:data:`UNAVAILABLE` or :data:`DISK_FULL`) and its cause."""

    kind: str
    cause: str
    server_gone: bool = False  # the server or the connection to it failed: only a new connection proves it back


def _psycopg_classes() -> tuple[tuple[type, ...], tuple[type, ...]]:
    try:
        import psycopg
        from psycopg import errors
    except ImportError:
        return (), ()
    return (psycopg.OperationalError, psycopg.InterfaceError), (errors.DiskFull,)


_PG_UNAVAILABLE, _PG_FULL = _psycopg_classes()


def _first_line(error: BaseException) -> str:
    text = str(error).strip()
    return (text.splitlines()[0].strip() if text else "") or type(error).__name__


def classify(error: BaseException, password: str | None = None) -> Fault | None:
    """The fault ``error`` is (an outage or a full disk, with its cause), or ``None`` for any other error.

    Args:
        error: what a database call raised (SQLAlchemy's wrapper or the driver's own error).
        password: the database's password, masked out of the cause should the driver quote it.
    """
    orig = error.orig if isinstance(error, DBAPIError) and error.orig is not None else error
    kind, server_gone = None, False
    if out_of_space(error) or isinstance(orig, _PG_FULL) or _FULL.search(str(orig)):
        kind = DISK_FULL
    elif isinstance(error, PoolTimeoutError):
        kind = UNAVAILABLE
    elif isinstance(orig, _PG_UNAVAILABLE) or (isinstance(error, DBAPIError) and error.connection_invalidated):
        kind, server_gone = UNAVAILABLE, True
    elif isinstance(error, (OperationalError, DBAPIError)) and _SQLITE_UNAVAILABLE.search(str(orig)):
        kind = UNAVAILABLE
    if kind is None:
        return None
    return Fault(kind, mask(_first_line(orig), password), server_gone)


def mask(text: str, password: str | None) -> str:
    """``text`` with ``password`` (and any ``password=...`` field) replaced by ``***``."""
    if password:
        text = text.replace(password, "***")
    return _PASSWORD_FIELD.sub(r"\1***", text)


def describe(fault: Fault, shown_url: str) -> str:
    """The message of a 503 or 507: what happened, where, and what to do."""
    if fault.kind == DISK_FULL:
        return (f"the disk of the database at {shown_url} is full ({fault.cause}): nothing was written; "
                "free space and send the request again")
    return (f"the database at {shown_url} is unavailable ({fault.cause}): nothing was written; "
            f"try again in {RETRY_AFTER_S} s")


class OutageTracker:
    """Logs an outage of one database once as it starts and once as it ends (module docstring).

    Args:
        shown_url: the database's URL with its password masked, for the log lines.
        password: its password, masked out of the causes.
    """

    def __init__(self, shown_url: str, password: str | None = None) -> None:
        self.shown_url = shown_url
        self.password = password
        self.down = False
        self.started_at: float | None = None
        self.recovered_at: float | None = None  # time.monotonic() when the last outage ended
        self.errors = 0
        self.cause: str | None = None
        self._writes_failed = False  # only writes failed so far: reads succeeding do not end the outage
        self._server_gone = False  # the server went away: only a connection opened since ends the outage
        self._lock = threading.Lock()

    def install(self, engine: Engine) -> None:
        """Hook into ``engine``: its errors may start an outage, its next successful statement ends it."""
        event.listen(engine, "handle_error", self._on_error)
        event.listen(engine, "after_cursor_execute", self._on_success)
        event.listen(engine, "connect", self._on_connect)

    @staticmethod
    def _on_connect(dbapi_connection: Any, connection_record: Any) -> None:
        connection_record.info[_CONNECTED_AT] = time.monotonic()

    def _on_error(self, context: Any) -> None:
        if context.is_pre_ping:  # the pool tries a fresh connection itself
            return
        error = context.sqlalchemy_exception or context.original_exception
        fault = classify(error, self.password)
        if fault is not None:
            self.failed(fault, writing=bool(context.statement and WRITE_STATEMENT.match(context.statement)))

    def _on_success(self, conn: Any, cursor: Any, statement: str, *_args: Any) -> None:
        if not self.down or (self._writes_failed and not WRITE_STATEMENT.match(statement)):
            return
        # a server shutting down ends its sessions one by one: one not ended yet proves nothing
        if self._server_gone and conn.info.get(_CONNECTED_AT, 0.0) <= (self.started_at or 0.0):
            return
        self.succeeded()

    def failed(self, fault: Fault, *, writing: bool = False) -> None:
        """A call failed with ``fault``: the first of an outage is logged. ``writing``: it was a write (a
        locked SQLite file still serves reads: only a write that succeeds ends that outage)."""
        with self._lock:
            self.errors += 1
            if self.down:
                self._writes_failed = self._writes_failed and writing
                self._server_gone = self._server_gone or fault.server_gone
                return
            self.down, self.started_at, self.errors, self.cause = True, time.monotonic(), 1, fault.cause
            self._writes_failed, self._server_gone = writing, fault.server_gone
        if fault.kind == DISK_FULL:
            log.warning("the disk of the database at %s is full (%s); refusing writes (507) until there is space",
                        self.shown_url, fault.cause)
        else:
            log.warning("the database at %s is unavailable (%s); answering 503 and keeping what cannot be written "
                        "until it is back", self.shown_url, fault.cause)

    def succeeded(self) -> None:
        """A statement succeeded: an outage in progress is over (logged once)."""
        with self._lock:
            if not self.down:
                return
            self.down = False
            self.recovered_at = time.monotonic()
            lasted = self.recovered_at - (self.started_at or self.recovered_at)
            errors = self.errors
        log.warning("the database at %s is back after %.1f s (%d failed calls meanwhile)", self.shown_url, lasted, errors)

    def since_recovery(self) -> float | None:
        """Seconds since the last outage ended (``None``: none yet, or one still going on)."""
        if self.down or self.recovered_at is None:
            return None
        return time.monotonic() - self.recovered_at


def is_outage(error: BaseException) -> bool:
    """Whether ``error`` is a database outage or full disk (the tracker has logged it already)."""
    return classify(error) is not None


def wait_for_database(call, *, what: str, first_pause_s: float = 0.5, max_pause_s: float = 5.0,
                      give_up: Any = None):
    """``call()`` again and again, with growing pauses, while it fails with an outage; returns its result.

    Args:
        call: a function of no arguments that uses the database.
        what: what it does, for the one log line said when it has to wait.
        give_up: a function of no arguments; when it returns true the last outage error is raised.
    """
    pause = first_pause_s
    said = False
    while True:
        try:
            return call()
        except Exception as error:
            if classify(error) is None or (give_up is not None and give_up()):
                raise
            if not said:
                log.warning("waiting for the database to %s", what)
                said = True
            time.sleep(pause)
            pause = min(2 * pause, max_pause_s)
