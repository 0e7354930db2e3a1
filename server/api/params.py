"""Path and query parameters shared by the routes (bounded, so no id overflows a database column)."""

from typing import Annotated

from fastapi import Path, Query

from server.schemas import MAX_ID

ProjectId = Annotated[int, Path(ge=1, le=MAX_ID, description="project id")]
EpisodeId = Annotated[int, Path(ge=1, le=MAX_ID, description="episode id")]
TransitionId = Annotated[int, Path(ge=1, le=MAX_ID, description="transition id")]
UserId = Annotated[int, Path(ge=1, le=MAX_ID, description="user id")]
After = Annotated[int | None, Query(ge=0, le=MAX_ID, description="return items with ids above this one")]
Limit = Annotated[int, Query(ge=1, le=1000, description="page size")]
