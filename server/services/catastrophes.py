"""Catastrophes of a run and why the safety layer let each through (``core.safety.attribution``):
list a run's, filtered by cause, count them by cause, and read one with its window's checks for the replay."""

from __future__ import annotations

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from core.safety.attribution import Cause
from server.errors import NotFoundError
from server.models import Catastrophe, Run
from server.schemas import CatastropheOut, CatastropheSummary
from server.services.paging import keyset_rows


def list_catastrophes(
    session: Session, run_id: int, *, cause: Cause | None = None, after: int | None = None, limit: int | None = None
) -> list[CatastropheSummary]:
    """A run's attributed catastrophes in step order; ``cause``: only those; ``after``: ids above it.

    Raises:
        NotFoundError: unknown run.
    """
    if session.get(Run, run_id) is None:
        raise NotFoundError("run", run_id)
    query = select(Catastrophe).where(Catastrophe.run_id == run_id)
    if cause is not None:
        query = query.where(Catastrophe.cause == cause)
    rows = keyset_rows(session, query, Catastrophe.id, after=after, limit=limit, order_by=(Catastrophe.run_step, Catastrophe.id))
    return [CatastropheSummary.model_validate(row) for row in rows]


def count_by_cause(session: Session, run_id: int) -> dict[str, int]:
    """How many attributed catastrophes the run has of each cause (causes it has none of are left out).

    Raises:
        NotFoundError: unknown run.
    """
    if session.get(Run, run_id) is None:
        raise NotFoundError("run", run_id)
    query = select(Catastrophe.cause, func.count()).where(Catastrophe.run_id == run_id).group_by(Catastrophe.cause)
    return {cause: int(n) for cause, n in session.execute(query)}


def get_catastrophe(session: Session, catastrophe_id: int) -> CatastropheOut:
    """One catastrophe with the real transition, the Blocker's member scores and the window's checks.

    Raises:
        NotFoundError: unknown catastrophe.
    """
    row = session.get(Catastrophe, catastrophe_id)
    if row is None:
        raise NotFoundError("catastrophe", catastrophe_id)
    summary = CatastropheSummary.model_validate(row).model_dump()
    record = {key: row.record[key] for key in CatastropheOut.model_fields if key not in summary}
    return CatastropheOut(**summary, **record)
