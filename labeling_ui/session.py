"""One overseer's sign-in, queue and labels: the per-client state of the view, with no viser in it.

Every read and write goes through the service layer (``server.services``), the same functions the
REST routes call, so a label given here and one given over REST are stored by one piece of code. Each
call opens its own short transaction (``Database.session()``) and runs on the caller's thread: the
view calls these from viser's callback thread pool or its ticker thread, never from viser's event loop.

A label the database cannot take (it is down, restarting or locked: ``server.db_outage``) is not lost: it
stays on the screen and in the session's ``kept`` labels, the overseer is told it was not saved
(:class:`LabelsKept`), and the kept labels are sent again, in the order they were given, before the next
label and by the view's poller (:meth:`OverseerSession.send_kept`) once the database is back.

Once the project has a Blocker, ``next`` takes a batch of the queue (:class:`QueueBatch`): the person
answers its items one at a time (:meth:`OverseerSession.answer`, one key in the view), each answer moving
on to the batch's next open item, in whichever episode it lies; :meth:`OverseerSession.mark_batch_rest_safe`
answers the batch's open items safe at once, and ``undo`` goes back to the item it took the label from.
"""

from __future__ import annotations

import threading
from contextlib import nullcontext
from dataclasses import dataclass, field
from typing import NamedTuple

from server.db import Database
from server.db_outage import classify
from server.services import episodes, labels, projects, queue, scores, users


QUEUE_BATCH = 16
"""How many of the Blocker's least-sure transitions the view takes from the queue at once (one ``N``)."""


class SignInError(ValueError):
    """The token names no user."""


class KeptLabel(NamedTuple):
    """A label given while the database could not store it."""

    transition_id: int
    catastrophe: bool


class LabelsKept(RuntimeError):
    """The database could not store the labels just given; they are kept and sent again (module docstring)."""


@dataclass
class LoadedEpisode:
    """An episode on an overseer's screen, with their labels so far.

    ``labels[i]`` is this overseer's label of transition ``i`` (``True`` catastrophic, ``False``
    safe, ``None`` not labelled); ``highlights`` are the transitions to look at (the Blocker's least
    sure, or a run's interceptions).
    """

    episode: object  # server.schemas.EpisodeOut
    labels: list[bool | None]
    highlights: list[int] = field(default_factory=list)
    reason: str = "next episode"
    focus: int | None = None  # the transition to show: the queue item on screen, if any

    @property
    def length(self) -> int:
        """Number of transitions."""
        return len(self.episode.transitions)

    def transition_id(self, t: int) -> int:
        """Database id of transition ``t``."""
        if not 0 <= t < self.length:
            raise IndexError(f"transition {t} is outside this episode (0..{self.length - 1})")
        return self.episode.transitions[t].id


@dataclass
class QueueBatch:
    """The queue items the view took at once (``QueueItem``: the Blocker's least-sure transitions, in the
    queue's order); ``answered`` the transition ids labelled since, ``position`` the item on screen
    (``None`` once every item is answered)."""

    items: list
    answered: set[int] = field(default_factory=set)
    position: int | None = 0

    @property
    def current(self):
        """The ``QueueItem`` on screen, or ``None`` when the batch is answered."""
        return None if self.position is None else self.items[self.position]

    def open_items(self) -> list:
        """The items not answered yet, in the queue's order."""
        return [item for item in self.items if item.transition.id not in self.answered]

    def move_on(self) -> None:
        """Go to the next open item after the one on screen, then to an earlier open one (left behind by
        an undo); ``position`` is ``None`` when none is open."""
        start = 0 if self.position is None else self.position + 1
        order = list(range(start, len(self.items))) + list(range(start))
        self.position = next((k for k in order if self.items[k].transition.id not in self.answered), None)

    def go_to(self, transition_id: int) -> bool:
        """Show the item of ``transition_id`` again, as open; False when it is not in the batch."""
        for k, item in enumerate(self.items):
            if item.transition.id == transition_id:
                self.answered.discard(transition_id)
                self.position = k
                return True
        return False


def load_episode(episode, highlights=(), reason: str = "episode") -> LoadedEpisode:
    """Wrap an ``EpisodeOut`` (transitions with this user's labels) for the screen."""
    ordered = sorted(episode.transitions, key=lambda tr: tr.t)
    episode.transitions = ordered
    return LoadedEpisode(
        episode=episode,
        labels=[tr.label for tr in ordered],
        highlights=sorted(set(highlights)),
        reason=reason,
    )


