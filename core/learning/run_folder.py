"""A run's output folder (``core.learning.trainer``'s files): whether it already holds a run, and the lock that
keeps two trainers from writing into it at once."""

from __future__ import annotations

import fcntl
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

RUN_FILES: tuple[str, ...] = ("metrics.csv", "checkpoint.pt")


class RunFolderBusy(RuntimeError):
    """Another process holds the run folder's lock."""


def holds_run(out_dir: Path) -> bool:
    """Whether ``out_dir`` holds a run's files (a fresh run would replace them)."""
    return any((Path(out_dir) / name).is_file() for name in RUN_FILES)


@contextmanager
def exclusive_run_folder(out_dir: Path, wait: bool = True) -> Iterator[None]:
    """Hold ``out_dir/.lock`` while training, so two trainers never share the folder.

    Args:
        out_dir: the run folder (created if missing).
        wait: block until the lock is free (a resumed server job waits for its previous worker to
            finish checkpointing); with ``False`` a held lock raises :class:`RunFolderBusy` at once.

    The lock goes with the process, however it ends.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with open(out_dir / ".lock", "w") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX if wait else fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RunFolderBusy(f"another trainer is writing to {out_dir}") from None
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)
