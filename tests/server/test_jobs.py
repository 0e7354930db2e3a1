"""The job runner: each job in its own OS process, supervised; crashes, cancels and restarts recorded."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest
from sqlalchemy import func, select

from data_support import add_episodes, transition_ids
from jobs_support import ENV_ID, job_status, wait_job, wait_until
from server.db import Database
from server.jobs import kinds, lifecycle
from server.jobs.runner import JobRunner, describe_exit
from server.models import Blocker, Episode, Label, Transition
from server.run_schemas import BlockerTrainRequest, GenerationRequest
from server.schemas import ProjectCreate
from server.services import blockers, generation, jobs, labels, projects, users
from server.services.demo import DemoPlan

LONG = 1_000_000  # transitions or training steps: a job that runs far longer than any of these tests



@pytest.fixture
def project_id(database) -> int:
    with database.session() as session:
        return projects.create_project(session, None, ProjectCreate(name="puck", env_id=ENV_ID)).id


@pytest.fixture
def runner(database, tmp_path):
    runner = JobRunner(database, tmp_path / "data", poll_s=0.1, heartbeat_s=0.2)
    runner.start()
    yield runner
    runner.stop(grace_s=10)


def generate(database: Database, project_id: int, n: int, **kw) -> int:
    with database.session() as session:
        return generation.start_generation(session, None, project_id, GenerationRequest(n_transitions=n, **kw)).id


def count(database: Database, model, **where) -> int:
    with database.session() as session:
        query = select(func.count()).select_from(model)
        for key, value in where.items():
            query = query.where(getattr(model, key) == value)
        return session.scalar(query)


def wait_running(database: Database, job_id: int, min_progress: float = 0.0):
    return wait_until(
        lambda: (job := job_status(database, job_id)).status == "running" and job.progress > min_progress and job,
        60,
        f"job {job_id} to run",
    )


def test_a_generation_job_runs_in_its_own_process_and_stores_its_episodes(database, project_id, runner):
    job_id = generate(database, project_id, 450, seed=3, label_with_oracle=True, start_near_obstacle_prob=1.0)
    job = wait_job(database, job_id, ("succeeded",))
    assert job.pid is not None and job.pid != os.getpid()
    assert job.progress == 1.0 and job.progress_step == job.progress_total == 450
    assert job.started_at <= job.finished_at and job.heartbeat_at is not None
    assert job.result["transitions"] == 450 and job.result["seed"] == 3
    assert count(database, Transition, project_id=project_id) == 450
    assert count(database, Episode, project_id=project_id) == job.result["episodes"] == len(job.result["episode_ids"])
    # the oracle labelled every transition, as its own labeller; starting at the obstacle finds some
    assert count(database, Label) == 450
    with database.session() as session:
        flagged = [c for _, c in labels.resolved(session, project_id, limit=1000)]
    assert sum(flagged) == job.result["oracle_catastrophes"] > 0


def test_a_killed_worker_marks_its_job_failed_with_the_signal(database, project_id, runner):
    job_id = generate(database, project_id, LONG)
    job = wait_running(database, job_id, min_progress=0.0)
    os.kill(job.pid, signal.SIGKILL)
    failed = wait_job(database, job_id, ("failed",), timeout_s=30)
    assert "killed by SIGKILL" in failed.error
    assert failed.finished_at is not None
    assert runner.running_job_ids() == []


def test_an_exception_in_the_job_is_recorded_with_its_traceback(database, runner):
    with database.session() as session:
        bad_run = jobs.enqueue(session, "train_run", {"run_id": 424242}).id
        bad_kind = jobs.enqueue(session, "no_such_kind", {}).id
    failed = wait_job(database, bad_run, ("failed",))
    assert "NotFoundError: run 424242 not found" in failed.error and "Traceback" in failed.error
    assert "unknown job kind 'no_such_kind'" in wait_job(database, bad_kind, ("failed",)).error


def test_cancel_stops_a_running_job_and_keeps_what_it_stored(database, project_id, runner):
    job_id = generate(database, project_id, LONG)
    wait_running(database, job_id, min_progress=0.0)
    wait_until(lambda: count(database, Episode, project_id=project_id) >= 2, 60, "two stored episodes")
    with database.session() as session:
        assert jobs.cancel_job(session, job_id).status == "running"  # asked; the worker stops itself
    cancelled = wait_job(database, job_id, ("cancelled",), timeout_s=30)
    assert cancelled.error is None
    assert 0 < cancelled.result["transitions"] < LONG
    assert count(database, Transition, project_id=project_id) == cancelled.result["transitions"]
    with database.session() as session, pytest.raises(Exception, match="already finished"):
        jobs.cancel_job(session, job_id)


def train_long_blocker(database: Database, project_id: int) -> int:
    """A Blocker training of a million steps (hours here) on a few labels; returns its job once it trains."""
    add_episodes(database, project_id, 2, 10)
    with database.session() as session:
        overseer = users.create_user(session, "overseer", "overseer").user
        labels.put_labels(session, overseer, [(t, i % 3 == 0) for i, t in enumerate(transition_ids(database, project_id))])
        job_id = blockers.start_blocker_training(session, None, project_id, BlockerTrainRequest(steps=LONG)).id
    wait_running(database, job_id, min_progress=0.2)  # 1 of 4: its labels read, training
    time.sleep(1.0)  # well into its steps
    return job_id


def test_cancel_stops_a_training_blocker_and_stores_no_version(database, project_id, runner):
    job_id = train_long_blocker(database, project_id)
    with database.session() as session:
        jobs.cancel_job(session, job_id)
    cancelled = wait_job(database, job_id, ("cancelled",), timeout_s=30)
    assert cancelled.error is None and 0 <= cancelled.result["stopped_at_step"] < LONG
    assert count(database, Blocker, project_id=project_id) == 0


def test_a_queued_job_cancelled_before_it_starts_never_runs(database, project_id, tmp_path):
    job_id = generate(database, project_id, 100)
    with database.session() as session:
        assert jobs.cancel_job(session, job_id).status == "cancelled"
    runner = JobRunner(database, tmp_path / "data", poll_s=0.05)
    runner.start()
    try:
        time.sleep(1.0)
    finally:
        runner.stop()
    job = job_status(database, job_id)
    assert job.status == "cancelled" and job.pid is None and job.started_at is None
    assert count(database, Episode, project_id=project_id) == 0


def test_jobs_left_running_by_a_previous_server_are_interrupted_at_start(database, project_id, tmp_path):
    job_id = generate(database, project_id, 100)
    assert lifecycle.claim(database, job_id, pid=999_999)  # a worker of a server that died
    runner = JobRunner(database, tmp_path / "data", max_concurrent=1)
    try:
        assert runner.start() == [job_id]
    finally:
        runner.stop()
    job = job_status(database, job_id)
    assert job.status == "interrupted" and "server stopped" in job.error
    # and the dead worker, should it still report, cannot overwrite that verdict
    assert not lifecycle.finish(database, job_id, 999_999, lifecycle.SUCCEEDED, result={})
    assert job_status(database, job_id).status == "interrupted"


def test_at_most_max_concurrent_jobs_run_and_the_rest_wait(database, project_id, tmp_path):
    first, second = generate(database, project_id, LONG), generate(database, project_id, 50)
    runner = JobRunner(database, tmp_path / "data", max_concurrent=1, poll_s=0.05, heartbeat_s=0.2)
    runner.start()
    try:
        wait_running(database, first)
        time.sleep(0.5)
        assert job_status(database, second).status == "queued"
        with database.session() as session:
            jobs.cancel_job(session, first)
        wait_job(database, first, ("cancelled",), timeout_s=30)
        wait_job(database, second, ("succeeded",), timeout_s=60)
    finally:
        runner.stop()


def test_a_running_job_leaves_the_database_free_for_the_api(database, project_id, runner):
    """The worker writes in short transactions: labels written beside it never wait long for the lock."""
    job_id = generate(database, project_id, LONG)
    wait_running(database, job_id)
    wait_until(lambda: count(database, Transition, project_id=project_id) >= 200, 60, "stored transitions")
    with database.session() as session:
        overseer = users.create_user(session, "o", "overseer").user
        ids = list(session.scalars(select(Transition.id).where(Transition.project_id == project_id).limit(200)))
    latencies = []
    for transition_id in ids[:60]:
        started = time.perf_counter()
        with database.session() as session:
            labels.put_label(session, overseer, transition_id, transition_id % 7 == 0)
        latencies.append(time.perf_counter() - started)
    assert job_status(database, job_id).status == "running"  # the job kept writing meanwhile
    assert max(latencies) < 2.0, f"a label write waited {max(latencies):.2f} s for the job's lock"
    with database.session() as session:
        jobs.cancel_job(session, job_id)
    wait_job(database, job_id, ("cancelled",), timeout_s=30)


# Shutdown sends each worker two SIGTERMs (the kernel's parent-death signal when the supervisor thread
# ends, then the runner's own). Rarely (three times in the full-suite runs of four sessions, never in 12
# runs of this test alone) the worker stalled and was killed: the likely cause, found since, was the
# second signal's handler waiting on the lock of a threading.Event that the first handler held inside
# Event.set (the stop flag is now a plain attribute, JobContext.request_stop). The reruns stay until
# clean CI runs confirm it; three failures in a row still fail.
def generate_long(database: Database, project_id: int) -> int:
    """A generation of ``LONG`` transitions; returns its job once it runs."""
    job_id = generate(database, project_id, LONG)
    wait_running(database, job_id)
    return job_id


def demo_long(database: Database, project_id: int) -> int:
    """The demo's pipeline with ``LONG`` oracle transitions to generate first; returns its job once it runs."""
    plan = DemoPlan(oracle_transitions=LONG)
    with database.session() as session:
        job_id = jobs.enqueue(session, kinds.DEMO, plan.model_dump(mode="json"), project_id=project_id).id
    wait_running(database, job_id)
    return job_id


