"""Remake a run from its record (``mbhi rerun RUN_FOLDER --out DIR``): the same config, seed, device,
thread count and input files, on the code of the recorded commit, and then whether the new
``metrics.csv`` equals the record's.

A record is rerun only on the code that made it: :func:`code_refusals` names what stands in the way
(the checkout is modified, the record names no commit or a modified tree, or another commit is checked
out). Its input files (``core.learning.run_inputs``) are looked for by :func:`locate_input`, in order:
the path given on the command line (alone, when given), the copy an archived run keeps beside its
records, the recorded path resolved where the run ran, and the recorded path from the current folder;
the first one whose sha256 matches the record's is used, or, for oversight data, the first whose
transitions match the record's ``content_sha256`` (a file remade by its recorded command: the zip's
timestamps and the commit it names differ, its transitions do not).
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from pydantic import ValidationError

from core.config import TrainConfig
from core.learning.code_state import CodeState, RecordedCode, same_commit
from core.checksum import file_sha256
from core.learning.run_inputs import KEPT_NAMES, content_sha256

INPUT_LABELS: dict[str, tuple[str, str]] = {"blocker_path": ("Blocker", "--blocker"),
                                            "oversight_data": ("oversight data", "--oversight-data")}
"""Per input field, what it is called and the ``mbhi rerun`` option that names its file."""
IGNORED_COLUMNS = frozenset({"wall_time_s"})
"""Columns of ``metrics.csv`` a rerun is not expected to repeat (the clock)."""


class RerunError(ValueError):
    """A record that cannot be rerun as asked; the message says why and what to do."""


def read_payload(run_dir: Path) -> dict:
    """The ``config.json`` payload of the run folder ``run_dir``.

    Raises:
        RerunError: naming the folder when it is missing, holds no ``config.json``, or that file is not
            a run's config (JSON with a ``config`` object).
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RerunError(f"{run_dir} is not a folder")
    path = run_dir / "config.json"
    if not path.is_file():
        raise RerunError(f"{run_dir} is not a run folder: config.json is missing")
    try:
        payload = json.loads(path.read_text())
    except ValueError as error:
        raise RerunError(f"{path} is not JSON: {error}") from None
    if not isinstance(payload, dict) or not isinstance(payload.get("config"), dict):
        raise RerunError(f"{path} holds no run config (its 'config' object is missing)")
    return payload


def code_refusals(recorded: RecordedCode, current: CodeState) -> list[str]:
    """Why the checkout's code is not the code that made the record; empty when it is (the record's
    clean commit, checked out on a clean tree)."""
    refusals = []
    if current.commit is None:
        refusals.append("this is not a git checkout: the code's commit is unknown")
    elif current.modified:
        listed = ", ".join(current.modified[:5]) + (", ..." if len(current.modified) > 5 else "")
        refusals.append(f"the checkout has {len(current.modified)} modified file(s) ({listed}): commit or stash them")
    if recorded.commit is None:
        refusals.append(f"the record names no commit (code_version {recorded.version!r})")
    elif not recorded.clean:
        refusals.append(f"no commit holds the record's code ({recorded.version}: made on a modified tree, or resumed "
                        "on other code)")
    if current.commit is not None and recorded.commit is not None and not same_commit(recorded.commit, current.commit):
        refusals.append(f"the record was made at commit {recorded.commit}, the checkout is at {current.commit[:12]}: "
                        f"`git checkout {recorded.commit}` first")
    return refusals


