"""Keyset pagination, written once: the rows of a query whose key lies above the last one a client saw.

Episodes, transitions, a run's metrics, catastrophes and interceptions are read in pages this way: a page
asks for the rows with ``key > after`` in key order (or in an order that agrees with it), at most
``limit``; a client passes the last key it got as the next ``after``. Unlike an offset, a row stored
meanwhile neither shifts a page nor repeats one.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, TypeVar

from sqlalchemy import Select
from sqlalchemy.orm import InstrumentedAttribute, Session

from server.schemas import Page

T = TypeVar("T")


def keyset_rows(
    session: Session,
    query: Select,
    key: InstrumentedAttribute,
    *,
    after: int | None,
    limit: int | None,
    order_by: Sequence[Any] = (),
    max_limit: int | None = None,
) -> list:
    """The rows of ``query`` whose ``key`` is above ``after`` (all of them if None), in ``order_by``
    (default: ``key``), at most ``limit`` (None: every one; with ``max_limit``, clamped to
    ``[1, max_limit]``)."""
    if after is not None:
        query = query.where(key > after)
    query = query.order_by(*(order_by or (key,)))
    if limit is not None:
        query = query.limit(max(1, min(limit, max_limit)) if max_limit is not None else limit)
    return list(session.scalars(query))


def keyset_page(
    session: Session,
    query: Select,
    key: InstrumentedAttribute,
    *,
    after: int | None,
    limit: int,
    max_limit: int,
    items: Callable[[list], list[T]],
) -> Page[T]:
    """One :class:`~server.schemas.Page` of ``query`` in ``key`` order: ``items(rows)`` of at most ``limit``
    rows (clamped to ``[1, max_limit]``) above ``after``, and ``next_after``, the last row's key when the
    page is full (None when it is the last page)."""
    limit = max(1, min(limit, max_limit))
    rows = keyset_rows(session, query, key, after=after, limit=limit)
    return Page(items=items(rows), next_after=getattr(rows[-1], key.key) if len(rows) == limit else None)
