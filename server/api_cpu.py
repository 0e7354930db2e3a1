"""Each API process serves from one CPU: its event loop and its routes' worker threads kept together.

One interpreter runs one thread at a time (the GIL), and an API process's threads hand it to each
other several times a request: uvicorn's event loop parses the request, a worker thread runs the
route's database work, the loop writes the answer. When the kernel wakes the next thread on another
CPU, every hand-off is a cross-CPU wake-up (an interrupt; in a virtual machine an exit to the host) and
the interpreter's state arrives in that CPU's cold cache. Kept on one CPU, the threads hand over where
they are (what that saves: docs/decisions.md, "Figures behind the code's choices").

The serving thread pins itself when it starts serving, and the worker threads it starts afterwards
inherit its CPU. The job runner's supervisor, and so the training processes it starts, and the viser
view were started before and keep every CPU. A CPU is *claimed* with an ``flock`` on
``<tmp>/mbhi-api-cpu-<n>.lock``, so that the API processes of one machine (``mbhi serve --workers N``,
several servers, the tests' servers) each take a CPU of their own, the one they run on when free; a
process that ends, even by ``SIGKILL``, frees its claim with its files. Servers in containers of one
host do not see each other's claims: each starts from the CPU the scheduler gave it, and
``mbhi serve --no-pin-api``, which turns pinning off, is the setting for several replicas on one host.
With every CPU claimed, or a single CPU allowed, a process serves unpinned.
"""

from __future__ import annotations

import fcntl
import logging
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger("server.api_cpu")


def claim_path(cpu: int) -> Path:
    """The file whose ``flock`` claims ``cpu`` for one API process."""
    return Path(tempfile.gettempdir()) / f"mbhi-api-cpu-{cpu}.lock"


@dataclass
class CpuClaim:
    """The CPU a serving thread is pinned to, held until :meth:`release` (or the process's end)."""

    cpu: int
    _fd: int

    def release(self) -> None:
        """Give the CPU back for another API process to claim (the pinned threads stay where they are)."""
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


def _try_claim(cpu: int) -> int | None:
    """An open descriptor holding ``cpu``'s claim, or ``None`` if another process holds it (or its file
    cannot be opened: another user's, say)."""
    try:
        fd = os.open(claim_path(cpu), os.O_RDONLY | os.O_CREAT, 0o644)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return fd


def _current_cpu() -> int | None:
    """The CPU the calling thread runs on now (``/proc/thread-self/stat``), ``None`` where unknown."""
    try:
        return int(Path("/proc/thread-self/stat").read_text().rsplit(")", 1)[1].split()[36])
    except (OSError, IndexError, ValueError):
        return None


def pin_serving_thread() -> CpuClaim | None:
    """Pin the calling thread (and the threads it starts from now on) to an unclaimed CPU it is allowed:
    the one it runs on now, if free, else the next free one in order. Starting from the scheduler's own
    choice spreads servers that cannot see each other's claims (containers with a ``/tmp`` each) over
    the CPUs, rather than all on the first. ``None``, and nothing changed, where it is allowed one CPU
    only, every allowed CPU is claimed, or the platform has no CPU affinity (macOS, Windows)."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    allowed = sorted(os.sched_getaffinity(0))
    if len(allowed) < 2:
        return None
    now = _current_cpu()
    start = allowed.index(now) if now in allowed else 0
    for cpu in allowed[start:] + allowed[:start]:
        fd = _try_claim(cpu)
        if fd is not None:
            os.sched_setaffinity(0, {cpu})  # 0: the calling thread, on Linux
            log.info("the API serves from CPU %s", cpu)
            return CpuClaim(cpu, fd)
    log.info("every CPU this process may use is claimed by another API process: serving unpinned")
    return None


def serve_pinned(serve: Callable[[], object], pin: bool = True) -> None:
    """``serve()`` (a uvicorn server's ``run``) from the calling thread pinned to a claimed CPU
    (:func:`pin_serving_thread`; unpinned with ``pin=False``), the claim released when it returns."""
    claim = pin_serving_thread() if pin else None
    try:
        serve()
    finally:
        if claim is not None:
            claim.release()
