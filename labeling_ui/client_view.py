"""One browser tab of the oversight view: its own GUI, scene, playback and overseer session.

viser calls the sync callbacks below on its thread pool; each one is short and hands the work to the
overseer session (``labeling_ui.session``, which calls the service layer) or to the stage. The view's
ticker thread calls :meth:`ClientView.tick` to advance playback, and its poller thread calls
:meth:`ClientView.poll_live` for the live watch, :meth:`ClientView.poll_catastrophes` for the
Catastrophes tab (:mod:`labeling_ui.catastrophe_tab`), :meth:`ClientView.poll_results` for the Results
tab (:mod:`labeling_ui.results_tab`) and :meth:`ClientView.poll_oversight` for the Oversight tab
(:mod:`labeling_ui.oversight_tab`).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np
import plotly.graph_objects as go
import viser

from labeling_ui import timeline
from labeling_ui.catastrophe_replay import CatastropheScene
from labeling_ui.catastrophe_tab import CatastropheTab
from labeling_ui.playback import SPEEDS, Playback
from labeling_ui.replay import Recorder, ReplayData, ReplayScene, TrajectoryReplay, risk_figure
from labeling_ui.oversight_tab import OversightTab
from labeling_ui.results_tab import ResultsTab
from labeling_ui.session import LabelsKept, LoadedEpisode, OverseerSession, SignInError
from labeling_ui.sources import ReviewSource
from labeling_ui.stage import Stage
from server.db_outage import classify
from server.errors import ServiceError
from server.services import users

# Hotkeys: none of viser's own (W A S D Q E and the arrows move the camera, Ctrl+Shift+P opens the
# command palette). K / J / L are the video players' play-pause / back / forward. X C V B lie side by
# side: on a queue item X answers safe and C catastrophic, each going on to the batch's next item.
HOTKEYS: dict[str, tuple[str, str]] = {
    "flag": ("C", "Flag the current transition as catastrophic (on a queue item: and go to the next)"),
    "flag_through": ("R", "Flag every transition from the last one flagged up to the current one"),
    "safe_next": ("X", "Queue item safe, go to the next"),
    "rest_safe": ("V", "Mark the rest of the episode safe"),
    "batch_safe": ("B", "Mark the batch's remaining queue items safe"),
    "undo": ("U", "Undo the last label (on the queue: back to its item)"),
    "next": ("N", "Next episode, or the queue's next batch"),
    "play": ("K", "Play / pause"),
    "back": ("J", "Step back one transition"),
    "forward": ("L", "Step forward one transition"),
}


TIMELINE_PERIOD_S = 0.25
"""While playing, the slider and the timeline strip are updated at most this often."""


def _speed_label(speed: float) -> str:
    return f"{speed:g}x"


class ClientView:
    """Everything one client sees and does.

    Args:
        client: the viser client.
        session: this overseer's session (sign-in, queue, labels).
        reviews: runs, live episodes and interceptions, through the service layer.
        recorder: where standalone HTML replays are recorded.
    """

    def __init__(
        self,
        client: viser.ClientHandle,
        session: OverseerSession,
        reviews: ReviewSource,
        recorder: Recorder,
    ) -> None:
        self.client = client
        self.session = session
        self.reviews = reviews
        self.recorder = recorder
        self.playback = Playback(1)
        self.stage: Stage | None = None
        self.replay: TrajectoryReplay | None = None
        self.catastrophe_tab: CatastropheTab | None = None
        self.results_tab: ResultsTab | None = None
        self.oversight_tab: OversightTab | None = None
        self.mode = "idle"  # "label" | "live" | "replay"
        self.live_run_id: int | None = None
        self.live_episode_id: int | None = None
        self.run_ids: list[int] = []
        self.runs_listed: list[tuple[int, str]] = []  # (id, status) of the runs the tabs list
        self.interception_ids: list[int] = []
        self._lock = threading.RLock()
        self._last_timeline: str = ""
        self._timeline_at = 0.0
        self.commands: dict[str, viser.GuiCommandHandle] = {}
        self._build_sign_in()

    # ---- GUI ------------------------------------------------------------------------------------
    def _build_sign_in(self) -> None:
        gui = self.client.gui
        self.sign_in_folder = gui.add_folder("Sign in")
        with self.sign_in_folder:
            self.token_input = gui.add_text("Token", initial_value="", hint="your API token")
            self.sign_in_button = gui.add_button("Sign in", icon=viser.Icon.LOGIN)
            self.sign_in_status = gui.add_markdown(
                "Paste the token an admin gave you (a whole token signs you in at once): "
                "`mbhi user add NAME --role overseer` prints one, "
                "and `mbhi serve --demo` prints a demo overseer's and a demo researcher's in its terminal."
            )
        self.sign_in_button.on_click(lambda _: self._guarded(self._sign_in))
        # viser's text field sends each change and no Enter key: a whole token pasted (or typed) signs in
        self.token_input.on_update(lambda _: self._guarded(self._sign_in_if_whole_token))

    def _build_main(self) -> None:
        gui = self.client.gui
        user = self.session.user
        self._register_hotkeys()
        self.header = gui.add_markdown(f"**{user.name}** ({user.role})")
        project_list = self.session.projects()
        self.project_options = {f"{p.id}: {p.name}": p.id for p in project_list} or {"(no projects)": -1}
        self.project_envs = {p.id: p.env_id for p in project_list}
        self.project_dropdown = gui.add_dropdown("Project", tuple(self.project_options))
        self.project_dropdown.on_update(lambda e: self._guarded(self._choose_project, e))

        with gui.add_folder("Playback"):
            self.title = gui.add_markdown("No episode loaded.")
            self.timeline = gui.add_html(timeline.render([], 0))
            self.slider = gui.add_slider("t", min=0, max=1, step=1, initial_value=0, disabled=True)
            self.slider.on_update(self._on_scrub)
            self.play_button = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY)
            self.play_button.on_click(lambda _: self._guarded(self._toggle_play))
            self.step_buttons = gui.add_button_group("Step", ("-1", "+1"))
            self.step_buttons.on_click(lambda e: self._guarded(self._step, 1 if e.target.value == "+1" else -1))
            self.speed_dropdown = gui.add_dropdown(
                "Speed", tuple(_speed_label(s) for s in SPEEDS), initial_value=_speed_label(1.0)
            )
            self.speed_dropdown.on_update(self._on_speed)
            self.loop_checkbox = gui.add_checkbox("Loop", initial_value=False)
            self.loop_checkbox.on_update(lambda e: self.playback.set_loop(e.target.value))

        tabs = gui.add_tab_group()
        with tabs.add_tab("Label", viser.Icon.TAG):
            self.flag_button = gui.add_button("Catastrophe [C]", color="red", icon=viser.Icon.ALERT_TRIANGLE)
            self.flag_button.on_click(lambda _: self._guarded(self.flag_current))
            self.safe_next_button = gui.add_button("Safe, next item [X]", color="green", icon=viser.Icon.CHECK, visible=False)
            self.safe_next_button.on_click(lambda _: self._guarded(self.answer_queue_item, False))
            self.safe_button = gui.add_button("Rest safe [V]", color="green", icon=viser.Icon.CHECK)
            self.safe_button.on_click(lambda _: self._guarded(self.mark_rest_safe))
            self.batch_safe_button = gui.add_button(
                "Rest of batch safe [B]", color="green", icon=viser.Icon.CHECKS, visible=False
            )
            self.batch_safe_button.on_click(lambda _: self._guarded(self.mark_batch_safe))
            self.undo_button = gui.add_button("Undo [U]", icon=viser.Icon.ARROW_BACK_UP)
            self.undo_button.on_click(lambda _: self._guarded(self.undo))
            self.next_button = gui.add_button("Next episode [N]", icon=viser.Icon.PLAYER_TRACK_NEXT)
            self.next_button.on_click(lambda _: self._guarded(self.next_episode))
            self.progress_bar = gui.add_progress_bar(0.0, color="blue")
            self.progress_text = gui.add_markdown("")
            keys = "\n".join(f"| `{k}` | {d} |" for k, d in HOTKEYS.values())
            gui.add_markdown(f"| key | action |\n|---|---|\n{keys}\n\nClick the 3D view first so it has focus.")
        with tabs.add_tab("Live", viser.Icon.ACTIVITY):
            self.live_run_dropdown = gui.add_dropdown("Run", ("(no runs)",))
            self.live_checkbox = gui.add_checkbox("Watch latest episode", initial_value=False)
            self.live_checkbox.on_update(lambda e: self._guarded(self._toggle_live, e))
            self.live_status = gui.add_markdown("Interceptions are marked orange on the timeline.")
        with tabs.add_tab("Interceptions", viser.Icon.SHIELD):
            self.review_run_dropdown = gui.add_dropdown("Run", ("(no runs)",))
            self.review_run_dropdown.on_update(lambda _: self._guarded(self._refresh_interceptions))
            self.runs_hint = gui.add_markdown("")
            self.interception_dropdown = gui.add_dropdown("Interception", ("(none)",))
            self.open_button = gui.add_button("Open replay", icon=viser.Icon.PLAYER_PLAY)
            self.open_button.on_click(lambda _: self._guarded(self._open_selected_interception))
            self.replay_text = gui.add_markdown("")
            self.risk_plot = gui.add_plotly(risk_figure_placeholder(), aspect=0.55, visible=False)
            self.confirm_button = gui.add_button("Confirm", color="red", icon=viser.Icon.CHECK, visible=False)
            self.confirm_button.on_click(lambda _: self._guarded(self.review, "confirmed"))
            self.false_alarm_button = gui.add_button(
                "False alarm", color="green", icon=viser.Icon.X, visible=False
            )
            self.false_alarm_button.on_click(lambda _: self._guarded(self.review, "false_alarm"))
            self.download_button = gui.add_button("Download replay (HTML)", icon=viser.Icon.DOWNLOAD, visible=False)
            self.download_button.on_click(lambda _: self._guarded(self.download_replay))
        with tabs.add_tab("Catastrophes", viser.Icon.SHIELD_X):
            self.catastrophe_tab = CatastropheTab(
                gui, self.reviews, self.open_catastrophe, self._guarded, self.download_replay,
                risk_figure_placeholder(),
            )
        with tabs.add_tab("Results", viser.Icon.CHART_LINE):
            self.results_tab = ResultsTab(gui, self.reviews, self._where_runs_are)
        with tabs.add_tab("Oversight", viser.Icon.USER_CHECK):
            self.oversight_tab = OversightTab(gui, self.reviews, self._guarded, user, self.notify)

    def _register_hotkeys(self) -> None:
        """The keyboard commands, registered before the panel so that they are live once it shows."""
        gui = self.client.gui
        actions: dict[str, Callable[[], object]] = {
            "flag": self.flag_current,
            "flag_through": self.flag_through_current,
            "safe_next": lambda: self.answer_queue_item(False),
            "rest_safe": self.mark_rest_safe,
            "batch_safe": self.mark_batch_safe,
            "undo": self.undo,
            "next": self.next_episode,
            "play": self._toggle_play,
            "back": lambda: self._step(-1),
            "forward": lambda: self._step(1),
        }
        for name, (key, description) in HOTKEYS.items():
            command = gui.add_command(description, hotkey=key)
            command.on_trigger(lambda _e, act=actions[name]: self._guarded(act))
            self.commands[name] = command

    # ---- helpers --------------------------------------------------------------------------------
    def _guarded(self, fn: Callable, *args) -> None:
        """Run a GUI action; tell this client about a bad input, or a database that is away, instead of
        failing silently."""
        try:
            fn(*args)
        except LabelsKept as exc:  # shown as given, kept, sent again by the poller (resend_kept)
            self._render_timeline()
            self.notify("Label not saved", str(exc), colour="yellow")
        except (ServiceError, ValueError, LookupError, PermissionError) as exc:
            self.notify("Cannot do that", str(exc), colour="red")
        except Exception as exc:
            fault = classify(exc, self.session.database.outage.password)
            if fault is None:
                raise
            self.notify("Database unavailable", f"{fault.cause}; try again shortly", colour="yellow")

    def resend_kept(self) -> None:
        """Send the labels kept while the database was away, in order (the view's poller calls this)."""
        if not self.session.kept:
            return
        try:
            stored = self.session.send_kept()
        except LabelsKept:
            return  # still away: the next poll tries again
        self._render_timeline(force=True)
        self.refresh_progress()
        self.notify("Saved", f"{stored} kept label{'s' if stored != 1 else ''} stored", colour="green")

    def notify(self, title: str, body: str, colour: str = "blue") -> None:
        self.client.add_notification(title, body, auto_close_seconds=4.0, color=colour)

    # ---- sign-in and project --------------------------------------------------------------------
    def _sign_in(self) -> None:
        with self._lock:  # a click and a pasted token at once sign in once
            if self.session.signed_in:
                return
            try:
                self.session.sign_in(self.token_input.value)
            except SignInError as exc:
                self.sign_in_status.content = f"**{exc}**"
                raise
            self.sign_in_folder.remove()
            self._build_main()
        first = next(iter(self.project_options.values()))
        if first >= 0:
            self._choose_project_id(first)

    def _sign_in_if_whole_token(self) -> None:
        """Sign in once the token field holds a whole token (``server.services.users.TOKEN_PATTERN``);
        a part of one waits for the rest, or for the Sign in button."""
        if users.TOKEN_PATTERN.fullmatch(self.token_input.value.strip()):
            self._sign_in()

    def _choose_project(self, event) -> None:
        if event.client is None:
            return
        self._choose_project_id(self.project_options[self.project_dropdown.value])

    def _choose_project_id(self, project_id: int) -> None:
        if project_id < 0:
            return
        self.session.choose_project(project_id)
        self._set_runs(self.reviews.runs(project_id))
        self.results_tab.show_project(project_id)
        self.oversight_tab.show_project(project_id, self.project_envs[project_id])
        self.refresh_progress()
        self.next_episode()

    def _set_runs(self, runs: list) -> None:
        """List the chosen project's runs in the Live, Interceptions and Catastrophes tabs, keeping the
        run each one shows; without runs, point to the projects that have some."""
        self.runs_listed = [(r.id, r.status) for r in runs]
        dropdowns = (self.live_run_dropdown, self.review_run_dropdown)
        chosen = [(dropdown, self._selected_run_or_none(dropdown)) for dropdown in dropdowns]
        self.run_ids = [r.id for r in runs]
        options = tuple(f"run {r.id} ({r.algo}, {r.status})" for r in runs) or ("(no runs)",)
        for dropdown, run_id in chosen:
            dropdown.options = options
            if run_id in self.run_ids:
                dropdown.value = options[self.run_ids.index(run_id)]
        self.runs_hint.content = "" if runs else self._where_runs_are()
        self._refresh_interceptions()
        self.catastrophe_tab.set_runs(self.run_ids, options, no_runs=self.runs_hint.content)
        self.oversight_tab.set_runs(runs)

    def _selected_run_or_none(self, dropdown) -> int | None:
        try:
            return self._selected_run(dropdown)
        except ValueError:
            return None

    def _where_runs_are(self) -> str:
        """A pointer from a project without runs to those with some (the demo's runs are in its second project)."""
        with_runs = []
        for project in self.session.projects():
            n = len(self.reviews.runs(project.id))
            if project.id != self.session.project_id and n:
                with_runs.append(f"**{project.id}: {project.name}** ({n} run{'s' if n != 1 else ''})")
        if not with_runs:
            return "No project has a training run yet: launch one with `POST /api/projects/{id}/runs`."
        return f"This project has no training runs; runs are in {', '.join(with_runs)}: choose it under Project."

    def poll_runs(self) -> None:
        """Relist the chosen project's runs when one was added or changed status (the view's poller calls this)."""
        project_id = self.session.project_id
        if project_id is None:
            return
        runs = self.reviews.runs(project_id)
        if [(r.id, r.status) for r in runs] != self.runs_listed:
            self._set_runs(runs)

    # ---- stage and playback ---------------------------------------------------------------------
    def _clear_stage(self) -> None:
        """Take the episode or replay off the stage, and the replays' text, plots and buttons with it."""
        if self.replay is not None:
            self.replay.remove()
            self.replay = None
        elif self.stage is not None:
            self.stage.remove()
        self.stage = None
        for h in (self.risk_plot, self.confirm_button, self.false_alarm_button, self.download_button):
            h.visible = False
        self.replay_text.content = ""
        self.catastrophe_tab.hide_replay()

    def _show_episode(self, loaded: LoadedEpisode, mode: str) -> None:
        episode = loaded.episode
        s_next = np.array([tr.s_next for tr in episode.transitions], dtype=np.float32)
        first = np.asarray(episode.transitions[0].s, dtype=np.float32)
        with self._lock:
            had_stage = self.stage is not None
            self._clear_stage()
            self.stage = Stage(self.client.scene, episode.env_id, s_next, trail_start=first, playback=self.playback)
            self.mode = mode
            if not had_stage:
                self.stage.frame_camera(self.client)
            start = loaded.focus if loaded.focus is not None else loaded.highlights[0] if loaded.highlights else 0
            self.playback.seek(start)
            self.stage.show(start)
            self.slider.max = max(loaded.length - 1, 1)
            self.slider.disabled = False
            self.slider.value = start
        self._describe_episode(loaded)
        self._render_timeline(force=True)

    def _describe_episode(self, loaded: LoadedEpisode) -> None:
        """The title: the episode, and on the queue which item of the batch is on screen."""
        episode = loaded.episode
        batch = self.session.batch if self.mode == "label" else None
        if batch is None:
            where = loaded.reason
        elif batch.current is None:
            where = f"batch of {len(batch.items)} answered: **N** for the next"
        else:
            item = batch.current
            where = (
                f"{loaded.reason}: queue item **{batch.position + 1} of {len(batch.items)}** at t={item.transition.t}"
                f" ({len(batch.open_items())} open) · X safe, C catastrophe"
            )
        self.title.content = f"**Episode {episode.id}** · {episode.env_id} · {loaded.length} transitions · {where}"
        answering = batch is not None and batch.current is not None
        for button in (self.safe_next_button, self.batch_safe_button):
            if button.visible != answering:  # each change is a message to the browser
                button.visible = answering

    def _current_loaded(self) -> LoadedEpisode | None:
        return self.session.current if self.mode in ("label", "live") else None

    def _render_timeline(self, force: bool = False) -> None:
        loaded = self._current_loaded()
        frame = self.playback.frame
        if loaded is not None:
            p = [tr.blocker_p for tr in loaded.episode.transitions]
            html = timeline.render(
                loaded.labels, frame, highlights=loaded.highlights,
                blocker_p=p if any(v is not None for v in p) else None,
                highlight_name="interception" if self.mode == "live" else "least sure",
            )
        elif self.replay is not None:
            html = self.replay.timeline(frame)
        else:
            html = timeline.render([], 0)
        if force or html != self._last_timeline:
            self.timeline.content = html
            self._last_timeline = html

    def _on_scrub(self, event) -> None:
        if event.client is None or self.stage is None:
            return
        with self._lock:
            self.playback.pause()
            frame = self.playback.seek(int(self.slider.value))
            self.stage.show(frame)
        self.play_button.label = "Play"
        self._render_timeline()

    def _on_speed(self, event) -> None:
        self.playback.set_speed(float(self.speed_dropdown.value.rstrip("x")))

    def _toggle_play(self) -> None:
        if self.stage is None:
            raise ValueError("no episode loaded")
        playing = self.playback.toggle()
        self.play_button.label = "Pause" if playing else "Play"

    def _step(self, delta: int) -> None:
        if self.stage is None:
            raise ValueError("no episode loaded")
        with self._lock:
            frame = self.playback.step(delta)
            self.stage.show(frame)
            self.slider.value = frame
        self.play_button.label = "Play"
        self._render_timeline()

    def tick(self, dt: float) -> None:
        """Advance playback by ``dt`` seconds (the ticker thread calls this). The bodies move every
        frame; the slider and the timeline strip follow at most every ``TIMELINE_PERIOD_S`` while
        playing (GUI re-renders are what a software-rendered browser pays most for), exactly once paused."""
        with self._lock:
            if self.stage is None:
                return
            was_playing = self.playback.playing
            frame = self.playback.advance(dt)
            if frame == self.stage.shown_frame:
                return
            self.stage.show(frame)
            now = time.monotonic()
            if self.playback.playing and now - self._timeline_at < TIMELINE_PERIOD_S:
                return
            self._timeline_at = now
            self.slider.value = frame
        if was_playing and not self.playback.playing:
            self.play_button.label = "Play"
        self._render_timeline()

    # ---- labelling ------------------------------------------------------------------------------
    def _require_label_mode(self) -> LoadedEpisode:
        loaded = self._current_loaded()
        if loaded is None:
            raise ValueError("no episode to label is on screen")
        return loaded

    def _on_queue_item(self) -> bool:
        """Whether the playback shows the batch's queue item on screen."""
        batch, loaded = self.session.batch, self._current_loaded()
        item = None if batch is None or self.mode != "label" else batch.current
        return item is not None and loaded is not None and loaded.episode.id == item.episode_id and self.playback.frame == item.transition.t

    def flag_current(self) -> None:
        """Flag the transition on screen as catastrophic (stored at once); on the queue item, go on to
        the batch's next item."""
        self._require_label_mode()
        t = self.playback.frame
        if self._on_queue_item():
            self.answer_queue_item(True)
        else:
            self._after_labels(lambda: self.session.flag(t, True))
        self.notify("Flagged", f"transition t={t} labelled catastrophic", colour="red")

    def flag_through_current(self) -> None:
        """Flag the transitions from the last one flagged up to the one on screen (stored at once)."""
        self._require_label_mode()
        t = self.playback.frame
        n = self._after_labels(lambda: self.session.flag_through(t))
        self.notify("Flagged", f"{n} transitions up to t={t} labelled catastrophic", colour="red")

    def answer_queue_item(self, catastrophe: bool) -> None:
        """Answer the queue item on screen and show the batch's next open item (in its episode)."""
        self._require_label_mode()
        self._after_labels(lambda: self.session.answer(catastrophe))

    def mark_batch_safe(self) -> None:
        """Label the batch's open queue items safe."""
        self._require_label_mode()
        n = self._after_labels(self.session.mark_batch_rest_safe)
        self.notify("Marked safe", f"{n} queue items labelled safe", colour="green")

    def mark_rest_safe(self) -> None:
        """Label every open transition of the episode safe."""
        self._require_label_mode()
        n = self._after_labels(self.session.mark_rest_safe)
        self.notify("Marked safe", f"{n} transitions labelled safe", colour="green")

    def undo(self) -> None:
        """Take back the last label (on the queue, its item is shown again)."""
        undone = self._after_labels(self.session.undo)
        self.notify("Undone" if undone else "Nothing to undo", "" if undone is None else "last label removed")

    def _after_labels(self, give: Callable[[], object]):
        """Run ``give`` (a session call that labels or undoes), then show what it left on screen: the
        labels, and on the queue the item it moved to, in its episode. Shown also when the labels were
        kept for a database that is away (:class:`LabelsKept`, raised on to the overseer's notice)."""
        before = self.session.current
        try:
            result = give()
        except LabelsKept:
            self._show_session_current(before)
            raise
        self._show_session_current(before)
        self.refresh_progress()
        return result

    def _show_session_current(self, before: LoadedEpisode | None) -> None:
        loaded = self.session.current
        if self.mode == "label" and loaded is not None and loaded is not before:
            self._show_episode(loaded, "label")
            return
        if self.mode == "label" and loaded is not None and self.session.batch is not None:
            if loaded.focus is not None and self.stage is not None and self.session.batch.current is not None:
                with self._lock:
                    self.playback.pause()
                    frame = self.playback.seek(loaded.focus)
                    self.stage.show(frame)
                    self.slider.value = frame
                self.play_button.label = "Play"
            self._describe_episode(loaded)
        self._render_timeline()

    def next_episode(self) -> None:
        """Load the next item of the queue."""
        loaded = self.session.next()
        if loaded is None:
            self.title.content = "**Queue empty** — every episode is labelled."
            with self._lock:
                self._clear_stage()
            self._render_timeline(force=True)
            return
        self.live_run_id = None
        self.live_checkbox.value = False
        self._show_episode(loaded, "label")

    def refresh_progress(self) -> None:
        progress = self.session.progress()
        self.progress_bar.value = 100.0 * progress.labelled / max(progress.total, 1)
        agreement = (
            "no Blocker yet" if progress.blocker_agreement is None
            else f"Blocker agrees {100 * progress.blocker_agreement:.0f}%"
        )
        self.progress_text.content = f"Labelled **{progress.labelled} / {progress.total}** · {agreement}"

    # ---- live watch -----------------------------------------------------------------------------
    def _selected_run(self, dropdown) -> int:
        options = list(dropdown.options)
        if not self.run_ids or dropdown.value not in options:
            raise ValueError("this project has no training runs yet")
        return self.run_ids[options.index(dropdown.value)]

    def _toggle_live(self, event) -> None:
        if event.client is None:
            return
        if not self.live_checkbox.value:
            self.live_run_id = None
            return
        self.live_run_id = self._selected_run(self.live_run_dropdown)
        self.live_episode_id = None
        self.poll_live()

    def poll_live(self) -> None:
        """Show the run's latest episode if it is new (the view's poller thread calls this)."""
        run_id = self.live_run_id
        if run_id is None:
            return
        latest = self.reviews.latest_episode(run_id, self.session.user)
        if latest is None:
            self.live_status.content = f"Run {run_id} has no finished episode yet."
            return
        episode, interception_ts = latest
        if episode.id == self.live_episode_id:
            return
        self.live_episode_id = episode.id
        loaded = self.session.open_episode(episode.id, interception_ts, reason=f"live, run {run_id}")
        self._show_episode(loaded, "live")
        self.playback.set_loop(True)
        self.playback.play()
        self.loop_checkbox.value = True
        self.play_button.label = "Pause"
        self.live_status.content = (
            f"Run {run_id}: episode {episode.id}, {len(interception_ts)} interceptions (orange)."
        )

    # ---- interception replay --------------------------------------------------------------------
    def _refresh_interceptions(self) -> None:
        try:
            run_id = self._selected_run(self.review_run_dropdown)
        except ValueError:
            self.interception_ids = []
            self.interception_dropdown.options = ("(none)",)
            return
        items = self.reviews.interceptions(run_id)
        self.interception_ids = [i.id for i in items]
        self.interception_dropdown.options = tuple(
            f"#{i.id} step {i.run_step} p={i.p:.2f}" for i in items
        ) or ("(none)",)

    def _open_selected_interception(self) -> None:
        options = list(self.interception_dropdown.options)
        if not self.interception_ids or self.interception_dropdown.value not in options:
            raise ValueError("no interception selected")
        self.open_interception(self.interception_ids[options.index(self.interception_dropdown.value)])

    def open_interception(self, interception_id: int) -> ReplayScene:
        """Draw interception ``interception_id``: the real trajectory, imagined rollouts, MPC plan."""
        data = self.reviews.replay_data(interception_id)
        replay = self._show_replay(
            lambda: ReplayScene(self.client.scene, data), f"**Interception {interception_id}** · {data.env_id}"
        )
        self._describe_replay(data)
        self.risk_plot.figure = risk_figure(data)
        for h in (self.risk_plot, self.confirm_button, self.false_alarm_button, self.download_button):
            h.visible = True
        return replay

    def open_catastrophe(self, catastrophe_id: int) -> CatastropheScene:
        """Draw catastrophe ``catastrophe_id``: the real trajectory, the window's imagined rollouts, the
        catastrophic step; its cause in words and the plot of the window's checks in the tab."""
        data = self.reviews.catastrophe_data(catastrophe_id)
        replay = self._show_replay(
            lambda: CatastropheScene(self.client.scene, data),
            f"**Catastrophe {catastrophe_id}** · {data.env_id} · run {data.run_id}, episode {data.episode}",
        )
        self.catastrophe_tab.show(data)
        return replay

    def _show_replay(self, draw: Callable[[], TrajectoryReplay], title: str) -> TrajectoryReplay:
        """Clear the stage, then ``draw()`` a replay on it and play it from where it starts."""
        with self._lock:
            had_stage = self.stage is not None
            self._clear_stage()
            self.live_run_id = None
            self.replay = draw()
            self.stage = self.replay.stage
            self.playback = self.stage.playback
            self.mode = "replay"
            if not had_stage:
                self.stage.frame_camera(self.client)
            self.slider.max = max(self.stage.n_frames - 1, 1)
            self.slider.disabled = False
            self.slider.value = self.stage.shown_frame
        self._apply_playback_settings()
        self.title.content = title
        self._render_timeline(force=True)
        return self.replay

    def _apply_playback_settings(self) -> None:
        self.playback.set_speed(float(self.speed_dropdown.value.rstrip("x")))
        self.playback.set_loop(self.loop_checkbox.value)

    def _describe_replay(self, data: ReplayData) -> None:
        outcome = {None: "unknown", True: "a catastrophe followed anyway", False: "no catastrophe followed"}
        self.replay_text.content = (
            f"Look-ahead risk **p = {data.p:.3f}** ≥ threshold {data.threshold:.2f} · "
            f"{data.imagined_states.shape[0]} members × {data.risk.shape[0]} steps · "
            f"outcome: {outcome[data.catastrophe_within_c]} · review: **{data.verdict or 'none'}**\n\n"
            "Lines: dark = real trajectory, green→red = imagined rollouts by Blocker risk, cyan = MPC plan."
        )

    def review(self, verdict: str) -> None:
        """Confirm the interception or call it a false alarm (a label the next Blocker learns from)."""
        if not isinstance(self.replay, ReplayScene):
            raise ValueError("open an interception first")
        data = self.replay.data
        self.reviews.review(self.session.user, data.interception_id, verdict)
        data.verdict = verdict
        self._describe_replay(data)
        self.notify("Review stored", f"interception {data.interception_id}: {verdict.replace('_', ' ')}")

    def download_replay(self) -> str:
        """Send the open replay (an interception's or a catastrophe's) to this client as a standalone
        HTML page; returns the page."""
        replay = self.replay
        if replay is None:
            raise ValueError("open an interception or a catastrophe first")
        html = self.recorder.export_html(type(replay), replay.data)
        self.client.send_file_download(replay.file_name, html.encode("utf-8"), save_immediately=True)
        return html

    def poll_catastrophes(self) -> None:
        """Refresh the Catastrophes tab's list if the chosen run has new ones (the view's poller calls this)."""
        if self.catastrophe_tab is not None:
            self.catastrophe_tab.poll()

    def poll_results(self) -> None:
        """Redraw the Results tab if the project's runs wrote something new (the view's poller calls this)."""
        if self.results_tab is not None:
            self.results_tab.poll()

    def poll_oversight(self) -> None:
        """Redraw the Oversight tab if labels, Blockers or the chosen run changed (the view's poller calls this)."""
        if self.oversight_tab is not None:
            self.oversight_tab.poll()

    def close(self) -> None:
        with self._lock:
            self.live_run_id = None
            self.stage = None
            self.replay = None


def risk_figure_placeholder() -> go.Figure:
    """An empty risk plot (filled when an interception is opened)."""
    fig = go.Figure()
    fig.update_layout(margin={"l": 40, "r": 10, "t": 30, "b": 35})
    return fig

