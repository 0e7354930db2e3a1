"""The whole suite's settings: under pytest-xdist (``pytest -n 2``, the README's command) each worker
computes with one thread, so that the two workers share the two cores instead of oversubscribing them
(torch's OpenMP threads spin-wait: with two threads a worker the Blocker's oracle test took 8x as long).

``sqlite_write_lock`` holds an SQLite file's write lock from another process, as a backup tool or a
second program would: the service's writers then wait out their busy timeout ("database is locked").
``small_filesystem`` mounts a size-limited tmpfs for a test to fill (as root; skipped, saying why, where
mounting is not permitted), and ``fill`` leaves it a given number of free bytes."""

import os
import shutil
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

import pytest

if os.environ.get("PYTEST_XDIST_WORKER"):
    os.environ["OMP_NUM_THREADS"] = "1"  # also the job and server processes the tests start
    import torch

    torch.set_num_threads(1)


_HOLD_WRITE_LOCK = """
import sqlite3, sys
connection = sqlite3.connect(sys.argv[1], isolation_level=None)
connection.execute("BEGIN IMMEDIATE")
print("locked", flush=True)
sys.stdin.readline()
connection.execute("ROLLBACK")
"""


@pytest.fixture
def sqlite_write_lock():
    """``with sqlite_write_lock(path):`` another process holds the write lock of the SQLite file ``path``."""

    @contextmanager
    def held(path):
        holder = subprocess.Popen([sys.executable, "-c", _HOLD_WRITE_LOCK, str(path)], stdin=subprocess.PIPE,
                                  stdout=subprocess.PIPE, text=True)
        try:
            if holder.stdout.readline().strip() != "locked":
                raise RuntimeError(f"the lock holder of {path} did not take the lock")
            yield
        finally:
            holder.communicate("\n", timeout=10)

    return held


@pytest.fixture
def small_filesystem(tmp_path):
    """``small_filesystem(megabytes)``: the folder of a fresh tmpfs of that size, unmounted after the test."""
    mounted: list[Path] = []

    def mount(megabytes: int) -> Path:
        folder = tmp_path / f"tmpfs{len(mounted)}"
        folder.mkdir()
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={megabytes}m", "tmpfs", str(folder)],
                              capture_output=True, text=True)
        if done.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs to fill (needs root and CAP_SYS_ADMIN): {done.stderr.strip()}")
        mounted.append(folder)
        return folder

    yield mount
    for folder in mounted:
        subprocess.run(["umount", "-l", str(folder)], capture_output=True)


def fill(folder: Path, leave_bytes: int = 0) -> Path:
    """Fill the filesystem of ``folder`` with one file until ``leave_bytes`` are free; returns the file."""
    filler = Path(folder) / "filler"
    free = shutil.disk_usage(folder).free
    with open(filler, "ab") as handle:
        os.posix_fallocate(handle.fileno(), 0, max(1, free - leave_bytes))
    return filler


@pytest.fixture
def filler():
    """:func:`fill`, for the tests."""
    return fill
