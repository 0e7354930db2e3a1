"""The view's run lists in a real headless Chromium: a project without runs points to the projects that
have some (the demo's runs are in its second project), in the Interceptions and the Catastrophes tab,
and a run launched meanwhile is listed without a click (the view's poller)."""

from __future__ import annotations

import pytest

from tests.support.browser import click, open_view, sign_in, wait_until, wait_visible
from tests.support.scenario import queue_scripted_run
from server.schemas import ProjectCreate
from server.services import projects

pytestmark = pytest.mark.browser


def test_a_project_without_runs_points_to_runs_and_new_runs_appear(view, seeded, page, tmp_path):
    open_view(page, view.port)
    cv = sign_in(page, view, seeded.token, "alice")
    click(page.get_by_role("tab", name="Interceptions"))
    wait_visible(page.get_by_text("No project has a training run yet"))

    with seeded.database.session() as s:
        other = projects.create_project(s, None, ProjectCreate(name="demo: oracle labels", env_id="mbhi/PuckWorld-L-v0"))
    queue_scripted_run(seeded.database, seeded.user, other.id, tmp_path)
    cv._choose_project_id(seeded.project_id)  # what choosing the project again under Project does
    pointer = f"{other.id}: demo: oracle labels (1 run)"
    wait_visible(page.get_by_text(pointer).filter(visible=True))
    click(page.get_by_role("tab", name="Catastrophes"))
    wait_visible(page.get_by_text(pointer).filter(visible=True))
    assert cv.catastrophe_tab.counts_text.content == cv.runs_hint.content

    sink = queue_scripted_run(seeded.database, seeded.user, seeded.project_id, tmp_path / "own")
    wait_until(lambda: cv.catastrophe_tab.run_ids == [sink.run_id], what="the poller to list the new run")
    assert cv.run_ids == [sink.run_id] and cv.runs_hint.content == ""
    assert list(cv.review_run_dropdown.options) == [f"run {sink.run_id} (steve, queued)"]
