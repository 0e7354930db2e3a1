"""Stops a :class:`benchmarks.throwaway_postgres.ThrowawayPostgres` whose owner died without stopping it.

``pg_ctl start`` runs the server as a daemon of its own, so a process that owns one and is killed (a
SIGTERM or SIGKILL, a CI step's timeout), whose ``with`` block therefore never exits, would leave it
running with its folder. The owner starts this module beside the server:
``python -m benchmarks.postgres_watchdog OWNER_PID PG_CTL DATA_DIR FOLDER`` as its child (the owner's pid is
passed, not read at start: an owner dead before then is noticed too). It checks every half second
that it is still the owner's child (an orphan is re-parented, whatever became of the pid), and once
it is not runs ``pg_ctl stop -m immediate`` (as the server runs: :func:`as_server_user`) and deletes
the folder. A normal stop terminates the watchdog first. It imports nothing of the project, so it
starts in well under a second.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time

POLL_S = 0.5


def as_server_user(command: list[str]) -> list[str]:
    """``command`` as PostgreSQL's programs must run it: as the ``postgres`` user when we are root (the
    server refuses to run as root)."""
    return ["runuser", "-u", "postgres", "--", *command] if os.geteuid() == 0 else command


def main(owner_pid: int, pg_ctl: str, data_dir: str, folder: str) -> None:
    """Wait for ``owner_pid`` to end, then stop the server of ``data_dir`` and delete ``folder``."""
    while os.getppid() == owner_pid:
        time.sleep(POLL_S)
    subprocess.run(as_server_user([pg_ctl, "-D", data_dir, "-m", "immediate", "-w", "stop"]), capture_output=True, timeout=60)
    shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main(int(sys.argv[1]), *sys.argv[2:5])
