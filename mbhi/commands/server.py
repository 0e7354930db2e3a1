"""Commands of the service's storage: ``mbhi db upgrade`` and ``mbhi user add NAME --role ROLE``.

Every command takes ``--db URL`` (any SQLAlchemy URL; default ``$MBHI_DATABASE_URL``, else an SQLite file
``mbhi.db`` in ``--data-dir``). ``register`` adds the ``db`` and ``user`` groups; further server commands
(``mbhi serve``) register beside them and can reuse :func:`open_database` and the option types.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated

import typer

from server.db import DEFAULT_DATA_DIR, Database, DatabaseRefusedError, default_url
from server.jobs.lifecycle import LEASE_S

DbOption = Annotated[
    str | None,
    typer.Option("--db", envvar="MBHI_DATABASE_URL", help="SQLAlchemy URL of the database (default: SQLite in --data-dir)."),
]
DataDirOption = Annotated[
    Path, typer.Option("--data-dir", envvar="MBHI_DATA_DIR", help="Folder for the database file, Blockers and checkpoints.")
]


def open_database(db: str | None, data_dir: Path) -> Database:
    """The database named by ``--db``, or the default SQLite file in ``data_dir``."""
    return Database(db or default_url(data_dir))


@contextmanager
def refusing_bad_databases() -> Iterator[None]:
    """Turn a refused database (malformed or unreachable URL, a schema newer than the code) into an
    ``error: ...`` line naming it and exit status 2; nothing has been written then."""
    try:
        yield
    except DatabaseRefusedError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None


def db_upgrade(db: DbOption = None, data_dir: DataDirOption = Path(DEFAULT_DATA_DIR)) -> None:
    """Upgrade the database schema to the newest migration (the server also does this at start)."""
    with refusing_bad_databases():
        database = open_database(db, data_dir)
        database.upgrade()
        typer.echo(f"database at revision {database.current_revision()}")
        database.dispose()


def user_add(
    name: Annotated[str, typer.Argument(help="user name")],
    role: Annotated[str, typer.Option("--role", help="admin, researcher or overseer")],
    db: DbOption = None,
    data_dir: DataDirOption = Path(DEFAULT_DATA_DIR),
) -> None:
    """Create a user and print its bearer token (shown only this once)."""
    from pydantic import ValidationError

    from server.errors import ServiceError
    from server.schemas import UserCreate
    from server.services import users

    try:
        body = UserCreate(name=name, role=role)
    except ValidationError as exc:
        err = exc.errors()[0]
        raise typer.BadParameter(err["msg"], param_hint=f"'{err['loc'][0]}'") from None
    with refusing_bad_databases():
        database = open_database(db, data_dir)
        database.upgrade()
    try:
        with database.session() as session:
            created = users.create_user(session, body.name, body.role)
    except ServiceError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from None
    finally:
        database.dispose()
    typer.echo(created.token)


def serve(
    db: DbOption = None,
    data_dir: DataDirOption = Path(DEFAULT_DATA_DIR),
    host: Annotated[str, typer.Option("--host", help="Interface to listen on (0.0.0.0: every one).")] = "127.0.0.1",
    port: Annotated[int, typer.Option("--port", min=0, max=65535, help="Port of the REST API.")] = 8000,
    view_port: Annotated[int, typer.Option("--view-port", min=0, max=65535, help="Port of the viser 3D view.")] = 8080,
    max_jobs: Annotated[int, typer.Option("--max-jobs", min=1, help="Jobs that run at once, each its own process.")] = 2,
    workers: Annotated[
        int, typer.Option("--workers", min=1, help="API worker processes; several servers may also share one PostgreSQL.")
    ] = 1,
    no_view: Annotated[bool, typer.Option("--no-view", help="Serve the API and the jobs without the 3D view.")] = False,
    no_pin_api: Annotated[
        bool,
        typer.Option(
            "--no-pin-api",
            help="Let the API's threads run on any CPU. By default each API process serves from one CPU of its own "
            "(its threads hand the interpreter lock over without cross-CPU wake-ups); jobs are never pinned.",
        ),
    ] = False,
    job_lease_s: Annotated[
        float,
        typer.Option("--job-lease-s", min=3.0, help="A running job silent this long lost its worker: marked interrupted."),
    ] = LEASE_S,
    demo: Annotated[
        bool,
        typer.Option(
            "--demo",
            help="Seed a PuckWorld-L project to label and, as background jobs, a second one with oracle labels, "
            "a trained Blocker and a short MBHI run whose interceptions can be replayed.",
        ),
    ] = False,
) -> None:
    """Serve the REST API (``/api``, docs at ``/docs``), the viser oversight view and the job runner."""
    import logging

    from mbhi.serve import Service

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    logging.getLogger("alembic").setLevel(logging.WARNING)
    with refusing_bad_databases():
        database = open_database(db, data_dir)
        database.upgrade()  # before anything starts: a refused database starts nothing
    service = Service(
        database, data_dir, host=host, port=port, view_port=None if no_view else view_port, max_jobs=max_jobs,
        workers=workers, job_lease_s=job_lease_s, pin_api=not no_pin_api,
    )

    def ready(service: Service) -> None:
        typer.echo(f"API:        {service.url}/api   (docs: {service.url}/docs)")
        if service.view_url is not None:
            typer.echo(f"3D view:    {service.view_url}")
        elif not no_view:
            typer.echo(f"3D view:    not started ({service.view_error})", err=True)
        if demo:
            from server.services.demo import seed_demo

            seeded = seed_demo(service.database)
            typer.echo(
                f"demo: project {seeded.label_project_id} has episodes to label; project {seeded.oracle_project_id} "
                "gets oracle labels, a Blocker and a short MBHI run (jobs in the background)"
            )
            typer.echo(f"demo overseer token ({seeded.overseer}):     {seeded.overseer_token}")
            typer.echo(f"demo researcher token ({seeded.researcher}): {seeded.researcher_token}")

    service.serve(ready)


def register(app: typer.Typer) -> None:
    """Add the ``db`` and ``user`` command groups and the ``serve`` command to ``app``."""
    app.command("serve")(serve)
    db_app = typer.Typer(help="The service's database.", no_args_is_help=True)
    db_app.command("upgrade")(db_upgrade)
    user_app = typer.Typer(help="Users of the service and their tokens.", no_args_is_help=True)
    user_app.command("add")(user_add)
    app.add_typer(db_app, name="db")
    app.add_typer(user_app, name="user")
