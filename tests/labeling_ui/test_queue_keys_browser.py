"""The queue mode of the oversight view in a real headless Chromium: on a project with a trained Blocker
the view shows the batch's first queue item; ``X`` answers it safe and ``C`` catastrophic, each showing
the batch's next item at once; ``U`` takes the last answer back and shows its item again; ``B`` answers
the batch's open items safe. Every answer is in the database (through the service layer, where the REST
routes read), once."""

from __future__ import annotations

import pytest

from tests.support.browser import focus_canvas, open_view, sign_in, wait_until, wait_visible
from tests.support.scenario import train_stand_in_blocker
from server.services import labels

pytestmark = pytest.mark.browser


def _stored(seeded, transition_id):
    with seeded.database.session() as s:
        return [label.catastrophe for label in labels.list_labels(s, transition_id) if label.user_id == seeded.user.id]


def test_one_key_answers_a_queue_item_and_shows_the_next(seeded, tmp_path, page):
    from labeling_ui import start_view

    train_stand_in_blocker(seeded.database, seeded.project_id, tmp_path / "blockers")
    view = start_view(seeded.database, 0, tmp_path)
    try:
        open_view(page, view.port)
        alice = sign_in(page, view, seeded.token, "alice")
        batch = alice.session.batch
        assert batch is not None and len(batch.items) > 3  # the queue's batch, not an episode
        items = batch.items
        wait_until(lambda: alice.playback.frame == items[0].transition.t, what="the first queue item on screen")
        wait_visible(page.get_by_text(f"queue item 1 of {len(items)}", exact=False).first)

        def on_screen(k: int) -> bool:
            item = items[k]
            return batch.position == k and alice.session.current.episode.id == item.episode_id and alice.playback.frame == item.transition.t

        focus_canvas(page)
        page.keyboard.press("x")  # safe, and the next item
        wait_until(lambda: _stored(seeded, items[0].transition.id) == [False], what="the X answer in the database")
        wait_until(lambda: on_screen(1), what="the second item on screen")
        wait_visible(page.get_by_text(f"queue item 2 of {len(items)}", exact=False).first)

        page.keyboard.press("c")  # on the queue item: catastrophic, and the next item
        wait_until(lambda: _stored(seeded, items[1].transition.id) == [True], what="the C answer in the database")
        wait_until(lambda: on_screen(2), what="the third item on screen")

        page.keyboard.press("u")  # back to the item the label came from
        wait_until(lambda: _stored(seeded, items[1].transition.id) == [] and on_screen(1), what="undo to the second item")

        page.keyboard.press("b")  # the batch's open items safe
        wait_until(
            lambda: [_stored(seeded, item.transition.id) for item in items] == [[False]] * len(items),
            what="the rest of the batch safe in the database",
        )
        wait_visible(page.get_by_text(f"batch of {len(items)} answered", exact=False).first)
        assert batch.current is None and not alice.safe_next_button.visible
    finally:
        view.stop()
