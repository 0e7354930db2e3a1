"""``mbhi serve --demo``: a project to label at once, and a pipeline of jobs that ends in a run."""

from __future__ import annotations

import pytest

from jobs_support import TINY_BLOCKER, TINY_RUN, running_service, wait_job
from server.run_schemas import BlockerTrainRequest, RunLaunch
from server.services import blockers, labels, runs, users
from server.services.demo import DemoPlan, seed_demo

TINY_PLAN = DemoPlan(
    label_transitions=300,
    oracle_transitions=900,
    start_near_obstacle_prob=1.0,
    blocker=BlockerTrainRequest(**TINY_BLOCKER),
    run=RunLaunch(algo="mbhi", preset="cpu", steps=320, overrides={**TINY_RUN, "random_frames": 300, "safe_threshold": 0.01, "release_threshold": None}),
)


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)  # its jobs run on PostgreSQL in test_e2e
def test_the_demo_seeds_a_labelling_project_and_a_run_with_interceptions(database, tmp_path):
    with running_service(database, tmp_path / "data") as service:
        seeded = seed_demo(database, TINY_PLAN)
        with database.session() as session:
            overseer = users.user_for_token(session, seeded.overseer_token)
            assert overseer is not None and overseer.role == "overseer"
        label_job, demo_job = seeded.job_ids
        wait_job(database, label_job, ("succeeded",))
        with database.session() as session:
            progress = labels.progress(session, overseer, seeded.label_project_id)
        assert progress.total == 300 and progress.labelled == 0  # for a person to label

        result = wait_job(database, demo_job, ("succeeded",), timeout_s=120).result
        assert result["generated"]["transitions"] == 900 and result["generated"]["oracle_catastrophes"] >= 2
        with database.session() as session:
            (blocker,) = blockers.list_blockers(session, seeded.oracle_project_id)
            run = runs.get_run(session, result["run_id"])
        assert blocker.id == result["blocker"]["blocker_id"] == run.blocker_id
        wait_job(database, run.job_id, ("succeeded",), timeout_s=120)
        assert _interceptions(database, run.id) > 0

        again = seed_demo(database, TINY_PLAN)  # idempotent: same projects, no new jobs, fresh tokens
        assert (again.label_project_id, again.oracle_project_id) == (seeded.label_project_id, seeded.oracle_project_id)
        assert again.job_ids == [] and again.overseer_token != seeded.overseer_token


def _interceptions(database, run_id: int) -> int:
    from server.services import interceptions

    with database.session() as session:
        return len(interceptions.list_interceptions(session, run_id))


def test_the_default_demo_plan_survives_the_trip_through_the_jobs_config():
    plan = DemoPlan()
    assert DemoPlan(**plan.model_dump(mode="json")) == plan
    assert plan.run.algo == "mbhi" and plan.run.steps > plan.run.overrides["random_frames"]
