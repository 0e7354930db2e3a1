"""``mbhi export --format jsonl|csv|npz|minari --project ID --out PATH``: a project's labelled transitions
from the service's database, in the formats of ``GET /api/projects/{id}/export`` (docs/interfaces.md).

``jsonl``, ``csv`` and ``npz`` write the file ``--out`` (replaced whole, and only once the export has
succeeded). ``minari`` writes the Minari dataset into the folder ``--out`` as a ``MINARI_DATASETS_PATH``
(``--out/<dataset_id>/data``) and prints its id: ``MINARI_DATASETS_PATH=DIR`` then
``minari.load_dataset(id)`` reads it; it needs the optional extra ``[minari]``.
"""

from __future__ import annotations

import os
import tempfile
from enum import Enum
from pathlib import Path
from typing import Annotated

import typer

from mbhi.commands.server import DataDirOption, DbOption, open_database, refusing_bad_databases
from server.db import DEFAULT_DATA_DIR


class Format(str, Enum):
    jsonl = "jsonl"
    csv = "csv"
    npz = "npz"
    minari = "minari"


def _write_file(stream, out: Path) -> int:
    """Write ``stream``'s blocks to a temporary file beside ``out``, then put it in ``out``'s place."""
    out.parent.mkdir(parents=True, exist_ok=True)
    handle, partial = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent)
    size = 0
    try:
        with os.fdopen(handle, "wb") as file:
            for block in stream:
                file.write(block)
                size += len(block)
        os.replace(partial, out)
    finally:
        if os.path.exists(partial):
            os.unlink(partial)
    return size


def export(
    format: Annotated[Format, typer.Option("--format", help="jsonl, csv, npz (a file) or minari (a dataset folder).")],
    project: Annotated[int, typer.Option("--project", min=1, help="Id of the project to export.")],
    out: Annotated[
        Path, typer.Option("--out", help="Output file; for minari, the datasets folder (MINARI_DATASETS_PATH).")
    ],
    db: DbOption = None,
    data_dir: DataDirOption = Path(DEFAULT_DATA_DIR),
) -> None:
    """Export a project's labelled transitions (``c`` by its label policy); nothing stored is changed."""
    from server.errors import ServiceError
    from server.services import io, minari_export
    from server.services.projects import project_row

    if format is not Format.minari and out.is_dir():
        raise typer.BadParameter(f"{out} is a folder; --format {format.value} writes a file", param_hint="'--out'")
    with refusing_bad_databases():
        database = open_database(db, data_dir)
        database.upgrade()
    try:
        if format is Format.minari:
            written = minari_export.write_dataset(database, project, out)
            typer.echo(
                f"{written.dataset_id}: {written.episodes} episodes, {written.steps} steps "
                f"({written.labelled} labelled) from {written.source_episodes} stored episodes in {written.path}"
            )
            typer.echo(f"load it with MINARI_DATASETS_PATH={out} and minari.load_dataset({written.dataset_id!r})")
            return
        with database.session() as session:
            project_row(session, project)  # an unknown project is an error, not an empty file
        streams = {Format.jsonl: io.jsonl_stream, Format.csv: io.csv_stream, Format.npz: io.npz_stream}
        size = _write_file(streams[format](database, project), out)
        typer.echo(f"{out}: {size} bytes")
    except ServiceError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from None
    finally:
        database.dispose()


def register(app: typer.Typer) -> None:
    """Add the ``export`` command to ``app``."""
    app.command("export")(export)
