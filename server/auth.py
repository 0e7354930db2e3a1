"""Bearer-token authentication and role checks for the REST routes.

Roles: ``admin`` manages users; ``researcher`` creates projects, launches runs, trains Blockers and
imports or exports data; ``overseer`` labels and works the queue. An admin passes every role check.
Tokens are random, shown once, and stored only as SHA-256 digests (``server.services.users``).
"""

from __future__ import annotations

from collections.abc import Callable

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from server.db import Database
from server.schemas import ROLES, UserOut
from server.services.users import user_for_token

__all__ = ["current_user", "get_database", "require_role", "user_for_token"]

_bearer = HTTPBearer(auto_error=False, description="A token from `mbhi user add NAME --role ROLE`.")


async def get_database(request: Request) -> Database:
    """The app's :class:`~server.db.Database` (set by ``create_app``). Async because it does no I/O:
    FastAPI then calls it on the event loop instead of a worker thread."""
    return request.app.state.database


def current_user(
    credentials: HTTPAuthorizationCredentials | None = Depends(_bearer),
    database: Database = Depends(get_database),
) -> UserOut:
    """The user whose bearer token came with the request; 401 without a valid one."""
    if credentials is None or credentials.scheme.lower() != "bearer":
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "missing bearer token", {"WWW-Authenticate": "Bearer"})
    with database.session() as session:
        user = user_for_token(session, credentials.credentials)
    if user is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "invalid or revoked token", {"WWW-Authenticate": "Bearer"})
    return user


def require_role(*roles: str) -> Callable[..., UserOut]:
    """A dependency that returns the current user if their role is one of ``roles`` (or admin), else 403.

    Example: ``user: UserOut = Depends(require_role("researcher"))``.
    """
    unknown = set(roles) - set(ROLES)
    if unknown:
        raise ValueError(f"unknown roles {sorted(unknown)}")
    allowed = {"admin", *roles}

    async def check(user: UserOut = Depends(current_user)) -> UserOut:  # no I/O: no worker thread
        if user.role not in allowed:
            raise HTTPException(
                status.HTTP_403_FORBIDDEN, f"role {user.role!r} may not do this (needs {' or '.join(sorted(allowed))})"
            )
        return user

    return check
