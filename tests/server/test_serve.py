"""mbhi/serve.py: the whole service on a socket of its own answers without Nagle's delay, and its 3D
view listens on the interface its API listens on."""

import socket
import time
from pathlib import Path

import httpx
import pytest

from jobs_support import running_service
from mbhi.serve import Service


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


def _listening_addresses(port: int) -> set[str]:
    """The IPv4 addresses with a socket listening on TCP ``port`` (Linux's /proc/net/tcp)."""
    found = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        address, hex_port = local.split(":")
        if state == "0A" and int(hex_port, 16) == port:  # 0A: LISTEN
            found.add(socket.inet_ntoa(bytes.fromhex(address)[::-1]))
    return found


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
@pytest.mark.parametrize("host", ["127.0.0.1", "0.0.0.0"])
def test_the_view_listens_where_the_api_listens(database, tmp_path, host):
    """``mbhi serve``'s default keeps the API on loopback; the view used to listen on every interface
    whatever ``--host`` said."""
    service = Service(database, tmp_path / "data", host=host, port=0, view_port=0).start()
    try:
        assert service.view is not None, service.view_error
        assert _listening_addresses(service.port) == {host}
        assert _listening_addresses(service.view.port) == {host}
    finally:
        service.stop()
