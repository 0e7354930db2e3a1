"""The Oversight tab in a real headless Chromium (labeling_ui/oversight_tab.py): the overseers' time, the
Blocker's held-out figures and its risk over PuckWorld's plane, and the button that swaps a running run's
Blocker; the run's job taking it up shows on its curves without a click (the view's poller)."""

from __future__ import annotations

import json

import pytest
import torch
from sqlalchemy import select

from core.learning.trainer import METRIC_COLUMNS
from core.models.blocker import BlockerConfig, BlockerEnsemble
from core.safety.blocker_version import blocker_version_of
from tests.support.browser import choose_option, click, open_view, sign_in, wait_until, wait_visible
from server.jobs.context import JobContext
from server.jobs.db_sink import DbSink
from server.models import Blocker, Transition
from server.run_schemas import RunLaunch
from server.services import labels, runs, users

pytestmark = pytest.mark.browser


def _blocker(database, folder, project_id, version, recall):
    torch.manual_seed(version)
    path = folder / f"v{version}.pt"
    BlockerEnsemble(6, 2, BlockerConfig(n_members=2, hidden=8, n_layers=1)).save(path)
    metrics = {"operating_recall": recall, "operating_false_alarm_rate": 0.004, "operating_threshold": 0.96,
               "n_test": 40, "n_test_positive": 5}
    with database.session() as s:
        row = Blocker(project_id=project_id, version=version, path=str(path), metrics=metrics)
        s.add(row)
        s.flush()
        return row.id, blocker_version_of(path, id=row.id, version=version)


def _metrics(sink, step, version):
    """A metrics.csv row of an episode ending at ``step`` with Blocker ``version`` in force."""
    row = dict.fromkeys(METRIC_COLUMNS, 0) | {"step": step, "episode": step // 300, "length": 300,
                                               "cumulative_catastrophes": step // 200,
                                               "cumulative_interceptions": step // 50, "blocker_version": version}
    sink.on_metrics(row)


def test_the_overseer_sees_their_time_and_swaps_a_running_runs_blocker(view, seeded, page, tmp_path):
    database = seeded.database
    first, first_version = _blocker(database, tmp_path, seeded.project_id, 1, recall=0.62)
    second, second_version = _blocker(database, tmp_path, seeded.project_id, 2, recall=0.91)
    with database.session() as s:
        researcher = users.create_user(s, "rita", "researcher")
    with database.session() as s:
        ids = list(s.scalars(select(Transition.id).where(Transition.project_id == seeded.project_id).order_by(Transition.id)))
        labels.put_labels(s, seeded.user, [(t, i < 2) for i, t in enumerate(ids[:30])])  # one action, 30 labels
        labels.put_labels(s, researcher.user, [(ids[40], True)])
        run = runs.launch_run(s, researcher.user, seeded.project_id, RunLaunch(algo="mbhi", steps=5000), tmp_path)
    assert run.blocker_id == second  # the project's latest
    context = JobContext(job_id=run.job_id, kind="train_run", config={}, seed=0, project_id=seeded.project_id,
                         database=database, data_dir=tmp_path)
    sink = DbSink(context, run.id, seeded.project_id, plan_method="grad_cem")
    sink.on_blocker(0, second_version)  # what the run's job records as it starts
    for step in (300, 600):
        _metrics(sink, step, 2)

    open_view(page, view.port)
    cv = sign_in(page, view, researcher.token, "rita")
    click(page.get_by_role("tab", name="Oversight"))
    tab = cv.oversight_tab
    wait_visible(page.get_by_text("31 labels = 0.1 min at 0.1 s a label").filter(visible=True))
    wait_visible(page.get_by_text("Your time so far: 1 labels, 1 actions").filter(visible=True))
    assert "2 actions" in tab.time_text.content  # alice's one request and rita's
    wait_visible(page.get_by_text("Blocker v2: recall 91.0%, false alarms 0.4% at 0.96 on 40 held-out labels").filter(visible=True))
    wait_visible(page.get_by_text(f"Run {run.id} (queued) checks with v2 since step 0").filter(visible=True))
    assert tab.map_plot.visible and tab.curves_plot.visible
    risk_map = json.loads(tab.map_plot.figure.to_json())
    assert risk_map["data"][0]["type"] == "heatmap"
    assert [trace["name"] for trace in risk_map["data"][1:]] == ["labelled safe (28)", "labelled catastrophe (3)"]
    assert risk_map["layout"]["title"]["text"].startswith("Blocker v2")

    choose_option(page, "Blocker", tab._blocker_name(next(b for b in cv.reviews.blockers(seeded.project_id) if b.id == first)))
    click(page.get_by_role("button", name="Check with this Blocker"))
    wait_until(lambda: cv.reviews.run(run.id).blocker_id == first, what="the swap to reach the run")
    wait_visible(page.get_by_text(f"takes up Blocker #{first} at its next check").filter(visible=True))

    sink.on_blocker(650, first_version)  # the run's job takes it up at its next check
    _metrics(sink, 900, 1)
    wait_visible(page.get_by_text("checks with v1 since step 650").filter(visible=True))

    def curves_marked():  # the run's line is written before its curves are redrawn
        layout = json.loads(tab.curves_plot.figure.to_json())["layout"]
        return layout if [a["text"] for a in layout.get("annotations", [])] == ["v1"] else None

    layout = wait_until(curves_marked, what="the curves' mark where the run took up v1")
    assert layout["shapes"][0]["x0"] == 650
    wait_until(lambda: json.loads(tab.map_plot.figure.to_json())["layout"]["title"]["text"].startswith("Blocker v1"),
               what="the risk map of the Blocker in use")
    wait_visible(page.get_by_text("Blocker v1: recall 62.0%").filter(visible=True))
    page.screenshot(path=str(tmp_path / "oversight.png"))
