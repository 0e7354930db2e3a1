"""The labelling loop's routes in one worker thread each: the token lookup, the service call and the JSON.

A plain ``def`` route with ``Depends(require_role(...))`` costs FastAPI three trips between the event
loop and its thread pool (the token lookup, the route, the response model's validation) and two
database sessions (on PostgreSQL each a pool check-out, a ``BEGIN`` and a ``COMMIT``). Under the GIL
every trip waits for the loop or a worker to be scheduled, which with eight overseers was a large
share of a queue request (docs/performance.md, issue 19). The routes overseers call in a tight loop
(take queue items, label them) therefore run as an ``async`` route that hands :class:`OneThread` the
whole request: one thread, one session (the token is read in the route's own transaction, before its
first write), and the JSON the response model would have produced. The route keeps its
``response_model`` for the OpenAPI schema; the transaction commits before the response exists, so a
2xx still means the write is on disk. A request without a token is refused (401) before its body is
validated (``server.auth.bearer_token``); one with a wrong token and a malformed body gets the 422.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from fastapi import Response
from fastapi.security import HTTPAuthorizationCredentials
from pydantic import TypeAdapter
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from server.auth import authorise
from server.db import Database
from server.schemas import UserOut


class OneThread:
    """Runs a route's work for a user of one of ``roles`` (or admin) and encodes its result as
    ``response_type``, all in one worker thread.

    Args:
        response_type: the route's response model (e.g. ``list[QueueItem]``), used to encode the result.
        roles: the roles allowed, as for :func:`server.auth.require_role`.
    """

    def __init__(self, response_type: Any, *roles: str) -> None:
        self._json = TypeAdapter(response_type).dump_json
        self._roles = roles

    async def __call__(
        self,
        database: Database,
        credentials: HTTPAuthorizationCredentials | None,
        work: Callable[[Session, UserOut], Any],
    ) -> Response:
        """``work(session, user)`` in a session of ``database`` (committed when it returns), the user
        read from ``credentials`` in that session (401/403 as the dependencies would); its result as
        a JSON response."""

        def run() -> bytes:
            with database.session() as session:
                user = authorise(session, credentials, *self._roles)
                result = work(session, user)
            return self._json(result)

        return Response(await run_in_threadpool(run), media_type="application/json")
