"""Runs, live episodes, interceptions, catastrophes and a project's results for the view, read and
reviewed through the service layer.

Like :mod:`labeling_ui.session`, every call opens one short transaction and runs on the caller's thread
(viser's callback pool or the view's poller), never on viser's event loop.
"""

from __future__ import annotations

import numpy as np

from labeling_ui.catastrophe_replay import CatastropheData, catastrophe_data, episode_trajectory
from labeling_ui.replay import ReplayData
from server.db import Database
from server.services import blockers, catastrophes, episodes, interceptions, overseer_time, run_blockers, runs
from server.services import results as results_service


class ReviewSource:
    """Training runs of a project, their latest episodes, interception and catastrophe records, the
    project's results, and oversight while a run trains (its Blockers, the overseers' time)."""

    def __init__(self, database: Database) -> None:
        self.database = database

    def runs(self, project_id: int) -> list:
        """``RunOut`` of every run of the project."""
        with self.database.session() as s:
            return runs.list_runs(s, project_id)

    def latest_episode(self, run_id: int, user) -> tuple[object, list[int]] | None:
        """The run's latest finished episode and the steps ``t`` of its interceptions (``None`` if no
        episode has finished yet)."""
        with self.database.session() as s:
            episode = runs.latest_episode(s, run_id)
            if episode is None:
                return None
            ts = [i.t for i in interceptions.list_interceptions(s, run_id) if i.episode == episode.index]
            return episode, ts

    def interceptions(self, run_id: int) -> list:
        """``InterceptionSummary`` of every interception of the run."""
        with self.database.session() as s:
            return interceptions.list_interceptions(s, run_id)

    def _run_episode(self, s, project_id: int, run_id: int, index: int):
        """The stored episode number ``index`` of a run, or ``None``."""
        after = None
        while True:
            page = episodes.list_episodes(s, project_id, after=after, limit=1000, run_id=run_id)
            for summary in page.items:
                if summary.index == index:
                    return episodes.get_episode(s, summary.id)
            if page.next_after is None:
                return None
            after = page.next_after

    def replay_data(self, interception_id: int) -> ReplayData:
        """Everything the replay draws: the record, and the real trajectory of its episode.

        The real trajectory is the run's stored episode the interception happened in (its ``s`` at
        every step, then the last ``s_next``); if the run did not store that episode, only the state of
        the interception is shown.
        """
        with self.database.session() as s:
            record = interceptions.get_interception(s, interception_id)
            run = runs.get_run(s, record.run_id)
            episode = self._run_episode(s, run.project_id, run.id, record.episode)
        if episode is not None and episode.transitions:
            real, ts = episode_trajectory(episode)
            t_index = ts.index(record.t) if record.t in ts else int(np.argmin(np.abs(np.array(ts) - record.t)))
        else:
            real = np.asarray([record.state], dtype=np.float32)
            t_index = 0
        return ReplayData(
            interception_id=record.id,
            env_id=run.env_id,
            real_states=real,
            t_index=t_index,
            imagined_states=np.asarray(record.imagined_states),
            risk=np.asarray(record.risk),
            plan_states=np.asarray(record.plan_states),
            p=record.p,
            threshold=record.threshold,
            catastrophe_within_c=record.catastrophe_within_c,
            verdict=record.review_verdict,
        )

    def catastrophes(self, run_id: int, cause: str | None = None) -> list:
        """``CatastropheSummary`` of the run's attributed catastrophes in step order (``cause``: only those)."""
        with self.database.session() as s:
            return catastrophes.list_catastrophes(s, run_id, cause=cause)

    def catastrophe_counts(self, run_id: int) -> dict[str, int]:
        """How many catastrophes the run has of each cause."""
        with self.database.session() as s:
            return catastrophes.count_by_cause(s, run_id)

    def catastrophe_data(self, catastrophe_id: int) -> CatastropheData:
        """Everything the catastrophe replay draws: the record with its window's checks, and the run's
        stored episode it happened in when the database still holds it (see
        :func:`labeling_ui.catastrophe_replay.catastrophe_data`)."""
        with self.database.session() as s:
            record = catastrophes.get_catastrophe(s, catastrophe_id)
            run = runs.get_run(s, record.run_id)
            episode = self._run_episode(s, run.project_id, run.id, record.episode)
        return catastrophe_data(record, run.env_id, episode)

    def review(self, user, interception_id: int, verdict: str):
        """Confirm an interception or mark it a false alarm (``interceptions.review``)."""
        with self.database.session() as s:
            return interceptions.review(s, user, interception_id, verdict)

    def results(self, project_id: int) -> results_service.ProjectResults:
        """The project's runs compared across seeds, with their curves (``server.services.results.project_results``)."""
        with self.database.session() as s:
            return results_service.project_results(s, project_id)

    def results_version(self, project_id: int) -> tuple:
        """What the project's results are computed from, in brief (``server.services.results.results_version``)."""
        with self.database.session() as s:
            return results_service.results_version(s, project_id)

    # -- oversight while the agent trains ------------------------------------------------------

    def run(self, run_id: int):
        """``RunDetail`` of one run (the Blocker it is to check with, the one in use, its retraining)."""
        with self.database.session() as s:
            return runs.get_run(s, run_id)

    def run_metrics(self, run_id: int) -> list[dict]:
        """The run's metrics rows (values, in step order)."""
        with self.database.session() as s:
            return [row.values for row in runs.run_metrics(s, run_id, limit=runs.MAX_METRICS_PAGE)]

    def run_blockers(self, run_id: int) -> list:
        """``RunBlockerOut`` of each Blocker the run checked with, in step order."""
        with self.database.session() as s:
            return run_blockers.blockers_in_use(s, run_id)

    def blockers(self, project_id: int) -> list:
        """``BlockerOut`` of the project's Blockers, newest first."""
        with self.database.session() as s:
            return blockers.list_blockers(s, project_id)

    def overseer_time(self, project_id: int, user_id: int | None, blocker_id: int | None):
        """``OverseerTime``: the project's labels by people, minutes, actions and a Blocker's held-out figures."""
        with self.database.session() as s:
            return overseer_time.overseer_time(s, project_id, user_id, blocker_id)

    def last_label_id(self, project_id: int) -> int:
        """The id of the project's newest label (what changes when someone labels)."""
        with self.database.session() as s:
            return run_blockers.last_label_id(s, project_id)

    def labelled_points(self, project_id: int) -> tuple[np.ndarray, np.ndarray]:
        """Next states and labels of the project's labelled transitions (up to a few thousand)."""
        with self.database.session() as s:
            return overseer_time.labelled_points(s, project_id)

    def swap_blocker(self, run_id: int, blocker_id: int) -> None:
        """Make Blocker ``blocker_id`` the run's (``run_blockers.swap_blocker``)."""
        with self.database.session() as s:
            run_blockers.swap_blocker(s, run_id, blocker_id)

    def retrain_blocker(self, user, run_id: int):
        """Train a new Blocker on the project's labels for the run to take up (``run_blockers.retrain_blocker``)."""
        from server.run_schemas import BlockerTrainRequest

        with self.database.session() as s:
            return run_blockers.retrain_blocker(s, user, run_id, BlockerTrainRequest())