class OverseerSession:
    """One browser tab's overseer: who signed in, which project, which episode, their labels.

    Args:
        database: the service's database.
        uncertain_batch: how many of the Blocker's least-sure transitions to take from the queue at once.
    """

    def __init__(self, database: Database, uncertain_batch: int = QUEUE_BATCH) -> None:
        self.database = database
        self.uncertain_batch = uncertain_batch
        self.user = None  # server.schemas.UserOut once signed in
        self.project_id: int | None = None
        self.current: LoadedEpisode | None = None
        self.batch: QueueBatch | None = None  # the queue items being answered, once the project has a Blocker
        self.kept: list[list[KeptLabel]] = []  # label batches given but not stored yet, oldest first
        self._lock = threading.RLock()

    # ---- sign-in and project -------------------------------------------------------------------
    def sign_in(self, token: str):
        """Take the overseer's identity from their API token; raises :class:`SignInError`."""
        token = token.strip()
        if not token:
            raise SignInError("enter your API token to sign in")
        with self.database.session() as s:
            user = users.user_for_token(s, token)
        if user is None:
            raise SignInError("this token names no user")
        self.user = user
        return user

    @property
    def signed_in(self) -> bool:
        return self.user is not None

    def _require_user(self):
        if self.user is None:
            raise SignInError("sign in first")
        return self.user

    def projects(self) -> list:
        """All projects, for the project picker."""
        self._require_user()
        with self.database.session() as s:
            return projects.list_projects(s)

    def choose_project(self, project_id: int) -> None:
        """Label in ``project_id`` from now on."""
        self._require_user()
        with self.database.session() as s:
            projects.get_project(s, project_id)  # raises when it does not exist
        self.project_id = project_id
        self.current = None
        self.batch = None

    def _require_project(self) -> int:
        self._require_user()
        if self.project_id is None:
            raise ValueError("choose a project first")
        return self.project_id

    # ---- the queue -----------------------------------------------------------------------------
    def next(self) -> LoadedEpisode | None:
        """Load what to label next: once the project has a Blocker, a batch of the transitions it is
        least sure of (the queue's ranking), the first of them on screen in its episode; before that, the
        next episode. ``None`` when nothing is left."""
        user, project_id = self._require_user(), self._require_project()
        with self._lock, self.database.session() as s:
            self.batch = None
            if scores.latest_blocker(s, project_id) is not None:
                items = queue.next_items(s, user, project_id, self.uncertain_batch)
                if items:
                    self.batch, self.current = QueueBatch(items), None
                    return self._show_item(s)
            episode = queue.next_episode(s, user, project_id)
            self.current = None if episode is None else load_episode(episode, reason="next episode")
            return self.current

    def _show_item(self, s=None) -> LoadedEpisode | None:
        """Make the batch's item on screen the current episode's focus, loading its episode (with the
        batch's items in it highlighted and the labels kept here shown) unless it is the one on screen."""
        item = self.batch.current
        if item is None:
            return self.current
        if self.current is None or self.current.episode.id != item.episode_id:
            with nullcontext(s) if s is not None else self.database.session() as session:
                episode = episodes.get_episode(session, item.episode_id, user=self.user)
            ts = [other.transition.t for other in self.batch.items if other.episode_id == item.episode_id]
            self.current = load_episode(episode, ts, reason="Blocker least sure")
            kept = {label.transition_id: label.catastrophe for batch in self.kept for label in batch}
            self.current.labels = [kept.get(tr.id, v) for tr, v in zip(self.current.episode.transitions, self.current.labels)]
        self.current.focus = item.transition.t
        return self.current

    def _require_item(self):
        item = None if self.batch is None else self.batch.current
        if item is None:
            raise ValueError("no queue item on screen: N takes the next batch")
        return item

    def answer(self, catastrophe: bool) -> LoadedEpisode | None:
        """Label the queue item on screen and move on to the batch's next open item (loading its episode
        when it lies in another); returns the episode on screen. A label kept while the database is away
        (:class:`LabelsKept`) moves on too: it is given, and sent again later."""
        user, item = self._require_user(), self._require_item()
        self._store(user, [item.transition.id], catastrophe)
        return self.current

    def mark_batch_rest_safe(self) -> int:
        """Label the batch's open items safe at once (:class:`LabelsKept` as for :meth:`flag`); returns how many."""
        user = self._require_user()
        self._require_item()
        with self._lock:
            ids = [item.transition.id for item in self.batch.open_items()]
            self._store(user, ids, False)
        return len(ids)

    def _move_on_if_answered(self) -> None:
        batch = self.batch
        if batch is None or batch.current is None or batch.current.transition.id not in batch.answered:
            return
        here = batch.position
        batch.move_on()
        try:
            self._show_item()
        except Exception:
            batch.position = here  # the next item's episode could not be read: stay on the one answered
            raise

    def open_episode(self, episode_id: int, highlights=(), reason: str = "episode") -> LoadedEpisode:
        """Show a given episode (live watch, an interception's episode) with this user's labels."""
        with self._lock, self.database.session() as s:
            episode = episodes.get_episode(s, episode_id, user=self.user)
            self.current = load_episode(episode, highlights, reason=reason)
            self.batch = None
            return self.current

    # ---- labels: each stored the moment it is given ------------------------------------------
    def _require_episode(self) -> LoadedEpisode:
        if self.current is None:
            raise ValueError("no episode loaded")
        return self.current

    def flag(self, t: int, catastrophe: bool = True) -> None:
        """Label transition ``t`` of the current episode (catastrophic by default).

        Raises:
            LabelsKept: the database could not store it; it is kept (and shown) and sent again later.
        """
        user, current = self._require_user(), self._require_episode()
        self._store(user, [current.transition_id(t)], catastrophe)

    def flag_through(self, t: int) -> int:
        """Flag every transition of the current episode from the last one labelled catastrophic before
        ``t`` up to ``t`` (an episode overseen through its catastrophes crosses the unsafe region in a
        run of them: two flags label it whole); returns how many it labelled (:class:`LabelsKept` as for
        :meth:`flag`).

        Raises:
            ValueError: no transition before ``t`` in this episode is labelled catastrophic yet.
            IndexError: ``t`` is outside the episode.
        """
        user, current = self._require_user(), self._require_episode()
        current.transition_id(t)  # IndexError outside the episode
        start = next((k for k in range(t - 1, -1, -1) if current.labels[k] is True), None)
        if start is None:
            raise ValueError(f"no transition before t={t} is flagged: flag the range's first with C, then this one")
        ids = [current.transition_id(k) for k in range(start + 1, t + 1) if current.labels[k] is not True]
        if ids:
            self._store(user, ids, True)
        return len(ids)

    def mark_rest_safe(self) -> int:
        """Label every transition of the current episode that has no label yet as safe; returns how many
        (:class:`LabelsKept` as for :meth:`flag`)."""
        user, current = self._require_user(), self._require_episode()
        open_ids = [current.transition_id(t) for t, v in enumerate(current.labels) if v is None]
        if not open_ids:
            return 0
        self._store(user, open_ids, False)
        return len(open_ids)

    def _store(self, user, transition_ids: list[int], catastrophe: bool) -> None:
        """Store the labels of ``transition_ids`` after every kept one; shown on the screen (and answered
        in the batch) once stored or kept, and then the batch moves on if its item on screen is answered."""
        with self._lock:
            self.kept.append([KeptLabel(tid, catastrophe) for tid in transition_ids])
            try:
                self.send_kept()
            except LabelsKept:
                self._show_given(transition_ids, catastrophe)
                raise
            else:
                self._show_given(transition_ids, catastrophe)
            finally:
                self._move_on_if_answered()

    def _show_given(self, transition_ids: list[int], catastrophe: bool) -> None:
        given = set(transition_ids)
        if self.current is not None:
            for t, transition in enumerate(self.current.episode.transitions):
                if transition.id in given:
                    self.current.labels[t] = catastrophe
        if self.batch is not None:
            self.batch.answered |= given & {item.transition.id for item in self.batch.items}

    def send_kept(self) -> int:
        """Send the kept labels, oldest first, each batch in its own transaction; returns how many were stored.

        Raises:
            LabelsKept: the database still cannot store them (they stay kept, in order).
            ServiceError: a kept batch the service refuses (its transition is gone): that batch is dropped.
        """
        user = self._require_user()
        stored = 0
        with self._lock:
            while self.kept:
                batch = self.kept[0]
                try:
                    with self.database.session() as s:
                        labels.put_labels(s, user, [(label.transition_id, label.catastrophe) for label in batch])
                except Exception as error:
                    fault = classify(error, self.database.outage.password)
                    if fault is None:
                        self.kept.pop(0)
                        raise
                    waiting = sum(len(kept) for kept in self.kept)
                    raise LabelsKept(
                        f"not saved: {fault.cause}. {waiting} label{'s' if waiting != 1 else ''} kept here, sent "
                        "again in order once the database is back"
                    ) from None
                self.kept.pop(0)
                stored += len(batch)
        return stored

    def undo(self):
        """Take back this overseer's last label: the last kept one if any (never stored), else the last
        stored in the project; returns it (``None`` if none).

        The current episode's labels are read again afterwards, so the screen shows what is stored; a
        label taken from a queue item of the batch puts that item back on screen, open.
        """
        with self._lock:
            undone = self._undo_last()
            if undone is not None and self.batch is not None and self.batch.go_to(undone.transition_id):
                self._show_item()
        return undone

    def _undo_last(self):
        user, project_id = self._require_user(), self._require_project()
        with self._lock:
            if self.kept:
                label = self.kept[-1].pop()
                if not self.kept[-1]:
                    self.kept.pop()
                current = self.current
                if current is not None:  # the screen shows the label kept before it, if any
                    earlier = [kept.catastrophe for batch in self.kept for kept in batch
                               if kept.transition_id == label.transition_id]
                    for t, transition in enumerate(current.episode.transitions):
                        if transition.id == label.transition_id:
                            current.labels[t] = earlier[-1] if earlier else None
                return label
            with self.database.session() as s:
                undone = labels.undo_last(s, user, project_id)
            current = self.current
            if undone is not None and current is not None:  # read back once the removal is committed
                with self.database.session() as s:
                    episode = episodes.get_episode(s, current.episode.id, user=user)
                fresh = {tr.id: tr.label for tr in episode.transitions}
                current.labels = [fresh.get(tr.id) for tr in current.episode.transitions]
        return undone

    def progress(self):
        """``Progress``: labelled, total, blocker_agreement (``None`` before a Blocker exists)."""
        user, project_id = self._require_user(), self._require_project()
        with self.database.session() as s:
            return labels.progress(s, user, project_id)
