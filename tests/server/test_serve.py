"""server/serve.py: the whole service on a socket of its own answers without Nagle's delay."""

import time

import httpx
import pytest

from jobs_support import running_service


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_responses_do_not_wait_for_delayed_acks(database, tmp_path):
    """With Nagle's algorithm on, each response waited ~40 ms for the client's delayed ACK."""
    with running_service(database, tmp_path / "data") as service, httpx.Client(base_url=service.url) as http:
        latencies = []
        for _ in range(25):
            started = time.perf_counter()
            assert http.post("/api/labels", json={"labels": []}).status_code == 401
            latencies.append(time.perf_counter() - started)
    latencies.sort()
    assert latencies[len(latencies) // 2] < 0.02, latencies
