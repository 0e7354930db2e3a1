"""Catastrophe replay in a real headless Chromium: the Catastrophes tab lists a run's catastrophes,
filtered by cause; the replay puts the window's imagined rollouts and the catastrophic step in the scene
(server-side handles and the browser's own scene tree), says the cause in words and downloads as
standalone HTML; a catastrophe the run writes later appears in the list by itself.

The run and its catastrophes are written through the run's own ``server.jobs.db_sink.DbSink``
(``on_episode``, ``on_catastrophe`` with a real ``CatastropheRecord``), with the scripted PuckWorld
model miss of tests/support/scenario.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.support.browser import choose_option, click, open_view, scene_node_names, sign_in, wait_until, wait_visible
from labeling_ui.catastrophe_replay import CatastropheScene
from tests.support.scenario import queue_scripted_run, store_scripted_catastrophe
from server.services import catastrophes

pytestmark = pytest.mark.browser


@pytest.fixture
def run_with_catastrophe(seeded, tmp_path):
    sink = queue_scripted_run(seeded.database, seeded.user, seeded.project_id, tmp_path)
    return sink, store_scripted_catastrophe(sink)


def test_catastrophe_replay_by_cause_and_new_ones_listed(view, seeded, run_with_catastrophe, page, tmp_path):
    sink, catastrophe_id = run_with_catastrophe
    open_view(page, view.port)
    cv = sign_in(page, view, seeded.token, "alice")
    tab = cv.catastrophe_tab
    assert tab.catastrophe_ids == [catastrophe_id]

    click(page.get_by_role("tab", name="Catastrophes"))
    choose_option(page, "Cause", "Blocker miss")
    wait_until(lambda: tab.catastrophe_ids == [], what="the filter to list no Blocker miss")
    choose_option(page, "Cause", "Model miss")
    wait_until(lambda: tab.catastrophe_ids == [catastrophe_id], what="the filter to list the model miss")
    click(page.get_by_role("button", name="Replay catastrophe"))
    replay = wait_until(lambda: isinstance(cv.replay, CatastropheScene) and cv.replay, what="the replay to open")

    with seeded.database.session() as s:
        record = catastrophes.get_catastrophe(s, catastrophe_id)
    data = replay.data
    # The real trajectory is the stored episode, paused at the catastrophe; the next frame is where it led.
    assert data.from_episode and replay.stage.shown_frame == data.t_index
    np.testing.assert_allclose(replay.stage.states[data.t_index], record.state, atol=1e-6)
    np.testing.assert_allclose(replay.stage.states[data.t_index + 1], record.next_state, atol=1e-6)
    # Server side: one imagined rollout per member for every check of the window, the catastrophic step.
    n_members = len(record.window[-1].imagined_states)
    for step in record.window:
        for m in range(n_members):
            assert f"checks/t_{step.t}/member_{m}" in replay.nodes
    last = replay.nodes[f"checks/t_{record.t}/member_0"]
    assert last.points.shape == (record.c_steps, 2, 3)
    first = replay.nodes[f"checks/t_{record.window[0].t}/member_0"]
    assert first.colors[0, 0, 1] > first.colors[0, 0, 0]  # the oldest check imagined it safe: green
    # Client side: the browser's scene tree holds the same nodes.
    names = wait_until(
        lambda: (lambda ns: ns if "/stage/catastrophe" in ns else None)(scene_node_names(page)),
        what="the catastrophe in the browser's scene",
    )
    assert {f"/stage/checks/t_{step.t}/member_0" for step in record.window} <= set(names)
    assert {"/stage/real_path", "/stage/catastrophe_step"} <= set(names)
    # The cause in words, with the Blocker's score against the threshold, and the plot of the checks.
    wait_visible(page.get_by_text(f"the Blocker flags the real transition ({record.blocker_score:.2f} ≥ 0.96)"))
    wait_visible(page.get_by_text(f"every check of the last {len(record.window)} steps imagined it safe"))
    assert tab.risk_plot.visible
    with page.expect_download(timeout=120_000) as download_info:
        click(page.get_by_role("button", name="Download catastrophe replay (HTML)"))
    assert download_info.value.suggested_filename == f"catastrophe_{catastrophe_id}.html"
    path = tmp_path / "catastrophe.html"
    download_info.value.save_as(path)
    assert path.read_text().lstrip().lower().startswith("<!doctype html")

    # A catastrophe the run writes now is listed without a click (the view's poller).
    newer = store_scripted_catastrophe(sink, episode_index=2, store_episode=False)
    wait_until(lambda: tab.catastrophe_ids == [catastrophe_id, newer], what="the new catastrophe in the list")
    wait_visible(page.get_by_text("catastrophes after the random frames (model miss 2)"))
