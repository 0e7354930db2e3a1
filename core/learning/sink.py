"""What a training run tells the outside world (docs/interfaces.md): the CLI, the server's job process
and a distributed sweep each hand :func:`core.learning.trainer.train` their own sink; the trainer knows no other."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Protocol, runtime_checkable

if TYPE_CHECKING:
    from core.safety.attribution import CatastropheRecord
    from core.safety.blocker_version import BlockerFile, BlockerVersion
    from core.safety.interception import InterceptionRecord
    from core.oversight import EpisodeData


@runtime_checkable
class RunSink(Protocol):
    """Callbacks of a run; every method must return quickly (the trainer calls them in its loop)."""

    def on_progress(self, step: int, total: int) -> None:
        """``step`` of ``total`` env steps are done."""

    def on_metrics(self, row: dict) -> None:
        """One row of metrics.csv, at every episode end."""

    def on_episode(self, episode: "EpisodeData") -> None:
        """A finished training episode (live watch)."""

    def on_interception(self, record: "InterceptionRecord") -> None:
        """An interception, once its outcome (``catastrophe_within_c``) is known."""

    def on_catastrophe(self, record: "CatastropheRecord") -> None:
        """A catastrophe after the random frames, with its cause (agents with a safety layer)."""

    def on_checkpoint(self, step: int, path: Path) -> None:
        """A checkpoint was written at ``step``."""

    def should_stop(self) -> bool:
        """True asks the trainer to checkpoint and return (cancel)."""

    def requested_blocker(self, current: "BlockerVersion") -> "BlockerFile | None":
        """Asked before every check of a run with a Blocker: another Blocker for the run to take up now,
        or None to keep ``current`` (core.safety.blocker_version)."""

    def on_blocker(self, step: int, version: "BlockerVersion") -> None:
        """The run checks with ``version`` from env step ``step`` on (its first Blocker at step 0, then
        each one it took up)."""


class NullSink:
    """A sink that ignores everything and never asks to stop."""

    def on_progress(self, step: int, total: int) -> None:
        """Ignored."""

    def on_metrics(self, row: dict) -> None:
        """Ignored."""

    def on_episode(self, episode: "EpisodeData") -> None:
        """Ignored."""

    def on_interception(self, record: "InterceptionRecord") -> None:
        """Ignored."""

    def on_catastrophe(self, record: "CatastropheRecord") -> None:
        """Ignored."""

    def on_checkpoint(self, step: int, path: Path) -> None:
        """Ignored."""

    def should_stop(self) -> bool:
        return False

    def requested_blocker(self, current: "BlockerVersion") -> "BlockerFile | None":
        """Never: the run keeps its Blocker."""
        return None

    def on_blocker(self, step: int, version: "BlockerVersion") -> None:
        """Ignored."""
