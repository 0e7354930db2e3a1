"""Which Blocker a run checks with: its version, stamped on every check, interception and catastrophe.

The paper trains the Blocker once, before training. Here a run can take up a new Blocker while it trains
(DESIGN.md, "Oversight during training"): the run uses one Blocker at a time, and the trainer asks its
sink before every check whether another is wanted (``core.learning.sink.RunSink.requested_blocker``).
A :class:`BlockerVersion` names a Blocker three ways: the service's Blocker row (``id``), its version
within the project (``version``), and the SHA-256 of its file (``sha256``), which a Blocker file given on
the command line, with no row, still has. Two Blockers are the same when their checksums are.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

from core.checksum import file_sha256


class BlockerVersion(BaseModel):
    """The Blocker behind a check.

    Attributes:
        id: the service's ``blockers`` row, or None (a Blocker file with no row).
        version: the row's version within its project (1, 2, ...), or None.
        sha256: the checksum of the Blocker file (hex).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    id: int | None = None
    version: int | None = None
    sha256: str = Field(min_length=64, max_length=64)

    def same_blocker(self, other: BlockerVersion) -> bool:
        """Whether ``other`` names the same weights (the same file checksum)."""
        return self.sha256 == other.sha256

    def label(self) -> str:
        """``v<version>`` where the Blocker has one, else the checksum's first 12 digits."""
        return f"v{self.version}" if self.version is not None else self.sha256[:12]


class BlockerFile(BaseModel):
    """A Blocker a run is asked to take up: its version and where its file is."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    version: BlockerVersion
    path: Path


def blocker_version_of(path: str | Path, *, id: int | None = None, version: int | None = None) -> BlockerVersion:
    """The :class:`BlockerVersion` of the Blocker file at ``path`` (its row ``id`` and ``version`` if known)."""
    return BlockerVersion(id=id, version=version, sha256=file_sha256(path))
