"""A label the database cannot store, in a real headless Chromium: another process holds the SQLite
file's write lock past the view's busy timeout while the overseer flags a transition. The overseer is
told the label was not saved, still sees it on the timeline, and the view sends it again by itself once
the lock is gone: it is then in the database, once."""

from __future__ import annotations

import pytest

from tests.support.browser import focus_canvas, open_view, sign_in, wait_until, wait_visible
from server.db import Database
from server.services import labels

pytestmark = pytest.mark.browser


def _labels_of(seeded, transition_id):
    with seeded.database.session() as s:
        return [label for label in labels.list_labels(s, transition_id) if label.user_id == seeded.user.id]


def test_a_label_not_saved_is_shown_kept_and_stored_once_the_database_is_back(seeded, tmp_path, page, sqlite_write_lock):
    from labeling_ui import start_view

    database = Database(seeded.database.url, busy_timeout_ms=200)  # a lock held longer is an outage
    view = start_view(database, 0, tmp_path)
    try:
        open_view(page, view.port)
        alice = sign_in(page, view, seeded.token, "alice")
        frame = alice.playback.frame
        tid = alice.session.current.transition_id(frame)
        focus_canvas(page)
        with sqlite_write_lock(seeded.database.url.removeprefix("sqlite:///")):
            page.keyboard.press("c")
            wait_visible(page.get_by_text("Label not saved").first)
            wait_visible(page.get_by_text("1 label kept", exact=False).first)
            assert alice.session.current.labels[frame] is True  # shown as given
            wait_until(lambda: 'data-label="True"' in alice.timeline.content, what="the timeline to show it")
            assert _labels_of(seeded, tid) == []  # not stored while the lock is held
        (label,) = wait_until(lambda: _labels_of(seeded, tid), what="the kept label sent again by the view")
        assert label.catastrophe is True
        wait_until(lambda: alice.session.kept == [], what="nothing left kept")
    finally:
        view.stop()
        database.dispose()
