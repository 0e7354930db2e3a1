"""Instructions the API process executes for one queue-and-label pair, counted by callgrind: immune to
the VM's speed drift, which moves the bench's timings by tens of percent from one minute to the next.

    python ir_pairs.py sqlite|pg [WARM-UP PAIRS]     # run from the tree whose code is counted

Seeds the bench's project and eight overseers in a fresh database (``seeded.py``), then serves it under
``valgrind --tool=callgrind`` (``serve_app.py``) while one client (http.client, in this process) makes
WARM-UP pairs -- ``POST /api/projects/{id}/queue?n=10`` and ``POST /api/labels`` of the ten items, the
overseers taking turns -- with callgrind's instrumentation off (start-up, imports, the statements'
first compilation and the Blocker's first scoring stay out), then PAIRS more with it on
(``callgrind_control -i on``/``off``). Prints one JSON line: the instructions a pair. Only the API
process is counted: not PostgreSQL's, not the client's.
"""
import http.client
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from seeded import seeded_database
from benchmarks.throwaway_postgres import free_port

HERE = Path(__file__).resolve().parent
PYTHON = os.path.realpath(sys.executable)  # valgrind needs the binary, not pyenv's shim


def pairs(connection: http.client.HTTPConnection, project_id: int, tokens: list[str], n: int) -> None:
    for i in range(n):
        auth = {"Authorization": f"Bearer {tokens[i % len(tokens)]}", "Content-Type": "application/json"}
        connection.request("POST", f"/api/projects/{project_id}/queue?n=10", body=b"", headers=auth)
        response = connection.getresponse()
        items = json.loads(response.read())
        assert response.status == 200 and items, (response.status, items)
        body = {"labels": [{"transition_id": item["transition"]["id"], "catastrophe": False} for item in items]}
        connection.request("POST", "/api/labels", body=json.dumps(body), headers=auth)
        response = connection.getresponse()
        written = response.read()
        assert response.status == 200, (response.status, written)


def instrumentation(state: str, pid: int) -> None:
    subprocess.run(["callgrind_control", f"--instr={state}", str(pid)], check=True, capture_output=True)


def count(url: str, project_id: int, tokens: list[str], warmup: int, n: int) -> int:
    """The instructions the served app executes for ``n`` pairs after ``warmup`` uncounted ones."""
    port, out = free_port(), Path(tempfile.mkdtemp()) / "callgrind.out"
    process = subprocess.Popen(
        ["valgrind", "--tool=callgrind", "--cache-sim=no", "--instr-atstart=no", f"--callgrind-out-file={out}",
         PYTHON, str(HERE / "serve_app.py"), url, str(port)],
        env={**os.environ, "PYTHONHASHSEED": "0"}, stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 900
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                if process.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError("the server under callgrind did not start")
                time.sleep(1)
        connection = http.client.HTTPConnection("127.0.0.1", port, timeout=600)
        pairs(connection, project_id, tokens, warmup)
        instrumentation("on", process.pid)
        pairs(connection, project_id, tokens, n)
        instrumentation("off", process.pid)
        connection.close()
        process.send_signal(signal.SIGTERM)
        process.wait(600)
    finally:
        if process.poll() is None:  # a failed pair or start: the served process must not outlive the count
            process.kill()
            process.wait()
    # "totals:" sums the counted events; "summary:" stays 0 when instrumentation starts off
    totals = next(line for line in out.read_text().splitlines() if line.startswith("totals:"))
    shutil.rmtree(out.parent)
    return int(totals.split()[1])


backend = sys.argv[1]
warmup, n = (int(a) for a in sys.argv[2:4]) if len(sys.argv) > 2 else (24, 100)
with seeded_database(backend) as (url, project_id, tokens):
    total = count(url, project_id, tokens, warmup, n)
print(json.dumps({"backend": backend, "code": os.getcwd(), "warmup": warmup, "pairs": n,
                  "millions_per_pair": round(total / n / 1e6, 3)}))
