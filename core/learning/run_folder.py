"""A run's output folder (``core.learning.trainer``'s files): whether it already holds a run, the lock that
keeps two trainers from writing into it at once, and writes that a full disk or a kill cannot tear.

A record is appended as one whole line or not at all (:func:`append_line`: a short write is cut back);
a file replaced is written beside it, flushed to the disk and renamed over it (:func:`write_atomic`), so
the last good checkpoint stays until a whole new one exists; a torn last line (the process killed in
the middle of one) is dropped when a resume cuts a file back to its checkpoint (:func:`cut_lines`). A
full disk stops the run with :class:`RunFolderFull`, naming the file and the folder.
"""

from __future__ import annotations

import errno
import fcntl
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO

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


class RunFolderFull(OSError):
    """The run folder's disk is full: ``path`` was not written (what was there before is kept)."""

    def __init__(self, path: Path, action: str) -> None:
        super().__init__(
            errno.ENOSPC,
            f"the disk of the run folder {Path(path).parent} is full: {action} {Path(path).name} failed and was "
            "undone (the last checkpoint and every whole record are kept); free space and resume the run",
        )
        self.path = Path(path)

    def __str__(self) -> str:
        return self.strerror


def out_of_space(error: BaseException | None) -> bool:
    """Whether ``error``, or an error it was raised from, is a full disk (``ENOSPC``, ``EDQUOT``)."""
    while error is not None:
        if isinstance(error, OSError) and error.errno in (errno.ENOSPC, errno.EDQUOT):
            return True
        error = error.__cause__ or error.__context__
    return False


def append_line(path: Path, line: str) -> None:
    """Append ``line`` (a newline is added) to ``path`` whole, or leave the file as it was.

    Raises:
        RunFolderFull: the disk is full (the file is cut back to its size before).
    """
    data = (line if line.endswith("\n") else line + "\n").encode("utf-8")
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        size = os.fstat(fd).st_size
        try:
            written = os.write(fd, data)
            if written != len(data):  # a short write: the disk filled during it
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        except OSError as error:
            os.ftruncate(fd, size)
            if out_of_space(error):
                raise RunFolderFull(path, "appending a line to") from error
            raise
    finally:
        os.close(fd)


def write_atomic(path: Path, write: Callable[[BinaryIO], None]) -> None:
    """Write ``path`` through ``write(file)`` into ``path.tmp``, flush it to the disk, rename it over ``path``.

    Raises:
        RunFolderFull: the disk filled; the half-written ``.tmp`` is removed and ``path`` is untouched.
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException as error:
        tmp.unlink(missing_ok=True)
        if out_of_space(error):
            raise RunFolderFull(path, "writing") from error
        raise
    try:  # the rename itself reaches the disk with the folder's entry
        folder = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(folder)
    finally:
        os.close(folder)


def cut_lines(path: Path, keep: int) -> None:
    """Keep the first ``keep`` whole lines of ``path`` (what a checkpoint counted); a torn last line,
    written when the process was killed, is not a line.

    Raises:
        FileNotFoundError: ``path`` is missing.  ValueError: it has fewer whole lines than ``keep``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"cannot resume: {path} is missing")
    data = path.read_bytes()
    lines = data.splitlines(keepends=True)
    if lines and not lines[-1].endswith(b"\n"):
        lines.pop()
    if len(lines) < keep:
        raise ValueError(f"cannot resume: {path} has {len(lines)} whole lines, the checkpoint expects {keep}")
    kept = b"".join(lines[:keep])
    if kept != data:
        write_atomic(path, lambda handle: handle.write(kept))
