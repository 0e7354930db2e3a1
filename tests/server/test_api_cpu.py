"""server/api_cpu.py: each API process serves from a CPU of its own (an ``flock`` claim per CPU); the
threads the serving thread starts inherit its CPU, the job runner and the threads started before keep
every CPU, and a claim ends with its server, or its process, even killed."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import threading

import pytest

from jobs_support import running_service
from server import api_cpu
from mbhi.serve import WORKER_SETTINGS_ENV, worker_app

pytestmark = pytest.mark.skipif(
    not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2, reason="needs CPU affinity and 2 CPUs"
)


@pytest.fixture
def claims_dir(tmp_path, monkeypatch):
    """Claims in a folder of this test's own (other tests' servers claim CPUs in the real one)."""
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    return tmp_path


def _in_thread(function):
    out = {}
    thread = threading.Thread(target=lambda: out.update(result=function()))
    thread.start()
    thread.join()
    return out["result"]


def _claim_and_masks():
    """In a new thread: claim, then (the thread's CPUs, the CPUs of a thread it starts afterwards)."""
    claim = api_cpu.pin_serving_thread()
    return claim, os.sched_getaffinity(0), _in_thread(lambda: os.sched_getaffinity(0))


def _claim_every_cpu() -> list[api_cpu.CpuClaim]:
    """Claims (each from a thread of its own) until none is left."""
    claims = []
    while (claim := _in_thread(_claim_and_masks)[0]) is not None:
        claims.append(claim)
    return claims


def test_each_serving_thread_claims_a_cpu_of_its_own_until_none_is_left(claims_dir):
    allowed = sorted(os.sched_getaffinity(0))
    results = [_in_thread(_claim_and_masks) for _ in allowed]
    assert sorted(claim.cpu for claim, _, _ in results) == allowed  # each CPU once
    for claim, own, started_after in results:
        assert own == started_after == {claim.cpu}
    assert os.sched_getaffinity(0) == set(allowed)  # the test's thread, which started them, is not pinned
    unclaimed, own, _ = _in_thread(_claim_and_masks)
    assert unclaimed is None and own == set(allowed)  # every CPU claimed: serves unpinned
    results[1][0].release()
    again, own, _ = _in_thread(_claim_and_masks)
    assert again.cpu == results[1][0].cpu and own == {again.cpu}
    for claim, _, _ in results:
        claim.release()
    again.release()


def test_a_claim_starts_from_the_cpu_the_thread_runs_on(claims_dir, monkeypatch):
    allowed = sorted(os.sched_getaffinity(0))

    def current_cpu_when_pinned_to(cpu):
        os.sched_setaffinity(0, {cpu})
        return api_cpu._current_cpu()

    assert _in_thread(lambda: current_cpu_when_pinned_to(allowed[-1])) == allowed[-1]
    monkeypatch.setattr(api_cpu, "_current_cpu", lambda: allowed[-1])  # the scheduler's choice
    claims = [_in_thread(_claim_and_masks)[0] for _ in allowed]
    assert [c.cpu for c in claims] == allowed[-1:] + allowed[:-1]  # from there, then round in order
    for claim in claims:
        claim.release()


def test_a_claim_held_by_another_process_is_passed_over_and_freed_when_it_is_killed(claims_dir):
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from server.api_cpu import pin_serving_thread;"
         "print(pin_serving_thread().cpu, flush=True); time.sleep(120)"],
        stdout=subprocess.PIPE, text=True, env={**os.environ, "TMPDIR": str(claims_dir)},
    )
    try:
        held = int(holder.stdout.readline())
        others = _claim_every_cpu()
        assert sorted(c.cpu for c in others) == sorted(os.sched_getaffinity(0) - {held})
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    claim, _, _ = _in_thread(_claim_and_masks)
    assert claim.cpu == held  # freed with the killed process's files
    for c in [claim, *others]:
        c.release()


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
@pytest.mark.parametrize("pin_api", [True, False])
def test_the_service_pins_its_serving_thread_and_not_its_job_runner(database, tmp_path, claims_dir, pin_api):
    allowed = os.sched_getaffinity(0)
    with running_service(database, tmp_path / "data", pin_api=pin_api) as service:
        serving = os.sched_getaffinity(service._thread.native_id)
        supervisor = os.sched_getaffinity(service.runner._thread.native_id)
        assert supervisor == allowed
        assert (len(serving) == 1 and serving <= allowed) if pin_api else serving == allowed
    claims = _claim_every_cpu()  # the stopped service gave its CPU back
    assert sorted(c.cpu for c in claims) == sorted(allowed)
    for claim in claims:
        claim.release()


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
@pytest.mark.parametrize("pin_api", ["1", "0"])
def test_a_worker_process_app_pins_its_thread_as_its_parent_says(database, tmp_path, claims_dir, monkeypatch, pin_api):
    """``mbhi serve --workers N`` passes ``--no-pin-api`` on to its workers as ``MBHI_WORKER_PIN_API=0``."""
    for name, value in zip(WORKER_SETTINGS_ENV, (database.url, str(tmp_path / "data"), "8080", pin_api), strict=True):
        monkeypatch.setenv(name, value)
    app, own = _in_thread(lambda: (worker_app(), os.sched_getaffinity(0)))
    claim = app.state.cpu_claim
    app.state.database.dispose()
    if pin_api == "1":
        assert own == {claim.cpu}
        claim.release()
    else:
        assert claim is None and own == os.sched_getaffinity(0)
