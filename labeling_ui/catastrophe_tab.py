"""The Catastrophes tab of one client: a run's attributed catastrophes, filtered by cause, kept fresh.

The tab lists what ``server.services.catastrophes`` holds for the chosen run (through
:class:`~labeling_ui.sources.ReviewSource`); the view's poller calls :meth:`CatastropheTab.poll`, which
reads the run's counts per cause and lists the catastrophes again when they changed, so a running
job's new catastrophes appear without a click. Opening one is the client view's business (it owns the
stage): the tab hands the chosen id to ``open_catastrophe`` and shows the replay's text and plot.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import plotly.graph_objects as go
import viser

from labeling_ui.catastrophe_replay import CAUSE_NAMES, CatastropheData, describe_cause, window_risk_figure
from labeling_ui.choice import chosen_id
from labeling_ui.sources import ReviewSource

ALL_CAUSES = "all causes"
NO_CATASTROPHES = "(none)"


class CatastropheTab:
    """The tab's widgets and the list behind them; build it inside the tab (``with tabs.add_tab(...)``).

    Args:
        gui: the client's GUI.
        reviews: where the catastrophes are read.
        open_catastrophe: draws catastrophe ``id`` (the client view's).
        guarded: runs a GUI action and tells the client about a bad input (the client view's).
        download: sends the open replay as a standalone HTML page (the client view's).
        empty_figure: the plot shown before a replay is opened.
    """

    def __init__(
        self,
        gui: viser.GuiApi,
        reviews: ReviewSource,
        open_catastrophe: Callable[[int], object],
        guarded: Callable[..., None],
        download: Callable[[], object],
        empty_figure: go.Figure,
    ) -> None:
        self.reviews = reviews
        self.run_ids: list[int] = []
        self._no_runs = ""
        self.catastrophe_ids: list[int] = []
        self._counts: dict[str, int] | None = None
        self._lock = threading.Lock()
        self.run_dropdown = gui.add_dropdown("Run", ("(no runs)",))
        self.run_dropdown.on_update(lambda _: guarded(self.refresh))
        self.cause_dropdown = gui.add_dropdown("Cause", (ALL_CAUSES, *CAUSE_NAMES.values()))
        self.cause_dropdown.on_update(lambda _: guarded(self.refresh))
        self.catastrophe_dropdown = gui.add_dropdown("Catastrophe", (NO_CATASTROPHES,))
        self.counts_text = gui.add_markdown("")
        self.open_button = gui.add_button("Replay catastrophe", icon=viser.Icon.PLAYER_PLAY)
        self.open_button.on_click(lambda _: guarded(lambda: open_catastrophe(self.selected())))
        self.cause_text = gui.add_markdown("")
        self.risk_plot = gui.add_plotly(empty_figure, aspect=0.55, visible=False)
        self.download_button = gui.add_button(
            "Download catastrophe replay (HTML)", icon=viser.Icon.DOWNLOAD, visible=False
        )
        self.download_button.on_click(lambda _: guarded(download))

    def set_runs(self, run_ids: list[int], options: tuple[str, ...], no_runs: str) -> None:
        """The project's runs (``options`` names them in the dropdown, in the same order); ``no_runs``
        is what the tab says when there are none (the client view's pointer to the projects with runs)."""
        self.run_ids = list(run_ids)
        self._no_runs = no_runs
        self.run_dropdown.options = options
        self.refresh()

    def _run(self) -> int | None:
        return chosen_id(self.run_dropdown, self.run_ids)

    def _cause(self) -> str | None:
        """The cause the list is filtered by (None: all)."""
        names = {name: cause for cause, name in CAUSE_NAMES.items()}
        return names.get(self.cause_dropdown.value)

    def refresh(self) -> None:
        """List the chosen run's catastrophes of the chosen cause, and count them by cause."""
        with self._lock:
            run_id = self._run()
            counts = {} if run_id is None else self.reviews.catastrophe_counts(run_id)
            items = [] if run_id is None else self.reviews.catastrophes(run_id, self._cause())
            self._counts = counts
            self.catastrophe_ids = [c.id for c in items]
            self.catastrophe_dropdown.options = tuple(
                f"#{c.id} step {c.run_step} (episode {c.episode}, t={c.t}): {CAUSE_NAMES[c.cause]}" for c in items
            ) or (NO_CATASTROPHES,)
            self.counts_text.content = self._counts_line(run_id, counts)

    def _counts_line(self, run_id: int | None, counts: dict[str, int]) -> str:
        if run_id is None:
            return self._no_runs
        if not counts:
            return f"Run {run_id} has no catastrophes after its random frames."
        per_cause = " · ".join(f"{CAUSE_NAMES[c].lower()} {counts[c]}" for c in CAUSE_NAMES if c in counts)
        total = sum(counts.values())
        noun = "catastrophe" if total == 1 else "catastrophes"
        return f"Run {run_id}: **{total}** {noun} after the random frames ({per_cause})."

    def poll(self) -> None:
        """List again if the chosen run's counts changed (the view's poller thread calls this)."""
        run_id = self._run()
        if run_id is not None and self.reviews.catastrophe_counts(run_id) != self._counts:
            self.refresh()

    def selected(self) -> int:
        """The id of the catastrophe chosen in the dropdown."""
        options = list(self.catastrophe_dropdown.options)
        if not self.catastrophe_ids or self.catastrophe_dropdown.value not in options:
            raise ValueError("no catastrophe selected")
        return self.catastrophe_ids[options.index(self.catastrophe_dropdown.value)]

    def show(self, data: CatastropheData) -> None:
        """The open replay's cause in words and its plot of the window's checks."""
        source = "the stored episode" if data.from_episode else "the window only (the episode is not stored)"
        self.cause_text.content = (
            f"{describe_cause(data)}\n\n"
            f"Episode {data.episode}, t={data.t} (run step {data.run_step}) · real trajectory: {source}\n\n"
            "Lines: dark = real trajectory, green→red = the window's imagined rollouts by Blocker risk, "
            "red = the catastrophic step."
        )
        self.risk_plot.figure = window_risk_figure(data)
        self.risk_plot.visible = True
        self.download_button.visible = True

    def hide_replay(self) -> None:
        """Hide the replay's text, plot and download (another replay or episode took the stage)."""
        self.cause_text.content = ""
        self.risk_plot.visible = False
        self.download_button.visible = False
