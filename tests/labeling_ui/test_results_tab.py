"""The Results tab in a real headless Chromium, beside the real API and job runner: a project without runs
says where runs are; a tiny sweep launched over REST trains, and its curves (plotly traces, one line and
band per algorithm) and the table ``mbhi compare`` prints appear while it runs, without a click; once
the runs end, nothing is redrawn."""

from __future__ import annotations

import time

import httpx
import pytest

from tests.support.browser import click, open_view, sign_in, wait_until, wait_visible
from mbhi.serve import Service
from server.services import users

pytestmark = pytest.mark.browser

# A DDPG run small enough for two on two shared cores (tests/server/jobs_support.py's TINY_RUN, less what
# DDPG does not use); PuckWorld's episodes end by its 300-step time limit, so each run ends two or three.
TINY_DDPG = dict(random_frames=60, batch_size=32, hidden=16, n_layers=1, buffer_size=5_000, checkpoint_every=100_000)
TRACES = "() => document.querySelectorAll('.js-plotly-plot .scatterlayer .trace').length"


@pytest.fixture
def service(seeded, tmp_path):
    """The whole service (API under uvicorn, job runner, viser view) on free ports."""
    running = Service(seeded.database, tmp_path / "data", port=0, view_port=0).start()
    yield running
    running.stop()


def test_a_tiny_sweep_s_curves_and_table_appear_while_it_trains(service, seeded, page):
    with seeded.database.session() as s:
        researcher = users.create_user(s, "rita", "researcher").token
    open_view(page, service.view.port)
    cv = sign_in(page, service.view, seeded.token, "alice")
    click(page.get_by_role("tab", name="Results"))
    wait_visible(page.get_by_text("No project has a training run yet"))
    assert page.evaluate(TRACES) == 0

    http = httpx.Client(base_url=service.url, headers={"Authorization": f"Bearer {researcher}"}, timeout=30)
    launched = http.post(f"/api/projects/{seeded.project_id}/sweeps",
                         json={"algos": ["ddpg"], "seeds": [0, 1], "steps": 650, "overrides": TINY_DDPG})
    assert launched.status_code == 202, launched.text
    sweep_id = launched.json()["id"]

    # While the runs train: a line and its band (3 traces) in each plot once an episode has ended
    tab = cv.results_tab
    wait_until(lambda: page.evaluate(TRACES) >= 6, timeout=240, what="the curves to appear in the page")
    wait_visible(page.locator("td", has_text="ddpg").first)
    wait_visible(page.get_by_text("final: mean over each run's last 20 episodes"))

    def ended():
        sweep = http.get(f"/api/sweeps/{sweep_id}").json()
        return sweep if sweep["status"] not in ("queued", "running") else None

    done = wait_until(ended, timeout=300, what="the sweep's runs to end")
    assert done["counts"] == {"succeeded": 2}, done
    wait_visible(page.locator("td", has_text="0,1").first, timeout=30)  # both seeds in the table's row
    (row,) = wait_until(lambda: tab.version == _version(cv) and _results(cv).rows, what="the last results drawn")
    assert row["algo"] == "ddpg" and row["seeds"] == [0, 1]
    (group,) = _results(cv).curves
    assert group.label == "ddpg" and group.seeds == [0, 1] and group.grid[-1] == row["steps"]
    assert page.evaluate(TRACES) == 6

    redraws = tab.redraws
    time.sleep(5)  # more than two of the poller's rounds (2 s)
    assert tab.redraws == redraws  # nothing changed: nothing redrawn


def _version(cv) -> tuple:
    return cv.reviews.results_version(cv.session.project_id)


def _results(cv):
    return cv.reviews.results(cv.session.project_id)
