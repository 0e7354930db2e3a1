"""Training runs over the API: role checks, 404s and 422s, and a run that survives its server's death."""

from __future__ import annotations

import os
import signal

from sqlalchemy import select

from data_support import add_episodes, slow_on, transition_ids
from jobs_support import ENV_ID, TINY_RUN, client, make_users, running_service, start_cli_server, wait_until
from server.models import RunMetric


def detail_locs(response) -> list[list]:
    return [error["loc"] for error in response.json()["detail"]]


# -- role checks, unknown ids, bad bodies (the app alone, no jobs run) ------------------------------


def test_an_overseer_can_neither_launch_nor_steer_runs(api):
    pid = api.create_project()["id"]
    for path, body in [
        (f"/api/projects/{pid}/runs", {"algo": "ddpg", "steps": 10}),
        (f"/api/projects/{pid}/generate", {"n_transitions": 10}),
        (f"/api/projects/{pid}/blockers", {}),
        ("/api/runs/1/cancel", None),
        ("/api/runs/1/resume", None),
        ("/api/jobs/1/cancel", None),
    ]:
        response = api.post(path, who="overseer", json=body)
        assert response.status_code == 403, (path, response.text)
        assert "overseer" in response.json()["detail"]
    assert api.get("/api/jobs", who="overseer").status_code == 200  # reading is open to every role
    assert api.client.get("/api/jobs").status_code == 401


def test_unknown_ids_are_404(api):
    for path in ["/api/runs/999", "/api/runs/999/metrics", "/api/runs/999/interceptions", "/api/runs/999/events",
                 "/api/runs/999/latest-episode", "/api/jobs/999", "/api/interceptions/999", "/api/blockers/999",
                 "/api/projects/999/runs", "/api/projects/999/blockers"]:
        response = api.get(path)
        assert response.status_code == 404, (path, response.text)
        assert "not found" in response.json()["detail"]
    for path, body in [("/api/projects/999/runs", {"algo": "ddpg"}), ("/api/projects/999/generate", {}),
                       ("/api/projects/999/blockers", {}), ("/api/runs/999/resume", None),
                       ("/api/runs/999/cancel", None), ("/api/jobs/999/cancel", None)]:
        assert api.post(path, who="researcher", json=body).status_code == 404, path
    assert api.post("/api/interceptions/999/review", json={"verdict": "confirmed"}).status_code == 404


def test_bad_bodies_are_422_naming_the_field(api):
    pid = api.create_project()["id"]
    runs = f"/api/projects/{pid}/runs"
    for body, loc in [
        ({"algo": "sac"}, ["body", "algo"]),
        ({"algo": "ddpg", "steps": 0}, ["body", "steps"]),
        ({"algo": "ddpg", "seed": -1}, ["body", "seed"]),
        ({"algo": "ddpg", "preset": "huge"}, ["body", "preset"]),
        ({"algo": "ddpg", "colour": "red"}, ["body", "colour"]),
    ]:
        response = api.post(runs, who="researcher", json=body)
        assert response.status_code == 422 and loc in detail_locs(response), (body, response.text)
    bad_override = api.post(runs, who="researcher", json={"algo": "ddpg", "overrides": {"no_such_knob": 1}})
    assert bad_override.status_code == 422 and detail_locs(bad_override) == [["body", "overrides"]]
    assert "no_such_knob" in bad_override.json()["detail"][0]["msg"]
    wrong_type = api.post(runs, who="researcher", json={"algo": "ddpg", "overrides": {"batch_size": "many"}})
    assert wrong_type.status_code == 422 and "batch_size" in wrong_type.json()["detail"][0]["msg"]
    generate = api.post(f"/api/projects/{pid}/generate", who="researcher", json={"n_transitions": -5})
    assert generate.status_code == 422 and ["body", "n_transitions"] in detail_locs(generate)
    blocker = api.post(f"/api/projects/{pid}/blockers", who="researcher", json={"steps": 0})
    assert blocker.status_code == 422 and ["body", "steps"] in detail_locs(blocker)
    review = api.post("/api/interceptions/1/review", json={"verdict": "maybe"})
    assert review.status_code == 422 and ["body", "verdict"] in detail_locs(review)
    interceptions = api.get("/api/runs/1/interceptions", params={"outcome": "bad"})
    assert interceptions.status_code == 422 and ["query", "outcome"] in detail_locs(interceptions)


