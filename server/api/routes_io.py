"""Import of transition logs and streamed export of labelled transitions (researcher)."""

import tempfile
from typing import Annotated, Literal

from fastapi import APIRouter, Query, Request, status
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import StreamingResponse

from server.api.deps import DatabaseDep, Researcher
from server.api.downloads import content_disposition
from server.api.error_responses import errors
from server.api.params import ProjectId
from server.db import Database
from server.schemas import ImportResult, UserOut
from server.services import io, minari_export, projects

router = APIRouter(prefix="/api/projects/{project_id}", tags=["import/export"])
SPOOL_IN_MEMORY = 8 << 20
MEDIA = {"jsonl": "application/x-ndjson", "csv": "text/csv", "npz": "application/octet-stream", "minari": "application/zip"}
STREAMS = {"jsonl": io.jsonl_stream, "csv": io.csv_stream, "npz": io.npz_stream, "minari": io.minari_stream}
FILENAMES = {"jsonl": "{}-labelled.jsonl", "csv": "{}-labelled.csv", "npz": "{}-labelled.npz", "minari": "{}-minari.zip"}


@router.post(
    "/import",
    status_code=status.HTTP_201_CREATED,
    response_model=ImportResult,
    openapi_extra={"requestBody": {"required": True, "content": {m: {} for m in ("application/x-ndjson", "application/octet-stream")}}},
)
async def import_log(
    project_id: ProjectId,
    request: Request,
    db: DatabaseDep,
    user: Researcher,
    format: Annotated[Literal["jsonl", "npz"], Query(description="layout of the body")] = "jsonl",
) -> ImportResult:
    """Import a log (the body: JSON lines, or an ``.npz``) of the layout in docs/interfaces.md; its
    ``c`` values become the caller's labels. All or nothing: a bad row is a 422 naming line and field."""
    with tempfile.SpooledTemporaryFile(max_size=SPOOL_IN_MEMORY) as body:
        async for chunk in request.stream():
            body.write(chunk)
        body.seek(0)
        return await run_in_threadpool(_import, db, user, project_id, format, body)


def _import(db: Database, user: UserOut, project_id: int, format: str, body) -> ImportResult:
    with db.session() as session:
        if format == "npz":
            return io.import_npz(session, user, project_id, body)
        return io.import_jsonl(session, user, project_id, body)


@router.get(
    "/export",
    response_class=StreamingResponse,
    responses={200: {"content": {m: {} for m in MEDIA.values()}}, **errors(409, 501)},
)
def export(
    project_id: ProjectId,
    db: DatabaseDep,
    _: Researcher,
    format: Annotated[
        Literal["jsonl", "csv", "npz", "minari"],
        Query(description="file format; minari: a zip of the Minari dataset's folder (extra [minari])"),
    ] = "jsonl",
) -> StreamingResponse:
    """The project's labelled transitions (``c`` by its label policy), streamed in constant memory; as
    ``minari``, the episodes holding them with the labels and labeller agreement in their infos
    (docs/interfaces.md): 501 without the ``[minari]`` extra, 409 for a project with no label."""
    with db.session() as session:
        project = projects.get_project(session, project_id)
        if format == "minari":
            minari_export.check_exportable(session, project_id)
    return StreamingResponse(
        STREAMS[format](db, project_id),
        media_type=MEDIA[format],
        headers={"Content-Disposition": content_disposition(FILENAMES[format].format(project.name))},
    )
