"""``server.upsert_many``: many rows in one statement, on PostgreSQL one text for any number of rows."""

import pytest
from sqlalchemy import event, select

from server.models import Label, utcnow
from server.services import labels, users
from server.services.labels import _on_conflict_update
from server.upsert_many import upsert_many
from data_support import add_episodes, transition_ids


def _project_with_transitions(api, database, n: int) -> list[int]:
    project = api.create_project()
    add_episodes(database, project["id"], 1, n)
    return transition_ids(database, project["id"])


def test_rows_are_inserted_then_updated_in_place(api, database):
    ids = _project_with_transitions(api, database, 12)
    first = [(tid, i % 3 == 0) for i, tid in enumerate(reversed(ids))]
    with database.session() as session:
        now = utcnow()
        stored = upsert_many(
            session.connection(), Label.__table__, _on_conflict_update,
            varying={"transition_id": [t for t, _ in first], "catastrophe": [c for _, c in first]},
            shared={"user_id": api.user_ids["overseer"], "source": "import", "created_at": now, "updated_at": now},
        ).all()
        session.commit()
    assert sorted((r.transition_id, r.catastrophe) for r in stored) == sorted(first)  # RETURNING each row
    assert {r.source for r in stored} == {"import"} and {r.user_id for r in stored} == {api.user_ids["overseer"]}
    flipped = [(tid, not c) for tid, c in first[:5]]
    with database.session() as session:
        upsert_many(
            session.connection(), Label.__table__, _on_conflict_update,
            varying={"transition_id": [t for t, _ in flipped], "catastrophe": [c for _, c in flipped]},
            shared={"user_id": api.user_ids["overseer"], "source": "human", "created_at": utcnow(), "updated_at": utcnow()},
        )
        session.commit()
    with database.session() as session:
        rows = {r.transition_id: r for r in session.scalars(select(Label))}
    assert len(rows) == 12  # updated in place, none doubled
    assert {tid: r.catastrophe for tid, r in rows.items()} == {**dict(first), **dict(flipped)}
    assert {tid for tid, r in rows.items() if r.source == "human"} == {t for t, _ in flipped}


@pytest.mark.parametrize("backend", ["postgresql"], indirect=True)
def test_on_postgresql_one_statement_text_serves_any_number_of_rows(api, database):
    """The point of the module: a label request's statement must not grow with its rows (psycopg keeps
    a query's conversion only up to 50 parameters, and each text is a statement to plan)."""
    ids = _project_with_transitions(api, database, 60)
    texts: list[tuple[str, int]] = []
    listener = lambda conn, cursor, statement, params, context, many: texts.append((statement, len(params)))
    upserts = {}
    event.listen(database.engine, "before_cursor_execute", listener)
    try:
        for n in (1, 10, 60):
            with database.session() as session:
                user = users.get_user(session, api.user_ids["overseer"])
                texts.clear()
                labels.put_labels(session, user, [(tid, False) for tid in ids[:n]])
                session.commit()
            (upserts[n],) = [(s, p) for s, p in texts if s.startswith("INSERT INTO labels")]
    finally:
        event.remove(database.engine, "before_cursor_execute", listener)
    assert upserts[10] == upserts[60] == upserts[1]  # the same text, the same parameters
    assert upserts[1][1] == 6  # transition_id[], catastrophe[], user_id, source, created_at, updated_at


def test_refuses_columns_of_unequal_or_no_length(database):
    with database.session() as session:
        connection = session.connection()
        shared = {"user_id": 1, "source": "human", "created_at": utcnow(), "updated_at": utcnow()}
        with pytest.raises(ValueError, match=r"labels.*one length.*'transition_id': 2, 'catastrophe': 1"):
            upsert_many(connection, Label.__table__, _on_conflict_update,
                        varying={"transition_id": [1, 2], "catastrophe": [True]}, shared=shared)
        with pytest.raises(ValueError, match="above 0"):
            upsert_many(connection, Label.__table__, _on_conflict_update,
                        varying={"transition_id": [], "catastrophe": []}, shared=shared)