def test_safe_algorithms_need_a_blocker_and_a_blocker_needs_labels(api):
    pid = api.create_project()["id"]
    for algo in ("mbhi", "hirl"):
        response = api.post(f"/api/projects/{pid}/runs", who="researcher", json={"algo": algo})
        assert response.status_code == 409 and "needs a Blocker" in response.json()["detail"]
    response = api.post(f"/api/projects/{pid}/blockers", who="researcher", json={})
    assert response.status_code == 409 and "0 labelled catastrophes" in response.json()["detail"]


def test_a_blocker_calibrated_to_a_recall_needs_a_third_catastrophe(api, database):
    pid = api.create_project()["id"]
    add_episodes(database, pid, 1, 12)
    ids = transition_ids(database, pid)
    body = {"labels": [{"transition_id": t, "catastrophe": i < 2} for i, t in enumerate(ids)]}
    assert api.post("/api/labels", json=body).status_code == 200  # 2 catastrophes, 10 safe
    refused = api.post(f"/api/projects/{pid}/blockers", who="researcher", json={"target_recall": 0.9})
    assert refused.status_code == 409 and "needs at least 3 catastrophes" in refused.json()["detail"]
    assert api.post(f"/api/projects/{pid}/blockers", who="researcher", json={}).status_code == 202


def test_a_launched_run_records_its_full_config_and_can_be_cancelled_while_queued(api):
    pid = api.create_project(overrides={"hidden": 24})["id"]
    response = api.post(
        f"/api/projects/{pid}/runs", who="researcher",
        json={"algo": "ddpg", "steps": 50, "seed": 7, "overrides": {"batch_size": 16}, "device": "cpu"},
    )
    assert response.status_code == 202, response.text
    run = response.json()
    assert run["status"] == "queued" and run["seed"] == 7 and run["env_id"] == ENV_ID
    assert run["config"]["overrides"] == {"hidden": 24, "batch_size": 16}  # project's, then the launch's
    assert run["config"]["device"] == "cpu"  # the job process trains there (core.device)
    assert run["config"]["out_dir"].endswith(f"runs/run-{run['id']}") and run["code_version"]
    assert [r["id"] for r in api.get(f"/api/projects/{pid}/runs").json()] == [run["id"]]
    cancelled = api.post(f"/api/runs/{run['id']}/cancel", who="researcher")
    assert cancelled.status_code == 200 and cancelled.json()["status"] == "cancelled"
    assert api.post(f"/api/runs/{run['id']}/cancel", who="researcher").status_code == 409
    resumed = api.post(f"/api/runs/{run['id']}/resume", who="researcher")
    assert resumed.status_code == 202 and resumed.json()["status"] == "queued"
    assert resumed.json()["job_id"] != run["job_id"]
    assert api.post(f"/api/runs/{run['id']}/resume", who="researcher").status_code == 409  # already queued


