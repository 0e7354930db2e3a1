"""server/services/paging.py: keyset pages of a real database's rows, in key order or an order that agrees
with it, clamped, with the next page's key only when a page is full."""

from sqlalchemy import select

from data_support import add_episodes
from server.models import Episode
from server.services.paging import keyset_page, keyset_rows


def test_rows_above_a_key_in_the_order_asked(api, database):
    project = api.create_project()
    ids = add_episodes(database, project["id"], 5, 3)
    query = select(Episode).where(Episode.project_id == project["id"])
    with database.session() as session:
        every = keyset_rows(session, query, Episode.id, after=None, limit=None)
        assert [e.id for e in every] == ids
        assert [e.id for e in keyset_rows(session, query, Episode.id, after=ids[1], limit=2)] == ids[2:4]
        newest_first = keyset_rows(session, query, Episode.id, after=ids[0], limit=None, order_by=(Episode.id.desc(),))
        assert [e.id for e in newest_first] == ids[:0:-1]
        assert len(keyset_rows(session, query, Episode.id, after=None, limit=0, max_limit=3)) == 1  # clamped up to 1
        assert len(keyset_rows(session, query, Episode.id, after=None, limit=50, max_limit=3)) == 3  # and down


def test_a_page_names_the_next_key_only_when_full(api, database):
    project = api.create_project()
    ids = add_episodes(database, project["id"], 5, 3)
    query = select(Episode).where(Episode.project_id == project["id"])

    def page(after, limit):
        with database.session() as session:
            return keyset_page(session, query, Episode.id, after=after, limit=limit, max_limit=4, items=lambda rows: [r.index for r in rows])

    first = page(None, 2)
    assert first.items == [0, 1] and first.next_after == ids[1]
    rest = page(first.next_after, 10)  # clamped to 4; three are left, so this is the last page
    assert rest.items == [2, 3, 4] and rest.next_after is None
    assert page(ids[-1], 2).items == [] and page(ids[-1], 2).next_after is None
