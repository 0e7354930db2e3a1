"""Keep a finished run's records with the project: ``results/<task>/<run>/`` as the docs' tables read them.

:func:`archive_run` copies a run folder's ``config.json`` and ``summary.json`` and gzips its ``metrics.csv`` and
``catastrophes.jsonl`` (and ``interceptions.jsonl`` when it is small), keeps a copy of its small input
files (its Blocker: ``core.learning.run_inputs``; not with ``keep_inputs=False``, for runs whose inputs
are kept once elsewhere and named by checksum), leaving the checkpoint behind;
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
    written = [Path(shutil.copyfile(run_dir / name, dest / name)) for name in ("config.json", "summary.json")
               if (run_dir / name).is_file()]
    names = list(GZIPPED)
    interceptions = run_dir / "interceptions.jsonl"
    if interceptions.is_file() and interceptions.stat().st_size <= INTERCEPTIONS_LIMIT_BYTES:
        names.append(interceptions.name)
    for name in names:
        source = run_dir / name
        if not source.is_file():
            continue
        target = dest / f"{name}.gz"
        with source.open("rb") as f_in, gzip.GzipFile(target, "wb", mtime=0) as f_out:  # mtime 0: same bytes each time
            shutil.copyfileobj(f_in, f_out)
        written.append(target)
    return written + _keep_inputs(json.loads((run_dir / "config.json").read_text()), dest, keep_inputs)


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
