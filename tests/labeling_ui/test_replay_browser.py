"""Interception replay and live watch in a real headless Chromium: open the replay, find the imagined
rollouts and the MPC plan in the scene (server-side handles and the browser's own scene tree), review
it, download it as standalone HTML; then watch the run's latest episode with its interception marked.

The run and its interception are written through the JOBS half's own path (``runs.launch_run`` and the
run's ``server.jobs.db_sink.DbSink``), with the scripted PuckWorld scenario of tests/support/scenario.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.support.browser import click, gui_input, open_view, scene_node_names, sign_in, wait_until
from tests.support.scenario import store_scripted_run
from server.services import interceptions, labels

pytestmark = pytest.mark.browser

@pytest.fixture
def run_with_interception(seeded, tmp_path):
    return store_scripted_run(seeded.database, seeded.user, seeded.project_id, tmp_path)


def test_replay_review_download_and_live_watch(view, seeded, run_with_interception, page, tmp_path):
    run_id, interception_id = run_with_interception
    open_view(page, view.port)
    cv = sign_in(page, view, seeded.token, "alice")
    assert cv.interception_ids == [interception_id]

    click(page.get_by_role("tab", name="Interceptions"))
    click(page.get_by_role("button", name="Open replay"))
    replay = wait_until(lambda: cv.replay, what="the replay to open")

    with seeded.database.session() as s:
        record = interceptions.get_interception(s, interception_id)
    n_members = len(record.imagined_states)
    # Server side: one imagined rollout and one plan line per transition member, the real trajectory.
    for m in range(n_members):
        assert f"imagined/member_{m}" in replay.nodes and f"plan/member_{m}" in replay.nodes
    assert replay.stage.shown_frame == replay.data.t_index
    np.testing.assert_allclose(replay.stage.states[replay.data.t_index], record.state, atol=1e-6)
    imagined_line = replay.nodes["imagined/member_0"]
    assert imagined_line.points.shape == (record.c_steps, 2, 3)
    # Coloured by risk: the first imagined step is low risk (green), the last is at the threshold (red).
    colours = imagined_line.colors
    assert colours[0, 0, 1] > colours[0, 0, 0] and colours[-1, 1, 0] > colours[-1, 1, 1]
    # Client side: the browser's scene tree holds the same nodes.
    names = wait_until(
        lambda: (lambda ns: ns if "/stage/plan/member_0" in ns else None)(scene_node_names(page)),
        what="the plan in the browser's scene",
    )
    assert {f"/stage/imagined/member_{m}" for m in range(n_members)} <= set(names)
    assert "/stage/real_path" in names
    wait_until(lambda: cv.risk_plot.visible and cv.confirm_button.visible, what="the risk plot and review buttons")

    click(page.get_by_role("button", name="False alarm"))

    def reviewed():
        with seeded.database.session() as s:
            return interceptions.get_interception(s, interception_id)

    done = wait_until(lambda: (lambda r: r if r.review_verdict else None)(reviewed()), what="the review")
    assert done.review_verdict == "false_alarm" and done.reviewed_by == seeded.user.id
    with seeded.database.session() as s:
        (label,) = labels.list_labels(s, done.transition_id)
    assert label.catastrophe is False and label.user_id == seeded.user.id

    with page.expect_download(timeout=120_000) as download_info:
        click(page.get_by_role("button", name="Download replay (HTML)"))
    path = tmp_path / "replay.html"
    download_info.value.save_as(path)
    html = path.read_text()
    assert download_info.value.suggested_filename == f"interception_{interception_id}.html"
    assert html.lstrip().lower().startswith("<!doctype html") and len(html) > 100_000


    # Live watch: the run's latest episode, its interception marked, playing on a loop.
    click(page.get_by_role("tab", name="Live"))
    gui_input(page, "Watch latest episode").click(force=True)
    # the view switches to live mode before it starts the playback: wait for both (a quiet run once read
    # the playback in between)
    wait_until(lambda: cv.mode == "live" and cv.playback.playing, what="the live watch playing")
    with seeded.database.session() as s:
        (summary,) = interceptions.list_interceptions(s, run_id)
    loaded = cv.session.current
    assert loaded.episode.run_id == run_id
    assert loaded.highlights == [summary.t]
    assert cv.playback.playing and cv.playback.loop
    assert "interception" in cv.timeline.content
