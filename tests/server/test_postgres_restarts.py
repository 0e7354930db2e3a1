"""PostgreSQL restarted twice (fast, then immediate, as a crash) under two overseers labelling over real
HTTP (``mbhi serve`` under uvicorn, its own process) and a short MBHI run in its job process.

What must hold (issue 41's done means): no acknowledged label is lost; every answer that is not a 2xx
carries the JSON error body; the server's log says at most two lines an outage; the run finishes, and the
metrics, interceptions and catastrophes the database holds equal its run folder's records; its progress
stream stays open through the outages. The figures
are printed (``-s``) for the docs.
"""

from __future__ import annotations

import csv
import json
import threading
import time
from pathlib import Path

import httpx
import pytest
from sqlalchemy import select

from jobs_support import ENV_ID, TINY_BLOCKER, TINY_RUN, make_users, start_cli_server, wait_until
from restartable_postgres import RestartablePostgres
from server.db import Database
from server.models import Label
from server.services import users

pytestmark = pytest.mark.slow

RUN = {**TINY_RUN, "random_frames": 300, "safe_threshold": 0.01, "release_threshold": None, "checkpoint_every": 100}


class Overseer(threading.Thread):
    """Labels the project's transitions over HTTP in a loop, as an overseer in the view would: a label
    answered 503 is kept and sent again (after ``Retry-After``, at most half a second here), in order."""

    def __init__(self, base: str, token: str, transition_ids: list[int], parity: int) -> None:
        super().__init__(daemon=True)
        self.http = httpx.Client(base_url=base, headers={"Authorization": f"Bearer {token}"}, timeout=30)
        self.ids, self.parity = transition_ids, parity
        self.acknowledged: dict[int, bool] = {}
        self.answers: dict[int, int] = {}
        self.without_json_body = 0
        self.last_ok = time.monotonic()
        self.stop = threading.Event()

    def run(self) -> None:
        k = 0
        while not self.stop.is_set():
            transition_id = self.ids[k % len(self.ids)]
            catastrophe = (k // len(self.ids) + self.parity) % 2 == 1
            answer = self.http.put(f"/api/transitions/{transition_id}/label", json={"catastrophe": catastrophe})
            self.answers[answer.status_code] = self.answers.get(answer.status_code, 0) + 1
            if answer.status_code == 200:
                self.acknowledged[transition_id] = catastrophe
                self.last_ok = time.monotonic()
                k += 1
                continue
            try:
                assert "detail" in answer.json()
            except (ValueError, AssertionError):
                self.without_json_body += 1
            time.sleep(min(float(answer.headers.get("retry-after", 1)), 0.5))  # the same label again


class ProgressStream(threading.Thread):
    """Follows the run's progress stream (server-sent events) from launch to its ``end`` event."""

    def __init__(self, http: httpx.Client, run_id: int) -> None:
        super().__init__(daemon=True)
        self.http, self.run_id = http, run_id
        self.events: list[tuple[str, dict]] = []
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            with self.http.stream("GET", f"/api/runs/{self.run_id}/events", timeout=None) as stream:
                name = None
                for line in stream.iter_lines():
                    if line.startswith("event:"):
                        name = line.split(":", 1)[1].strip()
                    elif line.startswith("data:"):
                        self.events.append((name, json.loads(line.split(":", 1)[1])))
        except BaseException as error:  # noqa: BLE001 - the test reads it
            self.error = error


def _lines(path: Path) -> list[str]:
    return path.read_text(errors="replace").splitlines()


def _outage(postgres: RestartablePostgres, mode: str, log: Path, overseers: list[Overseer]) -> dict:
    before = len(_lines(log))
    down = postgres.restart(mode, down_s=2.0)
    back = time.monotonic()
    wait_until(lambda: all(o.last_ok > back for o in overseers), 60, "the overseers' labels to be taken again")
    time.sleep(1.0)
    new = _lines(log)[before:]
    return {"mode": mode, "down_s": round(down, 1), "log_lines": new}


def _csv_metrics(path: Path) -> list[dict]:
    with open(path, newline="") as handle:
        return [{k: float(v) for k, v in row.items() if k != "wall_time_s"} for row in csv.DictReader(handle)]


def test_postgres_restarted_twice_under_labelling_and_a_run(tmp_path, postgres_programs):
    postgres = RestartablePostgres(postgres_programs)
    postgres.start()
    process = None
    try:
        database = Database(postgres.url())
        database.upgrade()
        tokens = make_users(database)
        with database.session() as session:
            tokens["overseer2"] = users.create_user(session, "overseer2", "overseer").token
        data_dir, log = tmp_path / "data", tmp_path / "serve.log"
        process, base = start_cli_server(postgres.url(), data_dir, log, "--no-view")
        researcher = httpx.Client(base_url=base, headers={"Authorization": f"Bearer {tokens['researcher']}"}, timeout=30)

        pid = researcher.post("/api/projects", json={"name": "puck", "env_id": ENV_ID}).json()["id"]
        job = researcher.post(f"/api/projects/{pid}/generate", json={
            "n_transitions": 900, "seed": 0, "start_near_obstacle_prob": 1.0, "label_with_oracle": True}).json()
        wait_job(researcher, job["id"])
        blocker = researcher.post(f"/api/projects/{pid}/blockers", json={**TINY_BLOCKER, "positive_weight": 2.0}).json()
        wait_job(researcher, blocker["id"])
        page = researcher.get(f"/api/projects/{pid}/transitions", params={"limit": 300}).json()
        transition_ids = [row["id"] for row in page["items"]]

        run = researcher.post(f"/api/projects/{pid}/runs", json={
            "algo": "mbhi", "preset": "cpu", "steps": 700, "seed": 0, "overrides": RUN}).json()
        stream = ProgressStream(researcher, run["id"])
        stream.start()
        overseers = [Overseer(base, tokens[name], transition_ids, k) for k, name in enumerate(("overseer", "overseer2"))]
        for overseer in overseers:
            overseer.start()
        progress = lambda: researcher.get(f"/api/runs/{run['id']}").json()["progress"]  # noqa: E731
        wait_until(lambda: progress() > 0, 120, "the run to train")
        outages = [_outage(postgres, "fast", log, overseers)]
        wait_until(lambda: progress() > RUN["random_frames"] / 700, 300, "the run to pass its random frames")
        outages.append(_outage(postgres, "immediate", log, overseers))
        running_through = researcher.get(f"/api/runs/{run['id']}").json()["status"]
        for overseer in overseers:
            overseer.stop.set()
            overseer.join(timeout=30)

        done = wait_until(lambda: _finished(researcher, run["id"]), 600, "the run to finish", poll_s=1.0)
        stream.join(timeout=30)
        folder = Path(done["out_dir"])
        db_metrics = researcher.get(f"/api/runs/{run['id']}/metrics", params={"limit": 10_000}).json()
        db_interceptions = researcher.get(f"/api/runs/{run['id']}/interceptions", params={"limit": 1000}).json()
        db_catastrophes = researcher.get(f"/api/runs/{run['id']}/catastrophes").json()
        stored = {name: _stored_labels(database, tokens[name], transition_ids) for name in ("overseer", "overseer2")}
        server_log = _lines(log)
        job_log = (data_dir / "jobs" / f"{done['job_id']}.log").read_text(errors="replace").splitlines()
        database.dispose()
    finally:
        if process is not None:
            process.terminate()
            process.wait(timeout=30)
        postgres.destroy()

    figures = {
        "acknowledged_label_writes": sum(o.answers.get(200, 0) for o in overseers),
        "labelled_transitions": sum(len(o.acknowledged) for o in overseers),
        "label_requests": sum(sum(o.answers.values()) for o in overseers),
        "answers": {str(code): sum(o.answers.get(code, 0) for o in overseers) for code in (200, 503)},
        "without_json_body": sum(o.without_json_body for o in overseers),
        "outages": [{"mode": o["mode"], "down_s": o["down_s"], "log_lines": len(o["log_lines"])} for o in outages],
        "run_status_during_outages": running_through,
        "run_metrics_rows": len(db_metrics),
        "run_interceptions": len(db_interceptions),
        "run_catastrophes": len(db_catastrophes),
        "server_log_during_outages": [o["log_lines"] for o in outages],
        "job_log": job_log,
    }
    print("\nfault figures:", json.dumps(figures))
    for name, overseer in zip(("overseer", "overseer2"), overseers):
        assert stored[name] == overseer.acknowledged, f"{name}'s acknowledged labels differ from the stored ones"
    assert sum(o.answers.get(503, 0) for o in overseers) > 0  # the overseers did label through the outages
    assert sum("is unavailable" in line for line in job_log) == 2  # the job saw both outages and went on
    assert set().union(*(o.answers for o in overseers)) <= {200, 503}
    assert figures["without_json_body"] == 0
    for outage in outages:
        assert len(outage["log_lines"]) <= 2, outage["log_lines"]
    assert not any("Traceback" in line for line in server_log), "\n".join(server_log[-40:])
    assert running_through == "running" and done["status"] == "succeeded", done.get("error")
    # the progress stream stayed open through both outages, to the run's end
    assert stream.error is None and stream.events[-1][0] == "end" and stream.events[-1][1]["status"] == "succeeded"
    assert [(m["step"], m["episode"], {k: float(v) for k, v in m["values"].items() if k != "wall_time_s"})
            for m in db_metrics] == [(int(r["step"]), int(r["episode"]), r) for r in _csv_metrics(folder / "metrics.csv")]
    assert len(db_interceptions) == len(_lines(folder / "interceptions.jsonl"))
    assert len(db_catastrophes) == len(_lines(folder / "catastrophes.jsonl"))


def wait_job(http: httpx.Client, job_id: int, timeout_s: float = 300) -> dict:
    """Wait for job ``job_id`` to succeed (fail naming its error otherwise)."""
    job = wait_until(lambda: _finished_job(http, job_id), timeout_s, f"job {job_id}", poll_s=0.5)
    assert job["status"] == "succeeded", job["error"]
    return job


def _finished_job(http: httpx.Client, job_id: int) -> dict | None:
    job = http.get(f"/api/jobs/{job_id}").json()
    return job if job["status"] not in ("queued", "running") else None


def _finished(http: httpx.Client, run_id: int) -> dict | None:
    run = http.get(f"/api/runs/{run_id}").json()
    return run if run["status"] not in ("queued", "running") else None


def _stored_labels(database: Database, token: str, transition_ids: list[int]) -> dict[int, bool]:
    with database.session() as session:
        user = users.user_for_token(session, token)
        rows = session.execute(select(Label.transition_id, Label.catastrophe).where(
            Label.user_id == user.id, Label.transition_id.in_(transition_ids))).all()
    return {transition_id: catastrophe for transition_id, catastrophe in rows}
