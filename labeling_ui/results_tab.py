"""The Results tab of one client: the chosen project's runs compared across seeds, kept fresh while they train.

Two plots (Figure 5's return and Figure 6's cumulative catastrophes against env steps, one line and
95% bootstrap band per algorithm and variant: :mod:`labeling_ui.results_figures`) and below them the
tables ``mbhi compare`` prints (``core.evaluation.run_tables``), from what
``server.services.results`` computes out of the runs' rows. The view's poller calls
:meth:`ResultsTab.poll`, which asks for the project's results version (a cheap query) and draws again
only when it changed, so a run's new episodes appear without a click and nothing is redrawn otherwise.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import viser

from core.evaluation.run_compare import CURVE_KEYS
from core.evaluation.run_tables import as_markdown, compare_tables
from labeling_ui.results_figures import curves_figure
from labeling_ui.sources import ReviewSource
from server.services.results import ProjectResults


class ResultsTab:
    """The tab's widgets; build it inside the tab (``with tabs.add_tab(...)``).

    Args:
        gui: the client's GUI.
        reviews: where the results are read.
        where_runs_are: the pointer from a project without runs to those with some (the client view's).
    """

    def __init__(self, gui: viser.GuiApi, reviews: ReviewSource, where_runs_are: Callable[[], str]) -> None:
        self.reviews = reviews
        self.where_runs_are = where_runs_are
        self.project_id: int | None = None
        self.version: tuple | None = None
        self.redraws = 0  # how often the plots and tables were drawn (a redraw costs the browser most)
        self._lock = threading.Lock()
        self.status = gui.add_markdown("")
        self.plots = {key: gui.add_plotly(curves_figure([], key, 20), aspect=1.1, visible=False) for key in CURVE_KEYS}
        self.tables = gui.add_markdown("")

    def show_project(self, project_id: int) -> None:
        """Show ``project_id``'s results (the project chosen under Project)."""
        with self._lock:
            self.project_id, self.version = project_id, None
        self.poll()

    def poll(self) -> None:
        """Draw again if the project's runs wrote something since the last drawing (the view's poller calls this)."""
        with self._lock:
            if self.project_id is None:
                return
            version = self.reviews.results_version(self.project_id)
            if version == self.version:
                return
            self._draw(self.reviews.results(self.project_id) if version else None)
            self.version = version

    def _draw(self, results: ProjectResults | None) -> None:
        """The plots, the tables and a line on what is shown (``None``: the project has no runs)."""
        self.redraws += 1
        if results is None or not results.results:
            self.status.content = self.where_runs_are() if results is None else self._waiting(results)
            self.tables.content = ""
            for plot in self.plots.values():
                plot.visible = False
            return
        for key, plot in self.plots.items():
            plot.figure = curves_figure(results.curves, key, results.window)
            plot.visible = True
        n = len(results.results)
        self.status.content = (
            f"{n} run{'s' if n != 1 else ''} with finished episodes. {self._waiting(results)}\n\n"
            "Lines: the seeds' mean; shaded: its 95% bootstrap band."
        )
        self.tables.content = "\n\n".join(as_markdown(*table) for table in compare_tables(results.rows, results.window))

    @staticmethod
    def _waiting(results: ProjectResults) -> str:
        if not results.waiting:
            return ""
        names = ", ".join(str(run_id) for run_id in results.waiting)
        return f"No finished episode yet: run{'s' if len(results.waiting) != 1 else ''} {names}."
