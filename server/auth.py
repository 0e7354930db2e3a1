"""Bearer-token authentication and role checks for the REST routes.

Roles: ``admin`` manages users; ``researcher`` creates projects, launches runs, trains Blockers and
imports or exports data; ``overseer`` labels and works the queue. An admin passes every role check.
Tokens are random, shown once, and stored only as SHA-256 digests (``server.services.users``).
"""

from __future__ import annotations

from collections.abc import Callable

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from server.db import Database
from server.schemas import ROLES, UserOut
from server.services.users import user_for_token

__all__ = [
    "authenticate", "authorise", "bearer", "bearer_token", "checks_role", "current_user", "get_database", "require_role",
    "user_for_token",
]

bearer = HTTPBearer(auto_error=False, description="A token from `mbhi user add NAME --role ROLE`.")


async def get_database(request: Request) -> Database:
    """The app's :class:`~server.db.Database` (set by ``create_app``). Async because it does no I/O:
    FastAPI then calls it on the event loop instead of a worker thread."""
    return request.app.state.database


def current_user(
    credentials: HTTPAuthorizationCredentials | None = Depends(bearer),
    database: Database = Depends(get_database),
) -> UserOut:
    """The user whose bearer token came with the request; 401 without a valid one."""
    with database.session() as session:
        return authenticate(session, credentials)


async def bearer_token(credentials: HTTPAuthorizationCredentials | None = Depends(bearer)) -> HTTPAuthorizationCredentials:
    """The request's bearer credentials, unchecked; 401 when there are none. No I/O, so it runs on the
    event loop, and a request without a token is refused before its body is validated (as with
    :func:`current_user`). For routes that read the user in their own session (:func:`authorise`)."""
    return _require_bearer(credentials)


def _require_bearer(credentials: HTTPAuthorizationCredentials | None) -> HTTPAuthorizationCredentials:
    if credentials is None or credentials.scheme.lower() != "bearer":
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "missing bearer token", {"WWW-Authenticate": "Bearer"})
    return credentials


def authenticate(session: Session, credentials: HTTPAuthorizationCredentials | None) -> UserOut:
    """The user whose bearer token ``credentials`` carries, read in ``session``; 401 without a valid one.
    (What :func:`current_user` does, for a route that reads the user in its own session.)"""
    user = user_for_token(session, _require_bearer(credentials).credentials)
    if user is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "invalid or revoked token", {"WWW-Authenticate": "Bearer"})
    return user


def authorise(session: Session, credentials: HTTPAuthorizationCredentials | None, *roles: str) -> UserOut:
    """:func:`authenticate`, then 403 unless the user's role is one of ``roles`` (or admin): what
    ``Depends(require_role(*roles))`` does, inside the route's own session."""
    return _check_role(authenticate(session, credentials), _allowed(roles))


def _allowed(roles: tuple[str, ...]) -> set[str]:
    unknown = set(roles) - set(ROLES)
    if unknown:
        raise ValueError(f"unknown roles {sorted(unknown)}")
    return {"admin", *roles}


def _check_role(user: UserOut, allowed: set[str]) -> UserOut:
    if user.role not in allowed:
        raise HTTPException(
            status.HTTP_403_FORBIDDEN, f"role {user.role!r} may not do this (needs {' or '.join(sorted(allowed))})"
        )
    return user


_role_checks: set[Callable[..., UserOut]] = set()  # the checks require_role made (server.api.error_responses)


def require_role(*roles: str) -> Callable[..., UserOut]:
    """A dependency that returns the current user if their role is one of ``roles`` (or admin), else 403.

    Example: ``user: UserOut = Depends(require_role("researcher"))``.
    """
    allowed = _allowed(roles)

    async def check(user: UserOut = Depends(current_user)) -> UserOut:  # no I/O: no worker thread
        return _check_role(user, allowed)

    _role_checks.add(check)
    return check


def checks_role(dependency: Callable) -> bool:
    """Whether ``dependency`` may refuse a valid token (403): a :func:`require_role` check, or
    :func:`bearer_token`, whose routes call :func:`authorise` with their roles."""
    return dependency is bearer_token or dependency in _role_checks
