"""The labelling view in a real headless Chromium: sign in, play, flag with the hotkey, find the label
in the database (through the service layer, the same place the REST routes read)."""

from __future__ import annotations

import pytest

from server.services import labels

from labeling_ui.browser import click, focus_canvas, open_view, sign_in, wait_until

pytestmark = pytest.mark.browser


def test_sign_in_play_and_flag_with_hotkey(view, seeded, page, tmp_path):
    open_view(page, view.port)
    cv = sign_in(page, view, seeded.token, "alice")
    assert cv.session.current.episode.id == seeded.episode_ids[0]
    n = cv.stage.n_frames

    click(page.get_by_role("button", name="Play", exact=True))
    wait_until(lambda: cv.playback.frame >= 5, what="playback to advance")
    focus_canvas(page)
    page.keyboard.press("k")  # pause
    wait_until(lambda: not cv.playback.playing, what="the K hotkey to pause")
    frame = cv.playback.frame
    assert 5 <= frame < n
    assert cv.stage.shown_frame == frame

    page.keyboard.press("c")  # flag the transition on screen
    tid = cv.session.current.transition_id(frame)

    def stored():
        with seeded.database.session() as s:
            return [l for l in labels.list_labels(s, tid) if l.user_id == seeded.user.id]

    (label,) = wait_until(stored, what="the label to reach the database")
    assert label.catastrophe is True
    wait_until(lambda: 'data-label="True"' in cv.timeline.content, what="the timeline to mark it")

    page.keyboard.press("v")  # the rest of the episode safe
    wait_until(lambda: cv.session.current.labels.count(None) == 0, what="rest-safe")
    with seeded.database.session() as s:
        progress = labels.progress(s, seeded.user, seeded.project_id)
    assert progress.labelled == n
    assert cv.session.current.labels[frame] is True

    page.keyboard.press("u")  # undo the last label
    wait_until(lambda: cv.session.current.labels.count(None) == 1, what="undo")
    with seeded.database.session() as s:
        assert labels.progress(s, seeded.user, seeded.project_id).labelled == n - 1

    page.keyboard.press("v")
    wait_until(lambda: cv.session.current.labels.count(None) == 0, what="rest-safe again")
    page.keyboard.press("n")  # next episode
    wait_until(lambda: cv.session.current.episode.id != seeded.episode_ids[0], what="next episode")


def test_two_overseers_have_their_own_playback(view, seeded, browser):
    contexts = [browser.new_context(viewport={"width": 1000, "height": 700}) for _ in range(2)]
    pages = [c.new_page() for c in contexts]
    try:
        for pg in pages:
            open_view(pg, view.port)
        alice = sign_in(pages[0], view, seeded.token, "alice")
        bob = sign_in(pages[1], view, seeded.other_token, "bob")
        assert alice is not bob and alice.playback is not bob.playback
        # Each overseer is locked onto their own episode by the queue.
        assert alice.session.current.episode.id != bob.session.current.episode.id

        pages[0].bring_to_front()
        click(pages[0].get_by_role("button", name="Play", exact=True))
        wait_until(lambda: alice.playback.frame >= 3, what="alice's playback")
        assert bob.playback.frame == 0 and not bob.playback.playing
        click(pages[0].get_by_role("button", name="Pause", exact=True))
        wait_until(lambda: not alice.playback.playing, what="alice's pause")
        alice_frame = alice.playback.frame

        pages[1].bring_to_front()
        focus_canvas(pages[1])
        pages[1].keyboard.press("l")
        pages[1].keyboard.press("l")
        wait_until(lambda: bob.playback.frame == 2, what="bob's step hotkey")
        pages[1].keyboard.press("c")
        tid = bob.session.current.transition_id(2)
        with seeded.database.session() as s:
            wait_until(lambda: labels.list_labels(s, tid), what="bob's label")
            (label,) = labels.list_labels(s, tid)
        assert label.user_id == seeded.other_user.id and label.catastrophe
        assert alice.playback.frame == alice_frame
        assert alice.session.current.labels.count(None) == alice.stage.n_frames  # alice labelled nothing
    finally:
        for c in contexts:
            c.close()