def test_cancelling_a_running_run_checkpoints_it_for_a_resume(database, tmp_path):
    tokens = make_users(database)
    with running_service(database, tmp_path / "data") as service:
        http = client(service, tokens["researcher"])
        pid = http.post("/api/projects", json={"name": "puck", "env_id": ENV_ID}).json()["id"]
        # a long random phase: fast env steps, far more of them than the test waits for
        overrides = {**TINY_RUN, "random_frames": 1_000_000}
        run = http.post(f"/api/projects/{pid}/runs", json={"algo": "ddpg", "steps": 1_000_000, "overrides": overrides}).json()
        wait_until(lambda: http.get(f"/api/jobs/{run['job_id']}").json()["progress_step"] >= 200, 60, "the run to step")
        asked = http.post(f"/api/runs/{run['id']}/cancel")
        assert asked.status_code == 200 and asked.json()["status"] == "running"  # the trainer stops itself
        wait_until(lambda: http.get(f"/api/runs/{run['id']}").json()["status"] == "cancelled", 60, "the cancel")
        cancelled = http.get(f"/api/runs/{run['id']}").json()
        job = http.get(f"/api/jobs/{run['job_id']}").json()
        assert job["result"]["stopped"] is True and job["error"] is None
        assert 200 <= cancelled["checkpoint_step"] == job["result"]["steps"] < 1_000_000
        resumed = http.post(f"/api/runs/{run['id']}/resume")
        assert resumed.status_code == 202 and resumed.json()["job_id"] != run["job_id"]
        assert http.get(f"/api/jobs/{resumed.json()['job_id']}").json()["config"]["resume"] is True


# -- a run outlives its server ---------------------------------------------------------------------


@slow_on("postgresql")
def test_a_run_interrupted_by_its_servers_death_resumes_from_its_checkpoint(database, tmp_path):
    import httpx

    tokens = make_users(database)
    data_dir = tmp_path / "data"
    process, url = start_cli_server(database.url, data_dir, tmp_path / "serve.log", "--view-port", "0")
    try:
        http = httpx.Client(base_url=url, headers={"Authorization": f"Bearer {tokens['researcher']}"}, timeout=30)
        pid = http.post("/api/projects", json={"name": "puck", "env_id": ENV_ID}).json()["id"]
        # 300 fast random frames end the first episode (a metrics row), then DDPG learns step by step,
        # checkpointing every 20 steps.
        overrides = {**TINY_RUN, "random_frames": 300, "checkpoint_every": 20}
        run = http.post(f"/api/projects/{pid}/runs", json={"algo": "ddpg", "steps": 480, "overrides": overrides}).json()
        wait_until(
            lambda: (http.get(f"/api/runs/{run['id']}").json()["checkpoint_step"] or 0) >= 320, 120, "a checkpoint"
        )
        worker_pid = http.get(f"/api/jobs/{run['job_id']}").json()["pid"]
    finally:
        process.send_signal(signal.SIGKILL)  # the server dies; its worker notices and checkpoints
        process.wait()
    wait_until(lambda: not _alive(worker_pid), 60, "the orphaned worker to exit")
    with database.session() as session:
        before = [(m.id, m.step, m.values) for m in session.scalars(select(RunMetric).order_by(RunMetric.id))]
    assert before and before[0][1] <= 300

    with running_service(database, data_dir) as service:
        http = client(service, tokens["researcher"])
        interrupted = http.get(f"/api/runs/{run['id']}").json()
        assert interrupted["status"] == "interrupted", interrupted
        checkpoint = interrupted["checkpoint_step"]
        assert 320 <= checkpoint < 480
        resumed = http.post(f"/api/runs/{run['id']}/resume")
        assert resumed.status_code == 202, resumed.text
        job_id = resumed.json()["job_id"]
        wait_until(lambda: http.get(f"/api/jobs/{job_id}").json()["status"] not in ("queued", "running"), 120, "resume")
        job = http.get(f"/api/jobs/{job_id}").json()
        assert job["status"] == "succeeded", job["error"]
        assert job["config"]["resume"] is True
        assert job["result"]["resumed_from_step"] == checkpoint and job["result"]["steps"] == 480
        done = http.get(f"/api/runs/{run['id']}").json()
        assert done["status"] == "succeeded" and done["checkpoint_step"] == 480
    with database.session() as session:
        after = [(m.id, m.step, m.values) for m in session.scalars(select(RunMetric).order_by(RunMetric.id))]
    assert after[: len(before)] == before  # what the first attempt wrote before its checkpoint stays
    episodes = [values["episode"] for _, _, values in after]
    assert episodes == list(range(len(episodes)))  # and the resumed attempt did not start over


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (exited, not yet reaped by its new parent) counts as gone
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().split(") ", 1)[1][0] != "Z"
    except OSError:
        return False

