"""Several ``mbhi serve`` processes on one database (real uvicorn on loopback ports): the queue's soft
locks hold across them, no label is lost or doubled, each job runs in exactly one of them, and a job
whose server and worker died is found by another server's lease check and marked interrupted."""

from __future__ import annotations

import os
import signal
import threading
import time
from contextlib import ExitStack, contextmanager

import httpx
import pytest
from sqlalchemy import func, select

from data_support import add_episodes, slow_on
from jobs_support import ENV_ID, start_cli_server, wait_until
from server.models import Label, Transition
from server.schemas import ProjectCreate
from server.services import projects, users

N_SERVERS, N_OVERSEERS, N_JOBS, JOB_TRANSITIONS = 3, 8, 5, 60
LEASE_S = "5"


@contextmanager
def servers(url: str, tmp_path, n: int, *options: str):
    """``n`` API processes (no view) on the database at ``url``, each with its own data folder; yields
    ``[(base_url, process, data_dir)]`` and stops them (SIGTERM) afterwards."""
    started = []
    try:
        for k in range(n):
            data_dir = tmp_path / f"server{k}"
            process, base = start_cli_server(url, data_dir, tmp_path / f"server{k}.log", "--no-view", *options)
            started.append((base, process, data_dir))
        yield started
    finally:
        for _, process, _ in started:
            if process.poll() is None:
                process.terminate()
        for _, process, _ in started:
            try:
                process.wait(timeout=30)
            except Exception:
                process.kill()


def _overseer(base: str, token: str, project_id: int, total: int, record: list, failures: list, barrier) -> None:
    """Work the queue until all ``total`` transitions are labelled: ask, label what was given, ask again
    (an empty answer while others hold the rest: ask again shortly). Records, per item, when it was
    surely held (from the queue's answer to the label's request)."""
    with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {token}"}, timeout=120) as http:
        barrier.wait()
        for _ in range(1000):  # bounded: 200 transitions of 10 a round need 20 rounds, and a few waits
            response = http.post(f"/api/projects/{project_id}/queue", params={"n": 10})
            got = time.monotonic()
            if response.status_code != 200:
                failures.append(f"queue {response.status_code} {response.text[:200]}")
                return
            ids = [item["transition"]["id"] for item in response.json()]
            if not ids:
                if len(record) >= total:
                    return
                time.sleep(0.05)
                continue
            sent = time.monotonic()
            stored = http.post("/api/labels", json={"labels": [{"transition_id": t, "catastrophe": t % 5 == 0} for t in ids]})
            if stored.status_code != 200:
                failures.append(f"labels {stored.status_code} {stored.text[:200]}")
                return
            record.extend((t, got, sent) for t in ids)
        failures.append("the queue never ran dry")


def _held_twice(records: dict[int, list]) -> list[tuple]:
    """Transitions two overseers surely held at one time."""
    spans: dict[int, list] = {}
    for k, items in records.items():
        for tid, start, end in items:
            spans.setdefault(tid, []).append((start, end, k))
    clashes = []
    for tid, held in spans.items():
        held.sort()
        clashes += [(tid, a, b) for a, b in zip(held, held[1:]) if b[0] < a[1]]
    return clashes


@slow_on("sqlite")
def test_three_servers_eight_overseers_and_jobs_on_one_database(database, tmp_path):
    with database.session() as session:
        label_project = projects.create_project(session, None, ProjectCreate(name="labels", env_id=ENV_ID))
        job_project = projects.create_project(session, None, ProjectCreate(name="jobs", env_id=ENV_ID))
        researcher = users.create_user(session, "researcher", "researcher").token
        overseers = [users.create_user(session, f"o{k}", "overseer").token for k in range(N_OVERSEERS)]
    add_episodes(database, label_project.id, 4, 50)
    database.dispose()
    with servers(database.url, tmp_path, N_SERVERS, "--max-jobs", "2") as started:
        bases = [base for base, _, _ in started]
        job_ids = []
        for j in range(N_JOBS):  # each job asked of another server
            with httpx.Client(base_url=bases[j % N_SERVERS], headers={"Authorization": f"Bearer {researcher}"}) as http:
                response = http.post(f"/api/projects/{job_project.id}/generate", json={"n_transitions": JOB_TRANSITIONS, "seed": j})
                assert response.status_code == 202, response.text
                job_ids.append(response.json()["id"])
        records: dict[int, list] = {k: [] for k in range(N_OVERSEERS)}
        failures: list[str] = []
        barrier = threading.Barrier(N_OVERSEERS)
        threads = [
            threading.Thread(target=_overseer, args=(bases[k % N_SERVERS], token, label_project.id, 200, records[k], failures, barrier))
            for k, token in enumerate(overseers)
        ]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        with httpx.Client(base_url=bases[0], headers={"Authorization": f"Bearer {researcher}"}) as http:
            def finished():
                statuses = [http.get(f"/api/jobs/{j}").json() for j in job_ids]
                return statuses if all(s["status"] not in ("queued", "running") for s in statuses) else None

            final = wait_until(finished, 120, "the jobs to finish", poll_s=0.5)
    assert failures == []
    assert _held_twice(records) == []
    assert all(len(items) == 200 for items in records.values())  # each overseer labelled every transition once
    with database.session() as session:
        assert session.scalar(select(func.count()).select_from(Label)) == N_OVERSEERS * 200
        pairs = session.execute(select(Label.user_id, Label.transition_id)).all()
        stored = session.scalar(select(func.count()).select_from(Transition).where(Transition.project_id == job_project.id))
    assert len(set(pairs)) == len(pairs)
    assert [job["status"] for job in final] == ["succeeded"] * N_JOBS, [job["error"] for job in final]
    assert stored == N_JOBS * JOB_TRANSITIONS  # a job run twice would have stored its episodes twice
    logs = {j: [d for _, _, d in started if (d / "jobs" / f"{j}.log").exists()] for j in job_ids}
    assert all(len(found) == 1 for found in logs.values()), logs  # each started by exactly one server
    assert len({found[0] for found in logs.values()}) > 1  # and the servers shared them out


