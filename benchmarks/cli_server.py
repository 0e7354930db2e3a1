"""``mbhi serve`` started as a user starts it, in a process of its own: how the tests and the bench reach a
service with several API workers, or one that must outlive a test's own process."""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path


def start_cli_server(url: str, data_dir: Path, log_path: Path, *options: str) -> tuple[subprocess.Popen, str]:
    """``mbhi serve --db URL --data-dir DIR --port 0 OPTIONS..`` in its own process, its output in
    ``log_path``; returns it and the API's URL once it says it serves (the tests, :mod:`benchmarks.server`).

    Raises:
        RuntimeError: the process ended, or said nothing of serving within 90 s; with its output.
    """
    log = open(log_path, "w+b")
    process = subprocess.Popen(
        [sys.executable, "-m", "mbhi.cli", "serve", "--db", url, "--data-dir", str(data_dir), "--port", "0", *options],
        stdout=log, stderr=subprocess.STDOUT,
    )
    deadline = time.monotonic() + 90
    while True:
        log.seek(0)
        output = log.read()
        found = re.search(rb"API:\s+(http://127\.0\.0\.1:\d+)", output)
        if found:
            return process, found.group(1).decode()
        if process.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"mbhi serve did not start: {output.decode(errors='replace')}")
        time.sleep(0.1)
