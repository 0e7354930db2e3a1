"""server/services/results.py on a real database: a project's runs, their metrics rows written through the
run's sink, compared across seeds and banded per algorithm, a running run and a run without an episode
included."""

from __future__ import annotations

import numpy as np
import pytest

from core.evaluation.run_compare import bootstrap_interval
from data_support import ENV_ID, catastrophe_record
from server.jobs.context import JobContext
from server.jobs.db_sink import DbSink
from server.models import Run
from server.schemas import ProjectCreate
from server.services import jobs, projects, results


def _run(database, project_id: int, algo: str, seed: int, tmp_path, overrides: dict | None = None) -> DbSink:
    """A run row of the project as ``runs.launch_run`` stores it (its job queued, never run) and its sink."""
    config = {"env_id": ENV_ID, "algo": algo, "preset": "cpu", "steps": 900, "seed": seed,
              "out_dir": str(tmp_path / f"{algo}-{seed}"), "overrides": {"random_frames": 250, **(overrides or {})}}
    with database.session() as session:
        job = jobs.enqueue(session, "train_run", {}, project_id=project_id)
        run = Run(job_id=job.id, project_id=project_id, algo=algo, env_id=ENV_ID, preset="cpu", seed=seed, steps=900,
                  out_dir=config["out_dir"], config=config, code_version="0.1.0+abc1234", commit="abc1234", clean=True)
        session.add(run)
        session.flush()
        ids = job.id, run.id
    context = JobContext(job_id=ids[0], kind="train_run", config={}, seed=seed, project_id=project_id,
                         database=database, data_dir=tmp_path)
    return DbSink(context, ids[1], project_id, plan_method="grad_cem")


def _episodes(sink: DbSink, episodes: list[tuple[int, float, int]]) -> None:
    """Metrics rows as the trainer writes them at each episode end: ``(step, return, catastrophe)``."""
    total = 0
    for index, (step, ret, catastrophe) in enumerate(episodes):
        total += catastrophe
        sink.on_metrics({"step": step, "episode": index, "return": ret, "length": 100, "success": int(ret > 0),
                         "catastrophe": catastrophe, "cumulative_catastrophes": total,
                         "cumulative_interceptions": index, "lambda": float("nan"), "wall_time_s": 2.0 * (index + 1)})


@pytest.fixture
def project(database, tmp_path):
    with database.session() as session:
        made = projects.create_project(session, None, ProjectCreate(name="puck", env_id=ENV_ID))
        empty = projects.create_project(session, None, ProjectCreate(name="empty", env_id=ENV_ID))
    ddpg0, ddpg1 = (_run(database, made.id, "ddpg", seed, tmp_path) for seed in (0, 1))
    _episodes(ddpg0, [(300, -100.0, 1), (600, 50.0, 0), (900, 100.0, 0)])  # finished
    _episodes(ddpg1, [(200, -100.0, 1), (500, 0.0, 0)])  # still running
    mbhi = _run(database, made.id, "mbhi", 0, tmp_path, {"safe_threshold": 0.9})
    _episodes(mbhi, [(300, 10.0, 1), (400, -100.0, 1)])
    mbhi.on_catastrophe(catastrophe_record(399, "model_miss"))
    waiting = _run(database, made.id, "steve", 0, tmp_path)
    return made.id, empty.id, [ddpg0, ddpg1, mbhi, waiting]


def test_runs_are_compared_and_banded_per_algorithm_running_ones_included(database, project):
    project_id, _, (ddpg0, ddpg1, mbhi, waiting) = project
    with database.session() as session:
        got = results.project_results(session, project_id, window=2, points=11)
    assert got.run_ids == [ddpg0.run_id, ddpg1.run_id, mbhi.run_id] and got.waiting == [waiting.run_id]
    rows = {row["algo"]: row for row in got.rows}
    ddpg, safe = rows["ddpg"], rows["mbhi"]
    assert ddpg["seeds"] == [0, 1] and ddpg["steps"] == 500  # the running run's last episode end
    assert ddpg["final_return_mean"] == pytest.approx((75.0 + -50.0) / 2)  # last 2 episodes of each seed
    # random_frames=250: seed 0's catastrophe ended at step 300, after them; seed 1's at 200, within them
    assert ddpg["catastrophes_after_random_mean"] == 0.5 and ddpg["cumulative_catastrophes_mean"] == 1.0
    assert "attributed_catastrophes_mean" not in ddpg  # no safety layer: no causes
    assert safe["attributed_catastrophes_mean"] == 1.0 and safe["cause_model_miss_mean"] == 1.0
    assert safe["cause_blocker_miss_mean"] == 0.0 and safe["seeds"] == [0]
    assert ddpg["code_versions"] == ["0.1.0+abc1234"] and ddpg["clean"] and not ddpg["mixed"]  # the rows' code

    curves = {group.algo: group for group in got.curves}
    group = curves["ddpg"]
    np.testing.assert_allclose(group.grid, np.linspace(0, 500, 11))
    mean, low, high = group.bands["return"]
    assert np.isnan(mean[:4]).all()  # seed 1's first episode ends at step 200, seed 0's at 300
    seed0 = np.where(group.grid >= 300, -100.0, np.nan)
    seed1 = np.where(group.grid >= 500, -50.0, -100.0)
    np.testing.assert_allclose(mean[6:], ((seed0 + seed1) / 2)[6:])
    expected_low, expected_high = bootstrap_interval(np.stack([seed0[6:], seed1[6:]]))
    np.testing.assert_allclose(low[6:], expected_low)
    np.testing.assert_allclose(high[6:], expected_high)
    assert low[6] == high[6] == -100.0 and low[-1] < high[-1]  # a band where the seeds disagree
    catastrophes, _, _ = group.bands["cumulative_catastrophes"]
    np.testing.assert_allclose(catastrophes, np.where(group.grid >= 300, 1.0, np.where(group.grid >= 200, 0.5, 0.0)))
    single = curves["mbhi"].bands["return"]
    np.testing.assert_array_equal(single[1], single[0])  # one seed: the band is its line


def test_the_version_changes_with_what_the_results_are_computed_from(database, project):
    project_id, empty_id, (ddpg0, ddpg1, mbhi, waiting) = project
    with database.session() as session:
        before = results.results_version(session, project_id)
        assert results.results_version(session, project_id) == before
        assert results.results_version(session, empty_id) == ()
        nothing = results.project_results(session, empty_id)
    assert nothing.run_ids == [] and nothing.rows == [] and nothing.curves == []
    assert [entry[:2] for entry in before] == [(ddpg0.run_id, 3), (ddpg1.run_id, 2), (mbhi.run_id, 2), (waiting.run_id, 0)]
    _episodes(waiting, [(100, 1.0, 0)])
    with database.session() as session:
        after = results.results_version(session, project_id)
        assert after != before and results.project_results(session, project_id).waiting == []
    mbhi.on_catastrophe(catastrophe_record(420, "blocker_miss"))
    with database.session() as session:
        assert results.results_version(session, project_id) != after
