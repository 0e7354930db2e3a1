"""The files a run reads besides its config: its Blocker and the oversight data behind it, as its
``config.json`` names them so that the run can be remade (``mbhi rerun``).

Each input is recorded (:func:`input_records`) by the path it was given, that path resolved, its size,
its sha256 and, where the file says so, ``made_by``: the command that made it, with the code it ran and
the checksums of its own inputs (:func:`made_by`; ``mbhi oversee`` and ``mbhi blocker-train`` write it
into their files, the Blocker's naming its data). An archived run keeps a copy of each input of at most
:data:`KEEP_LIMIT_BYTES` beside its records under :data:`KEPT_NAMES` (a Blocker is a few hundred kB);
larger ones (a million labelled transitions) are named by checksum and by the commands that remake them.
"""

from __future__ import annotations

import shlex
from collections.abc import Mapping
from pathlib import Path

from core.checksum import file_sha256
from core.learning.code_state import probe_code_state

KEPT_NAMES: dict[str, str] = {"blocker_path": "blocker.pt", "oversight_data": "oversight.npz"}
"""Per ``TrainConfig`` field of an input file, the name its kept copy has in an archived run folder."""
KEEP_LIMIT_BYTES = 1_000_000
"""Inputs up to this size are kept beside an archived run's records; larger ones are named by checksum."""


def made_by(args: list[str], inputs: Mapping[str, str | Path] | None = None) -> dict:
    """How a file is made, for the file to carry: ``command`` (``mbhi`` and ``args``, shell-quoted), the
    code that ran it (``core.learning.code_state.CodeState.record``, less the modified files' names) and
    ``inputs``, the sha256 per named input file of the command."""
    code = probe_code_state().record()
    code.pop("modified_files")
    return {"command": shlex.join(["mbhi", *args]), **code,
            "inputs": {name: file_sha256(path) for name, path in (inputs or {}).items()}}


def _read_made_by(field: str, path: Path) -> dict | None:
    if field == "blocker_path":
        from core.models.blocker import BlockerEnsemble

        return BlockerEnsemble.made_by(path)
    from core.oversight import transitions_made_by

    return transitions_made_by(path)


def content_sha256(field: str, path: str | Path) -> str | None:
    """The checksum of what the input file ``path`` of field ``field`` holds, which a file remade by its
    ``made_by`` command shares where its bytes (the zip's timestamps, the commit it names) do not: the
    transitions of oversight data (``core.oversight.transitions_sha256``); None for a Blocker, whose
    file is kept itself."""
    if field != "oversight_data":
        return None
    from core.oversight import transitions_sha256

    return transitions_sha256(path)


def input_record(field: str, path: str | Path) -> dict:
    """What ``config.json`` records of the input file ``path`` of ``TrainConfig`` field ``field``
    (``blocker_path`` or ``oversight_data``): ``path`` as given, ``resolved``, ``bytes``, ``sha256``
    and ``made_by`` (None when the file does not say how it was made); for oversight data also
    ``content_sha256`` (:func:`content_sha256`)."""
    path = Path(path)
    record = {"path": str(path), "resolved": str(path.resolve()), "bytes": path.stat().st_size,
              "sha256": file_sha256(path), "made_by": _read_made_by(field, path)}
    content = content_sha256(field, path)
    if content is not None:
        record["content_sha256"] = content
    return record


def input_records(config) -> dict[str, dict]:
    """The records of a ``core.config.TrainConfig``'s input files, per field that names one."""
    return {field: input_record(field, getattr(config, field))
            for field in KEPT_NAMES if getattr(config, field) is not None}
