"""A job's database writes, in order, kept while the database is away and written once when it is back.

A training run's sink (``server.jobs.db_sink.DbSink``) writes a row at every episode's end. Should the
database be down or restarting then (``server.db_outage``), the run does not stop: the write waits here,
behind any earlier one, and the trainer goes on. Every later write first sends the waiting ones, oldest
first, one short transaction each, and retries no sooner than a growing pause (so a run does not knock on
a closed door at every step). :meth:`Outbox.drain` waits until all are written: a job calls it before it
ends, so what its run folder holds the database holds too.

A write whose commit failed may have reached the database all the same (PostgreSQL shut down between
storing the commit and answering it). Each write may therefore carry ``written``: a check, run only when
the write is retried, that finds its row already stored; the write is then not repeated. So every
write lands once, in order.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from sqlalchemy.orm import Session

from server.db import Database
from server.db_outage import classify

log = logging.getLogger("server.jobs.outbox")

FIRST_PAUSE_S = 0.5
MAX_PAUSE_S = 5.0


@dataclass
class _Write:
    what: str
    write: Callable[[Session], None]
    written: Callable[[Session], bool] | None
    tried: bool = False


class Outbox:
    """Ordered database writes of one job (module docstring).

    Args:
        database: the job's database.
        clock: the time source (``time.monotonic``), for the pauses between retries.
    """

    def __init__(self, database: Database, *, clock: Callable[[], float] = time.monotonic) -> None:
        self.database = database
        self._clock = clock
        self._waiting: deque[_Write] = deque()
        self._next_try = 0.0
        self._pause = FIRST_PAUSE_S

    def __len__(self) -> int:
        """How many writes wait for the database."""
        return len(self._waiting)

    def put(
        self, what: str, write: Callable[[Session], None], written: Callable[[Session], bool] | None = None
    ) -> None:
        """Write ``write(session)`` after every earlier write; ``what`` names it in the log, ``written``
        finds it already stored (see the module docstring)."""
        self._waiting.append(_Write(what, write, written))
        self.flush()

    def flush(self) -> bool:
        """Send the waiting writes in order unless the last try is too recent; True when none is left.

        Raises:
            Exception: any database error that is not an outage or a full disk (a bug, not the ground).
        """
        if not self._waiting:
            return True
        if self._clock() < self._next_try:
            return False
        while self._waiting:
            item = self._waiting[0]
            try:
                with self.database.session() as session:
                    if not (item.tried and item.written is not None and item.written(session)):
                        item.write(session)
            except Exception as error:
                if classify(error) is None:
                    raise
                item.tried = True
                self._next_try = self._clock() + self._pause
                self._pause = min(2 * self._pause, MAX_PAUSE_S)
                return False
            self._waiting.popleft()
        self._pause = FIRST_PAUSE_S
        return True

    def drain(self, *, give_up: Callable[[], bool] | None = None) -> bool:
        """Wait until every write is stored; True when so, False when ``give_up()`` said to stop first."""
        said = False
        while not self.flush():
            if give_up is not None and give_up():
                return False
            if not said:
                log.warning("%d database writes wait for the database (first: %s)", len(self), self._waiting[0].what)
                said = True
            time.sleep(max(0.05, self._next_try - self._clock()))
        return True
