"""The Oversight tab of one client: oversight while the agent trains (DESIGN.md; issue 37).

It shows the overseer what their time has bought: the project's labels by people and their minutes at
the paper's 0.1 s a label (``C = t_human x N_all``), their actions, the Blocker's recall and false alarms on
held-out labels, and on the PuckWorlds the Blocker's risk over the plane with the labelled points on it
(the paper's Figure 12, :mod:`labeling_ui.blocker_map`). For the chosen mbhi or hirl run it shows the
Blocker it checks with and its curves with the steps where it took up a new one, and two buttons: check
with the chosen Blocker from the run's next step on, or train a new Blocker on the labels as a job, which
the run takes up when it succeeds (``server.services.run_blockers``; researchers and admins, as over REST).

The view's poller calls :meth:`OversightTab.poll`, which redraws only when what it shows has changed (new
labels, a new Blocker, a run that took one up, new episodes); the risk map is computed once per Blocker.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np
import plotly.graph_objects as go
import viser

from core.config import SAFE_ALGOS
from labeling_ui.blocker_map import PUCKWORLDS, plane_risk, risk_map_figure, run_curves_figure
from labeling_ui.choice import chosen_id
from labeling_ui.sources import ReviewSource

STEERING_ROLES = ("researcher", "admin")
NO_RUNS = "(no mbhi or hirl runs)"
NO_BLOCKERS = "(no Blockers)"


def _percent(value: float | None) -> str:
    return "–" if value is None else f"{100 * value:.1f}%"


class OversightTab:
    """The tab's widgets; build it inside the tab (``with tabs.add_tab(...)``).

    Args:
        gui: the client's GUI.
        reviews: where runs, Blockers and labels are read and the swaps asked for.
        guarded: runs a GUI action and tells the client about a bad input (the client view's).
        user: the signed-in user (``UserOut``).
        notify: tells the client something (the client view's).
    """

    def __init__(
        self, gui: viser.GuiApi, reviews: ReviewSource, guarded: Callable[..., None], user, notify: Callable[..., None]
    ) -> None:
        self.reviews = reviews
        self.user = user
        self.notify = notify
        self.project_id: int | None = None
        self.env_id: str | None = None
        self.run_ids: list[int] = []
        self.blocker_ids: list[int] = []
        self.version: tuple | None = None
        self.redraws = 0
        self._risk: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # by Blocker id: its plane risk
        self._map_key: tuple | None = None
        self._lock = threading.Lock()
        self.time_text = gui.add_markdown("")
        self.run_dropdown = gui.add_dropdown("Run", (NO_RUNS,))
        self.run_dropdown.on_update(lambda _: guarded(self.refresh))
        self.run_text = gui.add_markdown("")
        self.blocker_dropdown = gui.add_dropdown("Blocker", (NO_BLOCKERS,))
        self.swap_button = gui.add_button("Check with this Blocker", icon=viser.Icon.REPLACE)
        self.swap_button.on_click(lambda _: guarded(self.swap))
        self.retrain_button = gui.add_button("Train a new Blocker on the labels", icon=viser.Icon.BRAIN)
        self.retrain_button.on_click(lambda _: guarded(self.retrain))
        self.curves_plot = gui.add_plotly(go.Figure(), aspect=0.6, visible=False)
        self.map_plot = gui.add_plotly(go.Figure(), aspect=1.0, visible=False)

    # ---- what is shown -------------------------------------------------------------------------
    def show_project(self, project_id: int, env_id: str) -> None:
        """Show ``project_id`` (an ``env_id`` project): its overseers' time and Blockers."""
        with self._lock:
            self.project_id, self.env_id, self.version = project_id, env_id, None
        self.refresh()

    def set_runs(self, runs: list) -> None:
        """The project's runs (``RunOut``); the mbhi and hirl ones are listed, keeping the chosen one."""
        chosen = self._run()
        safe = [r for r in runs if r.algo in SAFE_ALGOS]
        self.run_ids = [r.id for r in safe]
        options = tuple(f"run {r.id} ({r.algo}, {r.status})" for r in safe) or (NO_RUNS,)
        self.run_dropdown.options = options
        if chosen in self.run_ids:
            self.run_dropdown.value = options[self.run_ids.index(chosen)]
        self.refresh()

    def _run(self) -> int | None:
        return chosen_id(self.run_dropdown, self.run_ids)

    def _blocker(self) -> int:
        blocker_id = chosen_id(self.blocker_dropdown, self.blocker_ids)
        if blocker_id is None:
            raise ValueError("no Blocker chosen: train one first")
        return blocker_id

    def poll(self) -> None:
        """Redraw if the labels, the Blockers or the chosen run changed (the view's poller calls this)."""
        if self.project_id is not None and self._version() != self.version:
            self.refresh()

    def _version(self) -> tuple:
        """What the tab is drawn from, in brief: the newest label, the Blockers, the chosen run's state."""
        run_id = self._run()
        in_use = () if run_id is None else tuple((b.run_step, b.blocker_id) for b in self.reviews.run_blockers(run_id))
        run = None if run_id is None else self.reviews.run(run_id)
        blockers = tuple(b.id for b in self.reviews.blockers(self.project_id))
        state = None if run is None else (run.blocker_id, run.retrain_job_id, run.n_metrics, run.status)
        return self.reviews.last_label_id(self.project_id), blockers, run_id, in_use, state

    def refresh(self) -> None:
        """Draw the tab for the chosen project and run."""
        with self._lock:
            if self.project_id is None:
                return
            self.version = self._version()
            self.redraws += 1
            run_id = self._run()
            blockers = self.reviews.blockers(self.project_id)
            self.blocker_ids = [b.id for b in blockers]
            chosen = self.blocker_dropdown.value
            self.blocker_dropdown.options = tuple(self._blocker_name(b) for b in blockers) or (NO_BLOCKERS,)
            if chosen in self.blocker_dropdown.options:
                self.blocker_dropdown.value = chosen
            run = None if run_id is None else self.reviews.run(run_id)
            in_use = run.blocker_in_use if run is not None else None
            shown = in_use.blocker_id if in_use is not None else (blockers[0].id if blockers else None)
            time = self.reviews.overseer_time(self.project_id, self.user.id, shown)
            self.time_text.content = self._time_line(time)
            self.run_text.content = self._run_line(run)
            self._draw_curves(run)
            self._draw_map(next((b for b in blockers if b.id == shown), None), time.labels)

    @staticmethod
    def _blocker_name(blocker) -> str:
        metrics = blocker.metrics or {}
        return (f"v{blocker.version} (#{blocker.id}): recall {_percent(metrics.get('operating_recall'))}, "
                f"false alarms {_percent(metrics.get('operating_false_alarm_rate'))}")

    @staticmethod
    def _time_line(time) -> str:
        lines = [
            f"**Your time so far:** {time.your_labels} labels, {time.your_actions} actions. "
            f"**All overseers:** {time.labels} labels = **{time.minutes:.1f} min** at 0.1 s a label "
            f"(C = t_human × N_all), {time.actions} actions."
        ]
        if time.blocker_version is None:
            lines.append("No Blocker yet: label catastrophes and safe transitions, then train one.")
        else:
            held_out = "" if time.n_test is None else f" on {time.n_test} held-out labels ({time.n_test_positive} catastrophes)"
            threshold = "" if time.threshold is None else f" at {time.threshold:g}"
            lines.append(
                f"**Blocker v{time.blocker_version}:** recall {_percent(time.recall)}, false alarms "
                f"{_percent(time.false_alarm_rate)}{threshold}{held_out}."
            )
        return "\n\n".join(lines)

    @staticmethod
    def _run_line(run) -> str:
        if run is None:
            return "Choose an mbhi or hirl run to give it a new Blocker while it trains."
        in_use = run.blocker_in_use
        now = "not started" if in_use is None else f"checks with **v{in_use.blocker_version}** since step {in_use.run_step}"
        pending = "" if in_use is None or in_use.blocker_id == run.blocker_id else f"; takes up Blocker #{run.blocker_id} at its next check"
        training = "" if run.retrain_job_id is None else f"; waiting for Blocker training job {run.retrain_job_id}"
        every = "" if run.retrain_every_labels is None else f"; retrains every {run.retrain_every_labels} new labels"
        return f"Run {run.id} ({run.status}) {now}{pending}{training}{every}."

    def _draw_curves(self, run) -> None:
        rows = [] if run is None else self.reviews.run_metrics(run.id)
        if not rows:
            self.curves_plot.visible = False
            return
        switches = [(b.run_step, f"v{b.blocker_version}") for b in self.reviews.run_blockers(run.id) if b.run_step > 0]
        self.curves_plot.figure = run_curves_figure(rows, switches, f"run {run.id}: dotted lines, a new Blocker")
        self.curves_plot.visible = True

    def _draw_map(self, blocker, n_labels: int) -> None:
        """Figure 12 for the Blocker shown, again only when it or the labels changed (PuckWorlds only)."""
        if self.env_id not in PUCKWORLDS or blocker is None:
            self.map_plot.visible = False
            return
        key = (blocker.id, n_labels)
        if key == self._map_key:
            return
        if blocker.id not in self._risk:
            from core.models.blocker import BlockerEnsemble

            self._risk[blocker.id] = plane_risk(BlockerEnsemble.load(blocker.path))
        grid, p = self._risk[blocker.id]
        states, c = self.reviews.labelled_points(self.project_id)
        self.map_plot.figure = risk_map_figure(
            grid, p, states, c, _obstacle(self.env_id), f"Blocker v{blocker.version}: P(catastrophe) of a puck at rest",
        )
        self.map_plot.visible = True
        self._map_key = key

    # ---- actions -----------------------------------------------------------------------------------
    def _steering_run(self) -> int:
        if self.user.role not in STEERING_ROLES:
            raise PermissionError(f"role {self.user.role!r} may not give a run a Blocker (needs researcher or admin)")
        run_id = self._run()
        if run_id is None:
            raise ValueError("no mbhi or hirl run chosen")
        return run_id

    def swap(self) -> None:
        """The chosen run checks with the chosen Blocker from its next step on."""
        run_id, blocker_id = self._steering_run(), self._blocker()
        self.reviews.swap_blocker(run_id, blocker_id)
        self.notify("Blocker swapped", f"Run {run_id} checks with Blocker #{blocker_id} from its next step on.", "green")
        self.refresh()

    def retrain(self) -> None:
        """Train a new Blocker on the project's labels; the chosen run takes it up when it is trained."""
        run_id = self._steering_run()
        job = self.reviews.retrain_blocker(self.user, run_id)
        self.notify("Training a new Blocker", f"Job {job.id}; run {run_id} takes it up when it is trained.", "green")
        self.refresh()


def _obstacle(env_id: str) -> tuple[np.ndarray, np.ndarray]:
    """The PuckWorld obstacle's corners (``envs.puckworld``)."""
    import gymnasium as gym

    import envs

    envs.register_envs()
    env = gym.make(env_id).unwrapped
    try:
        return env.obstacle_center - env.obstacle_half_size, env.obstacle_center + env.obstacle_half_size
    finally:
        env.close()