@slow_on("sqlite")
def test_a_job_whose_server_and_worker_died_is_interrupted_by_another_server(database, tmp_path):
    with database.session() as session:
        project = projects.create_project(session, None, ProjectCreate(name="p", env_id=ENV_ID))
        researcher = users.create_user(session, "researcher", "researcher").token
    database.dispose()
    auth = {"Authorization": f"Bearer {researcher}"}
    with ExitStack() as stack:
        started = stack.enter_context(servers(database.url, tmp_path, 2, "--job-lease-s", LEASE_S))
        http = stack.enter_context(httpx.Client(base_url=started[0][0], headers=auth, timeout=30))
        job_id = http.post(f"/api/projects/{project.id}/generate", json={"n_transitions": 1_000_000}).json()["id"]
        job = wait_until(lambda: (j := http.get(f"/api/jobs/{job_id}").json())["status"] == "running" and j, 60, "the job to run")
        [(doomed, survivor)] = [
            (a, b) for a, b in (started, started[::-1]) if (a[2] / "jobs" / f"{job_id}.log").exists()
        ]
        os.kill(job["pid"], signal.SIGSTOP)  # frozen: it cannot notice its server's death and stop itself
        doomed[1].send_signal(signal.SIGKILL)
        doomed[1].wait(timeout=10)
        os.kill(job["pid"], signal.SIGKILL)  # the machine is gone: server and worker, no last word from either
        killed = time.monotonic()
        other = stack.enter_context(httpx.Client(base_url=survivor[0], headers=auth, timeout=30))
        ended = wait_until(
            lambda: (j := other.get(f"/api/jobs/{job_id}").json())["status"] != "running" and j, 30, "the lease check"
        )
        waited = time.monotonic() - killed
    assert ended["status"] == "interrupted" and "worker is gone" in ended["error"], ended
    assert float(LEASE_S) - 1 <= waited <= float(LEASE_S) + 5  # by the lease, not at once
    assert not (survivor[2] / "jobs" / f"{job_id}.log").exists()  # and not started again


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_workers_option_serves_the_api_from_several_processes(database, tmp_path, monkeypatch):
    """Two API processes, each pinned to a CPU of its own (``server.api_cpu``: claims in this test's
    own temporary folder), the parent, which runs the jobs, on every CPU."""
    database.dispose()
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    with servers(database.url, tmp_path, 1, "--workers", "2") as [(base, process, _)]:
        children = wait_until(lambda: len(_children(process.pid)) >= 2 and _children(process.pid), 60, "2 API workers")
        # the workers may still be importing when they exist: a loaded machine takes seconds to answer
        with httpx.Client(base_url=base, timeout=60) as http:
            assert all(http.get("/api/health").json()["status"] == "ok" for _ in range(20))
        if hasattr(os, "sched_getaffinity") and len(os.sched_getaffinity(0)) >= 2:
            # (a worker pins itself when it loads its app; multiprocessing's own helper is a child too)
            pinned = wait_until(
                lambda: len(found := _pinned(_children(process.pid))) >= 2 and found, 60, "2 pinned API workers"
            )
            assert len(set(pinned)) == 2  # a CPU each
            assert os.sched_getaffinity(process.pid) == os.sched_getaffinity(0)
    assert len(children) >= 2


def _pinned(pids: list[int]) -> list[int]:
    """The CPUs that the processes ``pids`` pinned their main threads to (one each); a process that has
    ended meanwhile (multiprocessing's short-lived helper, a worker being replaced) is skipped."""
    cpus = []
    for pid in pids:
        try:
            mask = os.sched_getaffinity(pid)
        except ProcessLookupError:
            continue
        cpus += list(mask) if len(mask) == 1 else []
    return cpus


def _children(pid: int) -> list[int]:
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as stat:
                    if int(stat.read().rsplit(")", 1)[1].split()[1]) == pid:
                        found.append(int(entry))
            except (OSError, ValueError, IndexError):
                continue
    return found