# Each kind of job: how a test starts a long one, and how many steps it had done by the result it
# recorded when stopped (at least the second value). A run's shutdown (it checkpoints first) is tested in
# tests/server/test_runs.py.
SHUTDOWN_CASES = {
    kinds.GENERATE_EPISODES: (generate_long, lambda result: result["transitions"], 1),
    kinds.TRAIN_BLOCKER: (train_long_blocker, lambda result: result["stopped_at_step"], 0),
    kinds.DEMO: (demo_long, lambda result: result["generated"]["transitions"], 1),
}


def test_every_kind_of_job_has_a_shutdown_test():
    assert set(SHUTDOWN_CASES) | {kinds.TRAIN_RUN} == set(kinds.ALL)


@pytest.mark.flaky(reruns=2)
@pytest.mark.parametrize("kind", sorted(SHUTDOWN_CASES))
def test_shutdown_stops_running_jobs_as_interrupted(database, project_id, tmp_path, kind):
    start, steps_done, least = SHUTDOWN_CASES[kind]
    runner = JobRunner(database, tmp_path / "data", poll_s=0.05, heartbeat_s=0.2)
    runner.start()
    job_id = start(database, project_id)
    # a generous grace: on two loaded cores (CI) a worker once needed more than the default 10 s to
    # write its end, and was killed before it could (the job then ends interrupted without a result)
    stopper = threading.Thread(target=runner.stop, kwargs={"grace_s": 45.0})
    stopper.start()
    stopper.join(timeout=90)
    job = job_status(database, job_id)
    assert job.status == "interrupted", job.error
    assert job.result is not None, f"the worker was killed before it recorded its end: {job.error}"
    assert least <= steps_done(job.result) < LONG


def test_exit_descriptions_name_the_signal_or_code():
    assert describe_exit(-signal.SIGKILL) == "the worker process was killed by SIGKILL"
    assert "exited with code 3" in describe_exit(3)
