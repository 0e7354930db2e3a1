"""The routes' dependencies, declared once (as the FastAPI full-stack template's ``SessionDep`` and
``CurrentUser``): a route takes ``db: DatabaseDep, user: Researcher`` instead of repeating the ``Depends``.

The role aliases are :func:`server.auth.require_role` checks, so the OpenAPI schema's bearer security and
its 403 responses (``server.api.error_responses``) read them as before; an admin passes every role check.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends
from fastapi.security import HTTPAuthorizationCredentials

from server.auth import bearer_token, current_user, get_database, require_role
from server.db import Database
from server.schemas import UserOut

DatabaseDep = Annotated[Database, Depends(get_database)]
"""The app's database (``create_app`` sets it)."""
CurrentUser = Annotated[UserOut, Depends(current_user)]
"""The user whose bearer token came with the request; 401 without a valid one."""
Researcher = Annotated[UserOut, Depends(require_role("researcher"))]
"""The current user, who must be a researcher (or an admin); 403 otherwise."""
Overseer = Annotated[UserOut, Depends(require_role("overseer"))]
"""The current user, who must be an overseer (or an admin); 403 otherwise."""
Admin = Annotated[UserOut, Depends(require_role("admin"))]
"""The current user, who must be an admin; 403 otherwise."""
BearerCredentials = Annotated[HTTPAuthorizationCredentials, Depends(bearer_token)]
"""The request's bearer credentials, unchecked (401 without any), for routes that authorise in their own
session (``server.api.one_thread``)."""
