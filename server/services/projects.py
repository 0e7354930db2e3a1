"""Projects: an environment (validated against gymnasium's registry), a config and a label policy."""

from __future__ import annotations

from typing import Any

from pydantic import ValidationError
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from server.envspec import env_dims
from server.errors import ConflictError, InvalidInputError, NotFoundError
from server.models import Episode, Project, Transition
from server.schemas import ProjectCreate, ProjectOut, UserOut


def check_overrides(env_id: str, preset: str, overrides: dict[str, Any]) -> None:
    """Check ``overrides`` against the training hyper-parameters (``core.config.HyperParams``) of the
    preset for an MBHI env, for every algorithm a run of the project may use (the cpu preset's MBHI check
    is not the others'). Other registered envs have no presets: their projects label and export only.

    Raises:
        InvalidInputError: at ``("body", "overrides", key)`` for an unknown key or a bad value.
    """
    from core.config import ALGOS, HyperParams, preset_values

    try:
        values = [preset_values(preset, env_id, algo) for algo in ALGOS]
    except ValueError:
        return
    unknown = sorted(set(overrides) - set(HyperParams.model_fields))
    if unknown:
        raise InvalidInputError(
            ("body", "overrides", unknown[0]), f"unknown hyper-parameter; valid: {', '.join(sorted(HyperParams.model_fields))}"
        )
    for algo_values in values:
        try:
            HyperParams(**{**algo_values, **overrides})
        except ValidationError as exc:
            err = exc.errors()[0]
            raise InvalidInputError(("body", "overrides", *err["loc"]), err["msg"]) from None


def create_project(session: Session, user: UserOut | None, body: ProjectCreate) -> ProjectOut:
    """Create a project; its env id must be a registered env with flat Box spaces, and its overrides
    valid hyper-parameters of its preset (:func:`check_overrides`).

    Raises:
        InvalidInputError: unknown or unsupported env id, bad overrides.  ConflictError: the name is taken.
    """
    obs_dim, act_dim = env_dims(body.env_id)
    check_overrides(body.env_id, body.preset, body.overrides)
    if session.scalar(select(Project.id).where(Project.name == body.name)) is not None:
        raise ConflictError(f"a project named {body.name!r} already exists")
    project = Project(
        name=body.name,
        env_id=body.env_id,
        obs_dim=obs_dim,
        act_dim=act_dim,
        preset=body.preset,
        overrides=body.overrides,
        label_policy=body.label_policy.model_dump(),
        created_by=None if user is None else user.id,
    )
    session.add(project)
    session.flush()
    return ProjectOut.model_validate(project)


def project_row(session: Session, project_id: int) -> Project:
    """The ORM row of a project. Raises NotFoundError."""
    project = session.get(Project, project_id)
    if project is None:
        raise NotFoundError("project", project_id)
    return project


def _with_counts(session: Session, projects: list[Project]) -> list[ProjectOut]:
    ids = [p.id for p in projects]
    if not ids:
        return []
    episodes = dict(
        session.execute(
            select(Episode.project_id, func.count()).where(Episode.project_id.in_(ids)).group_by(Episode.project_id)
        ).all()
    )
    transitions = dict(
        session.execute(
            select(Transition.project_id, func.count())
            .where(Transition.project_id.in_(ids))
            .group_by(Transition.project_id)
        ).all()
    )
    return [
        ProjectOut.model_validate(p).model_copy(
            update={"n_episodes": episodes.get(p.id, 0), "n_transitions": transitions.get(p.id, 0)}
        )
        for p in projects
    ]


def list_projects(session: Session) -> list[ProjectOut]:
    return _with_counts(session, list(session.scalars(select(Project).order_by(Project.id))))


def get_project(session: Session, project_id: int) -> ProjectOut:
    """Raises NotFoundError."""
    return _with_counts(session, [project_row(session, project_id)])[0]
