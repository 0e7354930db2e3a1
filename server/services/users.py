"""Users and bearer tokens. A token is shown once, when issued; only its SHA-256 is stored."""

from __future__ import annotations

import hashlib
import math
import re
import secrets

from sqlalchemy import bindparam, select
from sqlalchemy.orm import Session

from server.errors import ConflictError, InvalidInputError, NotFoundError
from server.models import Token, User
from server.schemas import ROLES, UserCreated, UserOut

TOKEN_PREFIX = "mbhi_"
TOKEN_BYTES = 32
# what _issue gives: TOKEN_BYTES random bytes in url-safe base64 without padding (4 characters per 3 bytes)
TOKEN_PATTERN = re.compile(re.escape(TOKEN_PREFIX) + r"[A-Za-z0-9_-]{%d}" % math.ceil(4 * TOKEN_BYTES / 3))


def hash_token(token: str) -> str:
    """SHA-256 hex digest of a token (tokens carry 256 random bits, so a fast hash suffices)."""
    return hashlib.sha256(token.encode()).hexdigest()


def create_user(session: Session, name: str, role: str) -> UserCreated:
    """Create a user with a first token.

    Raises:
        InvalidInputError: unknown role.  ConflictError: the name is taken.
    """
    if role not in ROLES:
        raise InvalidInputError(("body", "role"), f"role must be one of {', '.join(ROLES)}, not {role!r}")
    if session.scalar(select(User.id).where(User.name == name)) is not None:
        raise ConflictError(f"a user named {name!r} already exists")
    user = User(name=name, role=role)
    session.add(user)
    session.flush()
    return UserCreated(user=UserOut.model_validate(user), token=_issue(session, user))


def issue_token(session: Session, user_id: int) -> str:
    """A new token for an existing user (earlier tokens stay valid)."""
    user = session.get(User, user_id)
    if user is None:
        raise NotFoundError("user", user_id)
    return _issue(session, user)


def _issue(session: Session, user: User) -> str:
    token = TOKEN_PREFIX + secrets.token_urlsafe(TOKEN_BYTES)
    session.add(Token(user_id=user.id, token_hash=hash_token(token)))
    session.flush()
    return token


# Built once with a bound parameter and read through Core: every request runs it, and the ORM's per-call
# statement building and loading are skipped (docs/decisions.md, "Figures behind the code's choices").
_BY_TOKEN = (
    select(User.id, User.name, User.role, User.created_at)
    .join(Token, Token.user_id == User.id)
    .where(Token.token_hash == bindparam("token_hash"), Token.revoked_at.is_(None))
)


def user_for_token(session: Session, token: str) -> UserOut | None:
    """The user a (non-revoked) token belongs to, or ``None``."""
    row = session.connection().execute(_BY_TOKEN, {"token_hash": hash_token(token)}).first()
    return None if row is None else UserOut.model_validate(row._mapping)


def get_user(session: Session, user_id: int) -> UserOut:
    user = session.get(User, user_id)
    if user is None:
        raise NotFoundError("user", user_id)
    return UserOut.model_validate(user)


def list_users(session: Session) -> list[UserOut]:
    return [UserOut.model_validate(u) for u in session.scalars(select(User).order_by(User.id))]


def ensure_user(session: Session, name: str, role: str) -> UserOut:
    """The user called ``name``, created without a token if missing (e.g. the ``oracle`` labeller
    whose labels come from an environment's explicit constraint)."""
    user = session.scalar(select(User).where(User.name == name))
    if user is None:
        if role not in ROLES:
            raise InvalidInputError(("role",), f"role must be one of {', '.join(ROLES)}")
        user = User(name=name, role=role)
        session.add(user)
        session.flush()
    return UserOut.model_validate(user)
