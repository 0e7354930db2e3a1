"""On PostgreSQL two queue requests choose at once without waiting for each other (SKIP LOCKED), and
never both take one transition; labels are not held up by a request that is choosing."""

import threading
import time

import pytest

from data_support import add_episodes
from server.schemas import ProjectCreate
from server.services import labels, projects, queue, users


@pytest.mark.parametrize("backend", ["postgresql"], indirect=True)
def test_a_request_passes_over_what_another_is_choosing(database):
    with database.session() as session:
        project = projects.create_project(session, None, ProjectCreate(name="p", env_id="mbhi/PuckWorld-L-v0"))
        first, second, third = (users.create_user(session, f"o{k}", "overseer").user for k in range(3))
    add_episodes(database, project.id, 2, 10)
    choosing = database.session()
    session = choosing.__enter__()
    try:
        held = queue._candidates(session, first, project.id, None, 5, set())  # rows locked, not committed
        assert len(held) == 5
        done = {}

        def other():
            started = time.perf_counter()
            with database.session() as s:
                done["items"] = [i.transition.id for i in queue.next_items(s, second, project.id, 5)]
            done["s"] = time.perf_counter() - started

        thread = threading.Thread(target=other)
        thread.start()
        thread.join(10)
        assert done["s"] < 2  # did not wait for the first request to finish
        assert not {c.row.id for c in held} & set(done["items"])
        started = time.perf_counter()
        with database.session() as s:  # a label of a transition being chosen goes through at once
            labels.put_labels(s, third, [(held[0].row.id, True)])
        assert time.perf_counter() - started < 2
    finally:
        choosing.__exit__(None, None, None)


@pytest.mark.parametrize("backend", ["postgresql"], indirect=True)
def test_a_request_that_loses_many_races_still_gets_items(database, monkeypatch):
    """Another overseer locks (and commits) exactly the candidates this request has just read, six rounds
    in a row: the request must keep choosing among the transitions it has not seen, not answer an
    empty list while dozens are open (it gave up after four rounds; CI's bench saw it)."""
    with database.session() as session:
        project = projects.create_project(session, None, ProjectCreate(name="p", env_id="mbhi/PuckWorld-L-v0"))
        asking, rival = (users.create_user(session, f"o{k}", "overseer").user for k in range(2))
    add_episodes(database, project.id, 4, 10)
    real_lock = queue._lock
    stolen: list[int] = []

    def rival_first(session, user, project_id, ids, until):
        if ids and user.id == asking.id and len(stolen) < 6 * 5:
            with database.session() as other:  # the rival's request commits between our read and write
                stolen.extend(real_lock(other, rival, project_id, ids, until))
        return real_lock(session, user, project_id, ids, until)

    monkeypatch.setattr(queue, "_lock", rival_first)
    with database.session() as session:
        items = [item.transition.id for item in queue.next_items(session, asking, project.id, 5)]
    assert len(stolen) == 30  # the rival won six rounds of five
    assert len(items) == 5 and not set(items) & set(stolen)
