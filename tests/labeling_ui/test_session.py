"""labeling_ui/session.py: one overseer's sign-in, queue and labels, on a real SQLite file, no browser."""

from __future__ import annotations

import pytest

from labeling_ui.session import OverseerSession, SignInError
from tests.support.scenario import train_stand_in_blocker
from server.errors import NotFoundError
from server.services import labels


def test_sign_in_needs_a_real_token(seeded):
    session = OverseerSession(seeded.database)
    with pytest.raises(SignInError, match="enter your API token"):
        session.sign_in("   ")
    with pytest.raises(SignInError, match="names no user"):
        session.sign_in("mbhi_not-a-token")
    with pytest.raises(SignInError, match="sign in first"):
        session.projects()
    assert session.sign_in(seeded.token).name == "alice"


def test_queue_labels_and_undo_go_through_the_service_layer(seeded):
    session = OverseerSession(seeded.database)
    session.sign_in(seeded.token)
    with pytest.raises(ValueError, match="choose a project"):
        session.next()
    with pytest.raises(NotFoundError):
        session.choose_project(999)
    session.choose_project(seeded.project_id)

    loaded = session.next()
    assert loaded.episode.id == seeded.episode_ids[0] and loaded.reason == "next episode"
    assert loaded.labels == [None] * loaded.length
    with pytest.raises(IndexError, match="outside this episode"):
        session.flag(loaded.length)

    session.flag(3)
    assert session.mark_rest_safe() == loaded.length - 1
    with seeded.database.session() as s:
        stored = {tr: labels.list_labels(s, loaded.transition_id(tr))[0].catastrophe for tr in (2, 3, 4)}
        progress = labels.progress(s, seeded.user, seeded.project_id)
    assert stored == {2: False, 3: True, 4: False}
    assert progress.labelled == loaded.length

    undone = session.undo()
    assert undone is not None and loaded.labels.count(None) == 1
    with seeded.database.session() as s:
        assert labels.progress(s, seeded.user, seeded.project_id).labelled == loaded.length - 1

    # The episode still has an open transition, so the queue offers it again; once done, the next one.
    assert session.next().episode.id == seeded.episode_ids[0]
    session.mark_rest_safe()
    assert session.next().episode.id == seeded.episode_ids[1]


def test_flag_through_labels_a_run_of_catastrophes_from_the_last_flag(seeded):
    session = OverseerSession(seeded.database)
    session.sign_in(seeded.token)
    session.choose_project(seeded.project_id)
    loaded = session.next()
    with pytest.raises(ValueError, match="no transition before t=6 is flagged"):
        session.flag_through(6)
    with pytest.raises(IndexError, match="outside this episode"):
        session.flag_through(loaded.length)
    session.flag(2)
    session.flag(4)  # the range starts at the last flag before t, not the first
    assert session.flag_through(7) == 3
    assert session.flag_through(7) == 0  # nothing left open in the range
    with seeded.database.session() as s:
        stored = {t: [label.catastrophe for label in labels.list_labels(s, loaded.transition_id(t))] for t in range(1, 9)}
    assert stored == {1: [], 2: [True], 3: [], 4: [True], 5: [True], 6: [True], 7: [True], 8: []}
    assert loaded.labels[:9] == [None, None, True, None, True, True, True, True, None]


def test_a_second_overseer_gets_another_episode(seeded):
    alice, bob = OverseerSession(seeded.database), OverseerSession(seeded.database)
    alice.sign_in(seeded.token)
    bob.sign_in(seeded.other_token)
    for session in (alice, bob):
        session.choose_project(seeded.project_id)
    assert alice.next().episode.id != bob.next().episode.id


def test_labels_not_saved_are_kept_and_sent_again_in_order(seeded, sqlite_write_lock):
    """Another process holds the SQLite file's write lock past the busy timeout: the overseer is told
    the labels were not saved, sees them, and they are stored in the order given once the lock is gone."""
    from labeling_ui.session import LabelsKept
    from server.db import Database

    path = seeded.database.url.removeprefix("sqlite:///")
    database = Database(seeded.database.url, busy_timeout_ms=200)
    session = OverseerSession(database)
    session.sign_in(seeded.token)
    session.choose_project(seeded.project_id)
    loaded = session.next()
    with sqlite_write_lock(path):
        with pytest.raises(LabelsKept, match=r"not saved: database is locked\. 1 label kept"):
            session.flag(2)
        with pytest.raises(LabelsKept, match="2 labels kept"):
            session.flag(5)
        with pytest.raises(LabelsKept, match="3 labels kept"):
            session.flag(5, False)  # changed their mind
        assert loaded.labels[2] is True and loaded.labels[5] is False  # shown as given
        undone = session.undo()  # the last kept one goes, never stored: the one before it shows again
        assert undone.catastrophe is False and loaded.labels[5] is True
        with pytest.raises(LabelsKept):
            session.send_kept()
    assert session.send_kept() == 2 and session.kept == []
    ids = [tr.id for tr in loaded.episode.transitions]
    with seeded.database.session() as s:
        stored = {t: [(label.user_id, label.catastrophe) for label in labels.list_labels(s, ids[t])] for t in (2, 5)}
    assert stored == {2: [(seeded.user.id, True)], 5: [(seeded.user.id, True)]}
    database.dispose()


def _stored(seeded, transition_id):
    with seeded.database.session() as s:
        return [label.catastrophe for label in labels.list_labels(s, transition_id) if label.user_id == seeded.user.id]


def test_a_queue_batch_is_answered_an_item_a_call_across_episodes_and_undo_goes_back(seeded, tmp_path):
    train_stand_in_blocker(seeded.database, seeded.project_id, tmp_path)
    session = OverseerSession(seeded.database, uncertain_batch=40)
    session.sign_in(seeded.token)
    session.choose_project(seeded.project_id)
    with pytest.raises(ValueError, match="no queue item"):
        session.answer(False)  # no batch taken yet

    loaded = session.next()
    items = session.batch.items
    assert len(items) == 40 and len({item.episode_id for item in items}) > 1  # the batch spans episodes
    assert loaded.reason == "Blocker least sure" and (loaded.episode.id, loaded.focus) == (items[0].episode_id, items[0].transition.t)

    session.answer(False)
    session.answer(True)
    assert _stored(seeded, items[0].transition.id) == [False] and _stored(seeded, items[1].transition.id) == [True]
    assert session.batch.position == 2 and session.current.focus == items[2].transition.t

    session.undo()  # back to the item it took the label from, open again
    assert _stored(seeded, items[1].transition.id) == [] and session.batch.position == 1
    assert session.current.labels[items[1].transition.t] is None and session.current.focus == items[1].transition.t

    crossing = next(k for k, item in enumerate(items) if item.episode_id != items[0].episode_id)
    while session.batch.position < crossing:  # each answer shows the next item, in its own episode
        session.answer(False)
        item = items[session.batch.position]
        assert (session.current.episode.id, session.current.focus) == (item.episode_id, item.transition.t)
    assert session.current.episode.id != items[0].episode_id

    assert session.mark_batch_rest_safe() == 40 - crossing
    assert session.batch.current is None and session.batch.open_items() == []
    assert [_stored(seeded, item.transition.id) for item in items] == [[False]] * 40
    with pytest.raises(ValueError, match="N takes the next batch"):
        session.answer(False)
