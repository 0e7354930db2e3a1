"""Stops a :class:`server.throwaway_postgres.ThrowawayPostgres` whose owner died without stopping it.

``pg_ctl start`` runs the server as a daemon of its own, so a process that owns one and is killed (a
SIGTERM or SIGKILL, a CI step's timeout), whose ``with`` block therefore never exits, would leave it
running with its folder. The owner starts this module beside the server:
``python -m server.postgres_watchdog OWNER_PID PG_CTL DATA_DIR FOLDER`` as its child. It checks every
half second that it is still the owner's child (an orphan is re-parented, whatever became of the pid),
and once it is not runs ``pg_ctl stop -m immediate`` (as the ``postgres`` user
when root, as the server runs) and deletes the folder. A normal stop terminates the watchdog first.
It imports nothing of the project, so it starts in well under a second.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time

POLL_S = 0.5


def main(owner_pid: int, pg_ctl: str, data_dir: str, folder: str) -> None:
    """Wait for ``owner_pid`` to end, then stop the server of ``data_dir`` and delete ``folder``."""
    while os.getppid() == owner_pid:
        time.sleep(POLL_S)
    command = [pg_ctl, "-D", data_dir, "-m", "immediate", "-w", "stop"]
    if os.geteuid() == 0:
        command = ["runuser", "-u", "postgres", "--", *command]
    subprocess.run(command, capture_output=True, timeout=60)
    shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main(int(sys.argv[1]), *sys.argv[2:5])
