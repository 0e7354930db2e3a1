"""The error answers of every route, in the OpenAPI schema: what a generated client or a fuzzer reads.

FastAPI documents a route's success and its 422 only. The service also answers, always as
``{"detail": "..."}`` (:class:`ErrorOut`):

- 400 where the route takes a JSON body and the body cannot be parsed (not UTF-8, say);
- 401 where the route needs a bearer token (its operation names the bearer scheme) and none, a wrong
  or a revoked one came;
- 403 where the route is for some roles only (``server.auth.checks_role``);
- 404 where the path names a stored row by id;
- 409 where the request may clash with what is stored, and 501 where it needs an extra that is not
  installed: declared on the route itself (``responses=errors(409)``), since only the route knows it;
- 503 on every route while the database cannot be used (with ``Retry-After``), and 507 on every route
  that writes when its disk is full (``server.db_outage``).

:func:`document_errors` adds the first four and the last two to the app's schema, derived from each operation and its
route, so that a new route is documented as it is written; :func:`allowed_methods` gives a 405's
``Allow`` header every method of its path (Starlette's names only those of the first route that
matched the path, e.g. ``POST`` where ``GET`` is served too).
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from typing import Any

from fastapi import FastAPI
from fastapi.dependencies.models import Dependant
from fastapi.routing import APIRoute
from pydantic import BaseModel

from server.auth import checks_role

WHY = {
    400: "the body could not be parsed (not JSON, or not UTF-8)",
    401: "missing, invalid or revoked bearer token",
    403: "the token's role may not do this",
    404: "an id of the request names nothing stored",
    409: "the request clashes with what is stored (the detail says how)",
    501: "the Minari export needs the optional extra: pip install -e \".[minari]\"",
    503: "the database is unavailable: down, restarting or locked (the detail names the cause; see Retry-After)",
    507: "the disk of the database is full: nothing was written",
}
WRITE_METHODS = ("post", "put", "patch", "delete")


class ErrorOut(BaseModel):
    """The body of every error answer but 422's: what went wrong, in words."""

    detail: str


def errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    """``responses=`` entries for ``codes`` (of :data:`WHY`), each an :class:`ErrorOut`."""
    return {code: {"model": ErrorOut, "description": WHY[code]} for code in codes}


def _calls(dependant: Dependant) -> Iterable[Any]:
    for dependency in dependant.dependencies:
        yield dependency.call
        yield from _calls(dependency)


def _operation_errors(operation: dict[str, Any], route: APIRoute | None, method: str) -> list[int]:
    codes = [503, 507] if method in WRITE_METHODS else [503]
    content = operation.get("requestBody", {}).get("content", {})
    if "application/json" in content:
        codes.append(400)
    if operation.get("security"):
        codes.append(401)
        if route is not None and any(checks_role(call) for call in _calls(route.dependant)):
            codes.append(403)
    if any(parameter.get("in") == "path" for parameter in operation.get("parameters", [])):
        codes.append(404)
    return codes


def document_errors(app: FastAPI, routes: Iterable[APIRoute]) -> None:
    """Make ``app``'s OpenAPI schema list the 400, 401, 403, 404, 503 and 507 answers of its operations
    (module docstring); ``routes``: the app's API routes, whose dependencies say which check roles."""
    by_operation = {(route.path, method.lower()): route for route in routes for method in route.methods}
    generate = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = generate()
            schema.setdefault("components", {}).setdefault("schemas", {})["ErrorOut"] = ErrorOut.model_json_schema()
            reference = {"$ref": "#/components/schemas/ErrorOut"}
            for path, operations in schema["paths"].items():
                for method, operation in operations.items():
                    responses = operation.setdefault("responses", {})
                    for code in _operation_errors(operation, by_operation.get((path, method)), method):
                        responses.setdefault(
                            str(code), {"description": WHY[code], "content": {"application/json": {"schema": reference}}}
                        )
        return app.openapi_schema

    app.openapi = openapi


def allowed_methods(path: str, routes: Iterable[Any]) -> str:
    """The ``Allow`` header for ``path``: the methods of every one of ``routes`` whose path matches it."""
    methods: set[str] = set()
    for route in routes:
        pattern: re.Pattern | None = getattr(route, "path_regex", None)
        if pattern is not None and pattern.match(path):
            methods |= set(getattr(route, "methods", None) or ())
    return ", ".join(sorted(methods))
