"""The ``Location`` of what a route created (201) or queued (202): the URL a client reads it back from
(RFC 9110, sections 10.2.2, 15.3.2 and 15.3.3). Clients follow it; so does a fuzzer's stateful phase
(Schemathesis learns links between operations from it)."""

from __future__ import annotations

from typing import Any, TypeVar

from fastapi import Response

from server.api.error_responses import errors

Body = TypeVar("Body")


def location_header(status_code: int) -> dict[int | str, dict[str, Any]]:
    """The ``responses=`` entry that documents the header on the route's ``status_code``."""
    header = {"description": "the URL of the created or queued resource", "schema": {"type": "string"}}
    return {status_code: {"headers": {"Location": header}}}


def queued_responses() -> dict[int | str, dict[str, Any]]:
    """The ``responses=`` of a route that queues a job (202): its ``Location`` and the 409 of a clash."""
    return {**errors(409), **location_header(202)}


def located(response: Response, path: str, body: Body) -> Body:
    """``body``, answered with ``Location: path``."""
    response.headers["Location"] = path
    return body
