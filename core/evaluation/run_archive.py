"""Keep a finished run's records with the project: ``results/<task>/<run>/`` as the docs' tables read them.

:func:`archive_run` gzips a run folder's ``metrics.csv`` and ``catastrophes.jsonl`` (and
``interceptions.jsonl`` when it is small; the catastrophes' imagined states at the 3D replay's precision,
:data:`IMAGINED_STATE_DIGITS`), copies its ``summary.json`` and, last, its ``config.json``, and keeps a copy
of its small input files (its Blocker: ``core.learning.run_inputs``; not with ``keep_inputs=False``, for
runs whose inputs are kept once elsewhere and named by checksum), leaving the checkpoint behind;
``core.evaluation.run_compare`` reads the archived folder exactly as it reads the run folder.
"""

from __future__ import annotations

import gzip
import json
import shutil
from pathlib import Path

from core.checksum import file_sha256
from core.learning.run_inputs import KEEP_LIMIT_BYTES, KEPT_NAMES

GZIPPED = ("metrics.csv", "catastrophes.jsonl")
INTERCEPTIONS_LIMIT_BYTES = 2_000_000
"""Interception records larger than this (a long run's imagined rollouts and plans) stay behind."""
IMAGINED_STATE_DIGITS = 4
"""Significant digits an archived catastrophe record keeps of its window's imagined states (what the 3D
replay draws: a millimetre on the Ant's arena). They are nearly all of an MBHI record's bytes (every
transition member's rollout at each window step); the risks, actions and real states stay as the run
wrote them."""


def archive_run(run_dir: str | Path, dest: str | Path, *, overwrite: bool = False, keep_inputs: bool = True) -> list[Path]:
    """Copy the records of the run in ``run_dir`` into ``dest`` (created); returns the files written.
    ``keep_inputs=False`` keeps no copy of the run's input files (its ``config.json`` names them by sha256;
    ``mbhi rerun --blocker`` takes the file from where it is kept).

    Raises:
        ValueError: naming what is wrong: not a run folder, or ``dest`` already holds a run and
            ``overwrite`` is not set.
    """
    run_dir, dest = Path(run_dir), Path(dest)
    for name in ("config.json", "metrics.csv"):
        if not (run_dir / name).is_file():
            raise ValueError(f"{run_dir} is not a run folder: {name} is missing")
    if (dest / "config.json").exists() and not overwrite:
        raise ValueError(f"{dest} already holds an archived run; pass overwrite to replace it")
    dest.mkdir(parents=True, exist_ok=True)
    names = list(GZIPPED)
    interceptions = run_dir / "interceptions.jsonl"
    if interceptions.is_file() and interceptions.stat().st_size <= INTERCEPTIONS_LIMIT_BYTES:
        names.append(interceptions.name)
    written = [_gzip_whole(run_dir / name, dest / f"{name}.gz") for name in names if (run_dir / name).is_file()]
    # config.json last: a folder an interrupted archive left holds no run (archive it again without overwrite).
    written += [Path(shutil.copyfile(run_dir / name, dest / name)) for name in ("summary.json", "config.json")
                if (run_dir / name).is_file()]
    return written + _keep_inputs(json.loads((run_dir / "config.json").read_text()), dest, keep_inputs)


def _gzip_whole(source: Path, target: Path) -> Path:
    """Gzip ``source`` into ``target`` through a temporary file renamed at the end, so an archive killed
    midway never leaves a truncated record (catastrophe lines lean: :func:`_lean_catastrophe`)."""
    partial = target.with_name(target.name + ".part")
    with gzip.GzipFile(partial, "wb", mtime=0) as f_out:  # mtime 0: same bytes each time
        if source.name == "catastrophes.jsonl":
            f_out.writelines(_lean_catastrophe(line).encode() for line in source.read_text().splitlines(True))
        else:
            with source.open("rb") as f_in:
                shutil.copyfileobj(f_in, f_out)
    partial.replace(target)
    return target


def _lean_catastrophe(line: str) -> str:
    """One ``catastrophes.jsonl`` line with its window's imagined states at :data:`IMAGINED_STATE_DIGITS`
    significant digits (a line without them is kept as it is)."""
    record = json.loads(line) if line.strip() else {}
    steps = [step for step in record.get("window") or [] if step.get("imagined_states") is not None]
    if not steps:
        return line
    for step in steps:
        step["imagined_states"] = _significant(step["imagined_states"])
    return json.dumps(record) + "\n"


def _significant(value):
    """``value`` (nested lists of floats) at :data:`IMAGINED_STATE_DIGITS` significant digits."""
    if isinstance(value, list):
        return [_significant(item) for item in value]
    return float(f"{value:.{IMAGINED_STATE_DIGITS}g}") if isinstance(value, float) else value


def _keep_inputs(payload: dict, dest: Path, keep: bool) -> list[Path]:
    """Copy the run's small input files (``core.learning.run_inputs``: at most ``KEEP_LIMIT_BYTES``, found
    at their recorded path with their recorded sha256) into ``dest`` under their kept names; none unless
    ``keep``."""
    kept = []
    for name in KEPT_NAMES.values():  # an overwritten archive keeps no input of the run it held before
        (dest / name).unlink(missing_ok=True)
    for field, record in (payload.get("inputs") or {}).items() if keep else ():
        source = Path(record["resolved"])
        if (record["bytes"] <= KEEP_LIMIT_BYTES and source.is_file()
                and file_sha256(source) == record["sha256"]):
            kept.append(Path(shutil.copyfile(source, dest / KEPT_NAMES[field])))
    return kept
