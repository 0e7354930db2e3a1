"""The FastAPI application: every route under ``/api``, described by ``/openapi.json``.

``create_app(database, data_dir)`` upgrades the schema (Alembic, to head), mounts the routers of
``server.api.routers()`` and maps the service layer's errors to HTTP: unknown ids 404, clashes 409, bad
input 422 naming the field; a database that cannot be used answers 503 with a ``Retry-After`` (down,
restarting, locked past the busy timeout, unreadable) and a full disk 507, each naming the cause
(``server.db_outage``); any other failure is a JSON 500. ``/api/health`` answers 503 while the database is
down. ``/`` is a small page linking to the viser oversight view.
"""

from __future__ import annotations

import html
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.responses import HTMLResponse, JSONResponse
from sqlalchemy.exc import DBAPIError, IntegrityError, TimeoutError as PoolTimeoutError
from starlette.exceptions import HTTPException

from server.api import routers
from server.api.error_responses import allowed_methods, document_errors
from server.db import Database, DatabaseRefusedError
from server.db_outage import DISK_FULL, RETRY_AFTER_S, classify, describe
from server.errors import InvalidInputError, ServiceError
from server.schemas import Health

VIEW_PORT = 8080


def _version() -> str:
    try:
        return version("mbhi")
    except PackageNotFoundError:
        return "0+unknown"


def create_app(database: Database, data_dir: Path | str, *, view_port: int = VIEW_PORT, upgrade: bool = True) -> FastAPI:
    """The MBHI REST service on ``database``, keeping files (Blockers, checkpoints) under ``data_dir``.

    Args:
        database: the service's database; upgraded to the newest schema first unless ``upgrade=False``.
        data_dir: folder for the service's files (created if missing).
        view_port: the port of the viser view that ``/`` links to.
    """
    if upgrade:
        database.upgrade()
    data_dir = Path(data_dir)
    data_dir.mkdir(parents=True, exist_ok=True)
    app = FastAPI(
        title="MBHI oversight service",
        version=_version(),
        description="Safe model-based RL with human intervention: projects, episodes, labels, the labelling "
        "queue, Blockers, training runs and their interceptions. Every route but /api/health needs a bearer token.",
    )
    app.state.database = database
    app.state.data_dir = data_dir
    app.state.view_port = view_port

    @app.exception_handler(InvalidInputError)
    async def invalid_input(request: Request, exc: InvalidInputError) -> JSONResponse:
        return JSONResponse(status_code=422, content={"detail": exc.detail()})

    @app.exception_handler(ServiceError)
    async def service_error(request: Request, exc: ServiceError) -> JSONResponse:
        return JSONResponse(status_code=exc.status_code, content={"detail": str(exc)})

    @app.exception_handler(IntegrityError)
    async def integrity_error(request: Request, exc: IntegrityError) -> JSONResponse:
        return JSONResponse(status_code=409, content={"detail": f"conflicts with stored data: {exc.orig}"})

    def database_fault(exc: Exception) -> JSONResponse | None:
        fault = classify(exc, database.outage.password)
        if fault is None:
            return None
        if fault.kind == DISK_FULL:
            return JSONResponse(status_code=507, content={"detail": describe(fault, database.shown_url)})
        return JSONResponse(
            status_code=503, content={"detail": describe(fault, database.shown_url)},
            headers={"Retry-After": str(RETRY_AFTER_S)},
        )

    @app.exception_handler(DBAPIError)
    @app.exception_handler(PoolTimeoutError)
    async def database_error(request: Request, exc: Exception) -> JSONResponse:
        answer = database_fault(exc)
        if answer is None:  # a bug, not the ground: the JSON 500 below, with its traceback in the log
            raise exc
        return answer

    @app.exception_handler(DatabaseRefusedError)
    async def database_refused(request: Request, exc: DatabaseRefusedError) -> JSONResponse:
        return JSONResponse(status_code=503, content={"detail": str(exc)}, headers={"Retry-After": str(RETRY_AFTER_S)})

    @app.exception_handler(Exception)  # Starlette still logs the traceback (and a test client raises it)
    async def unexpected_error(request: Request, exc: Exception) -> JSONResponse:
        return JSONResponse(status_code=500, content={"detail": f"internal error: {type(exc).__name__}"})

    @app.get("/api/health", response_model=Health, tags=["health"])
    def health():
        """Liveness and schema revision; needs no token. 503 while the database cannot be used."""
        try:
            revision = database.current_revision()
        except DatabaseRefusedError as exc:
            return JSONResponse(status_code=503, content={"detail": str(exc), "status": "database unavailable"},
                                headers={"Retry-After": str(RETRY_AFTER_S)})
        return Health(status="ok", version=app.version, schema_revision=revision)

    @app.get("/", response_class=HTMLResponse, include_in_schema=False)
    def index(request: Request) -> str:
        host = html.escape(request.url.hostname or "localhost")
        view = f"{request.url.scheme}://{host}:{view_port}/"
        return (
            "<!doctype html><html><head><meta charset='utf-8'><title>MBHI</title></head><body>"
            "<h1>MBHI oversight service</h1>"
            f"<p><a href='{view}'>Open the 3D oversight view</a> (viser, port {view_port}): label episodes, "
            "watch training, replay interceptions.</p>"
            "<p><a href='/docs'>REST API</a> (<a href='/openapi.json'>/openapi.json</a>), "
            "<a href='/api/health'>health</a>.</p></body></html>"
        )

    api = routers()
    for router in api:
        app.include_router(router)
    # the routers' own routes: FastAPI keeps an included router as one entry of app.routes, not its routes
    api_routes = [route for router in api for route in router.routes]
    document_errors(app, api_routes)

    @app.exception_handler(HTTPException)
    async def http_error(request: Request, exc: HTTPException):
        if exc.status_code == 405:  # every method of the path, not only the first route's
            exc.headers = {**(exc.headers or {}), "Allow": allowed_methods(request.url.path, [*app.routes, *api_routes])}
        return await http_exception_handler(request, exc)

    return app
