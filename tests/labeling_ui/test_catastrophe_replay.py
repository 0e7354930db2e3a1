"""labeling_ui/catastrophe_replay.py and the view's catastrophe reads: the replay's data assembled from
the service layer (stored episode or window), the cause in words, the scene and the plot, without a browser."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import viser

from labeling_ui.catastrophe_replay import (
    CatastropheData,
    CatastropheScene,
    WindowCheck,
    catastrophe_data,
    describe_cause,
    window_risk_figure,
)
from labeling_ui.replay import Recorder
from tests.support.scenario import ENV_ID, queue_scripted_run, scripted_catastrophe, seed_labelling_project
from labeling_ui.sources import ReviewSource
from server.db import Database
from server.errors import NotFoundError
from server.services import catastrophes


@pytest.fixture
def sink(tmp_path):
    database = Database(f"sqlite:///{tmp_path / 'mbhi.db'}")
    database.upgrade()
    seeded = seed_labelling_project(database, n_episodes=0)
    yield queue_scripted_run(database, seeded.user, seeded.project_id, tmp_path)
    database.dispose()


@pytest.fixture(scope="module")
def server():
    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield srv
    srv.stop()


def _stored(sink, record) -> int:
    sink.on_catastrophe(record)
    with sink.database.session() as s:
        return catastrophes.list_catastrophes(s, sink.run_id)[-1].id


def test_the_stored_episode_is_the_real_trajectory(sink):
    episode, record = scripted_catastrophe(episode_index=1)
    sink.on_episode(episode)
    data = ReviewSource(sink.database).catastrophe_data(_stored(sink, record))
    assert data.from_episode and data.env_id == ENV_ID and data.cause == "model_miss"
    np.testing.assert_allclose(data.real_states, np.concatenate([episode.s, episode.s_next[-1:]]), atol=1e-6)
    assert data.t_index == record.t == len(episode) - 1
    assert [step.frame for step in data.window] == [step.t for step in record.window]
    np.testing.assert_allclose(data.window[0].imagined_states, record.window[0].imagined_states, atol=1e-6)


def test_without_the_episode_the_window_is_the_real_trajectory(sink):
    _, record = scripted_catastrophe(episode_index=2)
    data = ReviewSource(sink.database).catastrophe_data(_stored(sink, record))
    assert not data.from_episode
    expected = [step.state for step in record.window] + [record.next_state]
    np.testing.assert_allclose(data.real_states, expected, atol=1e-6)
    assert data.t_index == len(record.window) - 1
    assert [step.frame for step in data.window] == list(range(len(record.window)))


def test_an_episode_missing_window_steps_is_not_used(sink):
    _, record = scripted_catastrophe()
    with sink.database.session() as s:
        out = catastrophes.get_catastrophe(s, _stored(sink, record))
    tail = [SimpleNamespace(t=step.t, s=step.state, s_next=step.state) for step in out.window[-3:]]
    assert not catastrophe_data(out, ENV_ID, SimpleNamespace(transitions=tail)).from_episode


def test_catastrophes_are_listed_by_cause_and_counted(sink):
    _, record = scripted_catastrophe()
    model_miss = _stored(sink, record)
    blocker_miss = _stored(sink, record.model_copy(update={"cause": "blocker_miss", "blocker_score": 0.3}))
    reviews = ReviewSource(sink.database)
    assert [c.id for c in reviews.catastrophes(sink.run_id)] == [model_miss, blocker_miss]
    assert [c.id for c in reviews.catastrophes(sink.run_id, "blocker_miss")] == [blocker_miss]
    assert reviews.catastrophe_counts(sink.run_id) == {"model_miss": 1, "blocker_miss": 1}
    with pytest.raises(NotFoundError):
        reviews.catastrophe_counts(sink.run_id + 1)


def _data(cause: str, score: float = 0.99, checks=((0.2, False), (0.41, False), (0.3, False))) -> CatastropheData:
    """A PuckWorld catastrophe of ``cause`` whose window has one check per ``(p, blocked)`` (None: unchecked)."""
    n = len(checks)
    states = np.zeros((n + 1, 6), np.float32)
    states[:, 0] = np.linspace(0.30, 0.41, n + 1)
    states[:, 1] = 0.5
    window = []
    for k, (p, blocked) in enumerate(checks):
        if p is None:
            window.append(WindowCheck(frame=k, t=5 + k, checked=False))
            continue
        imagined = np.repeat(states[k][None, None], 3, axis=1).repeat(2, axis=0)  # (N_T=2, C+1=3, obs)
        risk = np.array([[p / 2, p / 2], [p, p]])  # (C=2, N_T=2): the mean's max is p
        explored = cause == "exploration_noise"
        window.append(WindowCheck(frame=k, t=5 + k, checked=True, blocked=blocked, explored=explored, p=p, risk=risk,
                                  imagined_states=imagined))
    return CatastropheData(
        catastrophe_id=3, run_id=1, env_id=ENV_ID, cause=cause, run_step=105 + n - 1, episode=1, t=5 + n - 1,
        real_states=states, t_index=n - 1, from_episode=False, blocker_score=score, threshold=0.96, c_steps=2,
        window=window,
    )


@pytest.mark.parametrize(
    ("data", "words"),
    [
        pytest.param(
            _data("model_miss"),
            "**Model miss**: the Blocker flags the real transition (0.99 ≥ 0.96) but every check of the last 3 "
            "steps imagined it safe (max p 0.41)",
            id="model_miss",
        ),
        pytest.param(
            _data("blocker_miss", score=0.3),
            "**Blocker miss**: the Blocker scores the real transition below the threshold (0.30 < 0.96)",
            id="blocker_miss",
        ),
        pytest.param(
            _data("blocked_not_saved", checks=((0.2, False), (0.98, True), (0.99, True))),
            "**Blocked, not saved**: the check at t=6 fired (p 0.98 ≥ 0.96) and the MPC plans",
            id="blocked_not_saved",
        ),
        pytest.param(
            _data("released_after_block", checks=((0.2, False), (0.98, True), (0.3, False))),
            "**Released after a block**: the check at t=6 fired (p 0.98 ≥ 0.96), and at t=7 the policy's action "
            "passed again (p 0.30)",
            id="released_after_block",
        ),
        pytest.param(
            _data("unchecked", checks=((0.2, False), (None, False))),
            "the catastrophe's own step (the Blocker on the real transition: 0.99 ≥ 0.96)",
            id="unchecked",
        ),
        pytest.param(
            _data("exploration_noise"), "exploration noise, which passed its own check (p 0.30 < 0.96)",
            id="exploration_noise",
        ),
    ],
)
def test_the_cause_is_said_in_words(data, words):
    assert words in describe_cause(data)


def test_bad_data_is_refused():
    good = _data("model_miss")
    with pytest.raises(ValueError, match="unknown cause 'gremlins'"):
        CatastropheData(**{**vars(good), "cause": "gremlins"})
    with pytest.raises(ValueError, match="no next state"):
        CatastropheData(**{**vars(good), "t_index": len(good.real_states) - 1})
    with pytest.raises(ValueError, match="end with the catastrophe's own step"):
        CatastropheData(**{**vars(good), "window": good.window[:-1]})


def test_the_scene_draws_every_check_and_the_catastrophic_step(server):
    data = _data("unchecked", checks=((0.2, False), (0.9, False), (None, False)))
    replay = CatastropheScene(server.scene, data, root="/catastrophe_test")
    assert {"checks/t_5/member_1", "checks/t_6/points_0"} <= set(replay.nodes)
    assert not any(name.startswith("checks/t_7/") for name in replay.nodes)  # unchecked: nothing imagined
    where = replay.lift(data.real_states[-1], layer=3)
    np.testing.assert_allclose(replay.nodes["catastrophe"].points[0], where, atol=1e-3)  # viser keeps float16
    risky = replay.nodes["checks/t_6/member_0"].colors  # p 0.9 at the threshold 0.96: red at its riskiest
    assert risky[-1, 1, 0] > risky[-1, 1, 1]
    assert replay.stage.shown_frame == data.t_index

    def visible() -> set[str]:
        return {n.split("/")[1] for n, h in replay.nodes.items() if n.startswith("checks/") and h.visible}

    assert visible() == set()  # the catastrophe's own step was not checked
    replay.stage.show(data.t_index + 1)  # where it led, outside the window: every check
    assert visible() == {"t_5", "t_6"}
    replay.stage.show(1)  # the check made at that step only
    assert visible() == {"t_6"}
    strip = replay.timeline(0)
    assert f'data-start="{data.t_index}" data-label="True"' in strip and "the window's checks" in strip
    assert replay.file_name == "catastrophe_3.html"
    replay.remove()
    assert not replay.nodes


def test_the_plot_shows_each_check_and_the_blocker_on_the_real_step():
    data = _data("model_miss", checks=((0.2, False), (None, False), (0.41, False)))
    fig = window_risk_figure(data)
    (p,) = [trace for trace in fig.data if trace.name == "look-ahead p"]
    np.testing.assert_allclose(np.asarray(p.y, dtype=float), [0.2, np.nan, 0.41])
    assert list(p.x) == [5, 6, 7]
    (star,) = [trace for trace in fig.data if trace.name == "Blocker on the real transition"]
    assert (list(star.x), list(star.y)) == ([7], [0.99])
    assert [shape.y0 for shape in fig.layout.shapes] == [0.96]


def test_a_catastrophe_replay_exports_as_standalone_html():
    recorder = Recorder()
    try:
        html = recorder.export_html(CatastropheScene, _data("model_miss"))
    finally:
        recorder.stop()
    assert html.lstrip().lower().startswith("<!doctype html") and len(html) > 100_000
