"""REST routes under ``/api``: thin functions that validate, open a session and call the service layer.

``routers()`` lists every router the app mounts; each ``routes_*`` module exposes ``router``.
"""

from __future__ import annotations

from fastapi import APIRouter


def routers() -> list[APIRouter]:
    """The routers ``server.app.create_app`` includes, in the order they appear in the OpenAPI schema."""
    from server.api import (
        routes_blockers,
        routes_catastrophes,
        routes_episodes,
        routes_interceptions,
        routes_io,
        routes_jobs,
        routes_labels,
        routes_projects,
        routes_queue,
        routes_runs,
        routes_sweeps,
        routes_users,
    )

    modules = (
        routes_users, routes_projects, routes_episodes, routes_labels, routes_queue, routes_io,
        routes_jobs, routes_blockers, routes_runs, routes_sweeps, routes_interceptions, routes_catastrophes,
    )
    return [m.router for m in modules]
