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
