"""Projects: create (researcher), list and read (anyone)."""

from fastapi import APIRouter, Response, status

from server.api.deps import CurrentUser, DatabaseDep, Researcher
from server.api.error_responses import errors
from server.api.location import located, location_header
from server.api.params import ProjectId
from server.schemas import ProjectCreate, ProjectOut
from server.services import projects

router = APIRouter(prefix="/api/projects", tags=["projects"])


@router.post(
    "", status_code=status.HTTP_201_CREATED, response_model=ProjectOut, responses={**errors(409), **location_header(201)}
)
def create_project(
    body: ProjectCreate,
    response: Response,
    db: DatabaseDep,
    user: Researcher,
) -> ProjectOut:
    """Create a project for a registered environment id (422 otherwise)."""
    with db.session() as session:
        project = projects.create_project(session, user, body)
    return located(response, f"/api/projects/{project.id}", project)


@router.get("", response_model=list[ProjectOut])
def list_projects(db: DatabaseDep, _: CurrentUser) -> list[ProjectOut]:
    with db.session() as session:
        return projects.list_projects(session)


@router.get("/{project_id}", response_model=ProjectOut)
def get_project(
    project_id: ProjectId, db: DatabaseDep, _: CurrentUser
) -> ProjectOut:
    with db.session() as session:
        return projects.get_project(session, project_id)