def locate_input(run_dir: Path, field: str, record: dict | None, recorded_path: str, given: Path | None = None
                 ) -> tuple[Path, str]:
    """The file of input ``field`` (``blocker_path``, ``oversight_data``) that the record at ``run_dir``
    needs, and a note on how it was checked. ``record`` is its entry in ``config.json``'s ``inputs``
    (None for records from before they were kept: then the file cannot be verified), ``recorded_path``
    the path the run was given, ``given`` the file the user named.

    Raises:
        RerunError: naming the file needed, its checksum, where it was looked for and the command that
            remakes it, when no candidate exists with the recorded sha256.
    """
    label, option = INPUT_LABELS[field]
    if given is not None:
        candidates = [Path(given)]
    else:
        candidates = [Path(run_dir) / KEPT_NAMES[field]]
        if record is not None:
            candidates.append(Path(record["resolved"]))
        candidates.append(Path(recorded_path))
    wanted = record["sha256"] if record is not None else None
    wanted_content = (record or {}).get("content_sha256")  # oversight data: its transitions' checksum
    looked = []
    for candidate in dict.fromkeys(candidates):  # once each, in order
        if not candidate.is_file():
            looked.append(f"{candidate} (missing)")
            continue
        if wanted is None:
            return candidate, f"{label}: {candidate} (no checksum recorded: unverified)"
        found = file_sha256(candidate)
        if found == wanted:
            return candidate, f"{label}: {candidate} (sha256 {wanted[:12]}... as recorded)"
        if wanted_content is not None and content_sha256(field, candidate) == wanted_content:
            return candidate, (f"{label}: {candidate} (remade: its transitions' sha256 "
                               f"{wanted_content[:12]}... as recorded)")
        looked.append(f"{candidate} (sha256 {found[:12]}..., not the recorded one)")
    needed = f"{Path(recorded_path).name}" + (f" with sha256 {wanted}" if wanted else "")
    remake = (record or {}).get("made_by") or {}
    how = f"; remake it with `{remake['command']}`" if remake.get("command") else ""
    raise RerunError(f"the run needs its {label}, {needed}; looked at {', '.join(looked)}{how}; "
                     f"or name the file with {option}")


def rerun_config(run_dir: Path, out: Path, payload: dict, given: dict[str, Path | None]) -> tuple[TrainConfig, list[str]]:
    """The ``TrainConfig`` that remakes the record at ``run_dir`` (its ``config.json`` ``payload``) in
    ``out``, with each input file located (:func:`locate_input`; ``given``: the files the user named per
    field), and the notes on how they were found.

    Raises:
        RerunError: an input file not found, or a recorded config this code no longer accepts.
    """
    recorded = dict(payload["config"])
    inputs = payload.get("inputs") or {}
    notes = []
    for field in KEPT_NAMES:
        if recorded.get(field) is None:
            continue
        path, note = locate_input(run_dir, field, inputs.get(field), recorded[field], given.get(field))
        recorded[field] = str(path)
        notes.append(note)
    # the device the run ran on (a record from before CUDA support names none: it ran on the CPU)
    device = torch.device(payload["device"]).type if "device" in payload else recorded.get("device", "cpu")
    try:
        config = TrainConfig(**{**recorded, "out_dir": Path(out), "device": device})
    except ValidationError as error:
        problems = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" if e["loc"] else e["msg"] for e in error.errors())
        raise RerunError(f"this code does not accept the recorded config: {problems}") from None
    return config, notes


def metric_differences(record_dir: Path, rerun_dir: Path) -> list[str]:
    """Where the rerun's ``metrics.csv`` departs from the record's (gzipped or not), every column but
    :data:`IGNORED_COLUMNS` compared as written: the row counts, and the first differing row's columns.
    Empty when they are equal."""
    import csv
    import io

    from core.evaluation.run_compare import read_record, record_path

    def rows(folder: Path) -> list[dict[str, str]]:
        path = record_path(Path(folder), "metrics.csv")
        if path is None:
            raise RerunError(f"{folder} holds no metrics.csv")
        text = read_record(path)
        return [{k: v for k, v in row.items() if k not in IGNORED_COLUMNS} for row in csv.DictReader(io.StringIO(text))]

    recorded, remade = rows(record_dir), rows(rerun_dir)
    differences = []
    if len(recorded) != len(remade):
        differences.append(f"the record has {len(recorded)} episodes, the rerun {len(remade)}")
    for index, (a, b) in enumerate(zip(recorded, remade)):
        if a != b:
            columns = ", ".join(f"{key} {a.get(key)} -> {b.get(key)}" for key in sorted(set(a) | set(b)) if a.get(key) != b.get(key))
            differences.append(f"episode row {index} differs first: {columns}")
            break
    return differences
