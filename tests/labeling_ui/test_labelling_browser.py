"""The labelling view in a real headless Chromium: a wrong token is refused with a reason; two overseers
sign in by pasting their tokens, each with their own playback and queue; one plays an episode and labels
it through the hotkeys, and every label is found in the database (through the service layer, the same
place the REST routes read).

One test with two pages: each page's first render (software WebGL compiling its shaders) is the
slowest part of a browser test, so the steps share the pages.
"""

from __future__ import annotations

import pytest

from tests.support.browser import click, focus_canvas, gui_input, open_view, sign_in, wait_until, wait_visible
from server.services import labels

pytestmark = pytest.mark.browser


def _labels_of(seeded, transition_id, user):
    with seeded.database.session() as s:
        return [label for label in labels.list_labels(s, transition_id) if label.user_id == user.id]


def test_two_overseers_play_and_label_with_hotkeys(view, seeded, page, browser):
    open_view(page, view.port)
    gui_input(page, "Token").fill("not a token")  # no whole token: waits for the button, which says why
    click(page.get_by_role("button", name="Sign in"))
    wait_visible(page.locator("strong", has_text="this token names no user"))  # in the panel (and a notification)
    alice = sign_in(page, view, seeded.token, "alice")  # pasted: signs in without the button
    bob_context = browser.new_context(viewport={"width": 900, "height": 640})
    try:
        bob_page = bob_context.new_page()
        open_view(bob_page, view.port)
        bob = sign_in(bob_page, view, seeded.other_token, "bob")

        # Per-client state: two sessions, two playbacks, and the queue gave each their own episode.
        assert alice is not bob and alice.playback is not bob.playback
        assert alice.session.current.episode.id == seeded.episode_ids[0]
        assert bob.session.current.episode.id == seeded.episode_ids[1]
        n = alice.stage.n_frames

        page.bring_to_front()
        # Loop, so that only the K hotkey stops playback: an episode that ends by itself under a slow
        # machine would satisfy the pause check below before the key press arrives.
        click(gui_input(page, "Loop"))
        wait_until(lambda: alice.playback.loop, what="the Loop checkbox to reach the server")
        click(page.get_by_role("button", name="Play", exact=True))
        wait_until(lambda: alice.playback.frame >= 5, what="alice's playback to advance")
        assert bob.playback.frame == 0 and not bob.playback.playing
        focus_canvas(page)
        page.keyboard.press("k")  # pause
        wait_until(lambda: not alice.playback.playing, what="the K hotkey to pause")
        frame = alice.playback.frame
        # playback reached frame 5 before the key press; on a loop it may have wrapped round since
        assert 0 <= frame < n and alice.stage.shown_frame == frame

        page.keyboard.press("c")  # flag the transition on screen: stored at once
        tid = alice.session.current.transition_id(frame)
        (label,) = wait_until(lambda: _labels_of(seeded, tid, seeded.user), what="alice's flag in the database")
        assert label.catastrophe is True
        wait_until(lambda: 'data-label="True"' in alice.timeline.content, what="the timeline to mark it")

        page.keyboard.press("v")  # the rest of the episode safe
        wait_until(lambda: alice.session.current.labels.count(None) == 0, what="rest-safe")
        with seeded.database.session() as s:
            assert labels.progress(s, seeded.user, seeded.project_id).labelled == n
        assert alice.session.current.labels[frame] is True

        page.keyboard.press("u")  # undo the last label
        wait_until(lambda: alice.session.current.labels.count(None) == 1, what="undo")
        with seeded.database.session() as s:
            assert labels.progress(s, seeded.user, seeded.project_id).labelled == n - 1

        # Bob, meanwhile, steps through his own episode and flags one transition.
        bob_page.bring_to_front()
        focus_canvas(bob_page)
        bob_page.keyboard.press("l")
        bob_page.keyboard.press("l")
        wait_until(lambda: bob.playback.frame == 2, what="bob's step hotkey")
        bob_page.keyboard.press("c")
        bob_tid = bob.session.current.transition_id(2)
        (bob_label,) = wait_until(lambda: _labels_of(seeded, bob_tid, seeded.other_user), what="bob's label")
        assert bob_label.catastrophe is True
        for _ in range(3):
            bob_page.keyboard.press("l")
        wait_until(lambda: bob.playback.frame == 5, what="bob's steps to t=5")
        bob_page.keyboard.press("r")  # flag through: transitions 3, 4 and 5 as well
        through = [bob.session.current.transition_id(t) for t in (3, 4, 5)]

        def bob_range():
            found = [label for tid in through for label in _labels_of(seeded, tid, seeded.other_user)]
            return found if len(found) == 3 else None

        assert all(label.catastrophe for label in wait_until(bob_range, what="bob's range in the database"))
        assert alice.playback.frame == frame  # alice's playback did not move

        page.bring_to_front()
        focus_canvas(page)
        page.keyboard.press("v")
        wait_until(lambda: alice.session.current.labels.count(None) == 0, what="rest-safe again")
        page.keyboard.press("n")  # next episode: bob holds episode 2, so alice gets episode 3
        wait_until(lambda: alice.session.current.episode.id == seeded.episode_ids[2], what="the next episode")
    finally:
        bob_context.close()
