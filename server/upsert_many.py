"""Upserts of many rows as one statement whose text does not depend on how many rows there are.

SQLAlchemy runs an ``INSERT`` with a list of parameter dicts as "insertmanyvalues": one ``VALUES`` row
per row, one bound parameter per cell, so each number of rows is another statement text. On PostgreSQL
a label request's ten labels were 60 parameters, over the 50 up to which psycopg keeps a query's
conversion to PostgreSQL's ``$n`` form, so psycopg converted the statement anew at every request, and
the server planned each text afresh. On PostgreSQL the columns that differ from row to row are
therefore sent as one array each and ``unnest``-ed, and those the rows share as one parameter each:

    INSERT INTO labels (transition_id, catastrophe, user_id, ...)
    SELECT rows.transition_id, rows.catastrophe, %(user_id)s, ... FROM unnest(%(transition_id)s, ...)
        AS rows(transition_id, catastrophe) ON CONFLICT ...

the same text for one row or a thousand, so that psycopg converts it once and prepares it on the
server after a few runs (what that saves: docs/decisions.md, "Figures behind the code's choices"). SQLite
keeps the ``executemany``
(its driver binds parameters in C, and it has no arrays). Rows are inserted in the order given, on both
(on PostgreSQL in the order ``unnest`` yields them, which its function scan keeps).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from sqlalchemy import Connection, CursorResult, Table, bindparam, cast, func, select
from sqlalchemy.dialects.postgresql import ARRAY

from server.db import dialect_insert

Finish = Callable[[Any], Any]
"""Turns the dialect's ``INSERT`` construct into the statement to run: adds its ``ON CONFLICT`` clause
(which may read ``insert.excluded`` and bound parameters of its own) and any ``RETURNING``."""


@functools.cache
def _statement(dialect: str, table: Table, varying: tuple[str, ...], shared: tuple[str, ...], finish: Finish):
    """The upsert of ``table`` for ``dialect``, built once per dialect, table, columns and ``finish``."""
    insert = dialect_insert(dialect, table)
    if dialect == "postgresql":
        arrays = (cast(bindparam(name), ARRAY(table.c[name].type)) for name in varying)
        rows = func.unnest(*arrays).table_valued(*varying).render_derived(name="rows")
        insert = insert.from_select(
            [*varying, *shared],
            select(*(rows.c[name] for name in varying), *(bindparam(name, type_=table.c[name].type) for name in shared)),
        )
    return finish(insert)


def upsert_many(
    connection: Connection,
    table: Table,
    finish: Finish,
    varying: Mapping[str, Sequence],
    shared: Mapping[str, Any],
    params: Mapping[str, Any] | None = None,
) -> CursorResult:
    """Insert (or, as ``finish`` says, update) one row of ``table`` per position of ``varying``'s
    columns (equal-length sequences), each row also holding the ``shared`` column values; ``params``
    binds the further parameters ``finish``'s clauses name. Returns the statement's result (the rows
    of its ``RETURNING``, if any).

    ``finish`` must be one function for all calls (a module-level function), since the statement is
    built once per ``finish``. Raises ValueError when ``varying`` names no column, its columns'
    lengths differ, or they hold no rows (the callers skip an empty write).
    """
    lengths = {name: len(values) for name, values in varying.items()}
    if len(set(lengths.values())) != 1 or 0 in lengths.values():
        raise ValueError(f"upsert_many into {table.name}: the varying columns need one length, above 0; got {lengths}")
    dialect = connection.dialect.name
    statement = _statement(dialect, table, tuple(varying), tuple(shared), finish)
    fixed = {**shared, **(params or {})}
    if dialect == "postgresql":
        return connection.execute(statement, {**{name: list(values) for name, values in varying.items()}, **fixed})
    return connection.execute(statement, [{**dict(zip(varying, row)), **fixed} for row in zip(*varying.values())])
