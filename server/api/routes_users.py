"""Users and tokens (admin), and who am I (anyone with a token)."""

from fastapi import APIRouter, status

from server.api.deps import Admin, CurrentUser, DatabaseDep
from server.api.error_responses import errors
from server.api.params import UserId
from server.schemas import UserCreate, UserCreated, UserOut
from server.services import users

router = APIRouter(prefix="/api/users", tags=["users"])


@router.post("", status_code=status.HTTP_201_CREATED, response_model=UserCreated, responses=errors(409))
def create_user(
    body: UserCreate, db: DatabaseDep, _: Admin
) -> UserCreated:
    """Create a user; the response carries its token, which is never shown again."""
    with db.session() as session:
        return users.create_user(session, body.name, body.role)


@router.get("", response_model=list[UserOut])
def list_users(db: DatabaseDep, _: Admin) -> list[UserOut]:
    with db.session() as session:
        return users.list_users(session)


@router.get("/me", response_model=UserOut)
def me(user: CurrentUser) -> UserOut:
    return user


@router.post("/{user_id}/tokens", status_code=status.HTTP_201_CREATED)
def issue_token(
    user_id: UserId, db: DatabaseDep, _: Admin
) -> dict[str, str]:
    """A further token for a user (admin only); shown once."""
    with db.session() as session:
        return {"token": users.issue_token(session, user_id)}
