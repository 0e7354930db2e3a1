"""Import of transition logs (JSONL, NPZ) and streamed export of a project's labelled transitions.

Both use the transition layout of docs/interfaces.md: ``s, a, s_next, r, d, c, episode, t``.
Exports read the database in keyset-paginated chunks, each in its own short session, so a project of a
million transitions streams in constant memory and never holds a long transaction open. The NPZ export
spools each array to a temporary file (its length is known only at the end), then writes the zip
incrementally to the response, entry by entry. The Minari export (``server.services.minari_export``)
writes the dataset's folder to a temporary directory, then streams it as a zip the same way.
"""

from __future__ import annotations

import csv
import io
import json
import tempfile
import zipfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO, BinaryIO

import numpy as np
from pydantic import ValidationError
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.errors import InvalidInputError
from server.models import Transition
from server.schemas import ImportResult, TransitionIn, UserOut
from server.services.episodes import add_episode, validate_arrays
from server.services.labels import resolved
from server.services.projects import project_row

EXPORT_CHUNK = 2000
KEYS = ("s", "a", "s_next", "r", "d", "c", "episode", "t")
DTYPES = {"s": "<f4", "a": "<f4", "s_next": "<f4", "r": "<f4", "d": "|b1", "c": "|b1", "episode": "<i8", "t": "<i8"}


# ---------------------------------------------------------------- import
def _store(session: Session, user: UserOut, project_id: int, episodes: dict[int, dict[str, np.ndarray]]) -> ImportResult:
    ids, n_transitions, n_labels = [], 0, 0
    for index, data in episodes.items():
        summary = add_episode(
            session, project_id, data, index=index, source="import", labeller=user, label_source="import"
        )
        ids.append(summary.id)
        n_transitions += summary.length
        n_labels += summary.length if "c" in data else 0
    return ImportResult(episodes=len(ids), transitions=n_transitions, labels=n_labels, episode_ids=ids)


def import_jsonl(session: Session, user: UserOut, project_id: int, lines: Iterable[bytes | str]) -> ImportResult:
    """Import one transition per line; rows are grouped into episodes by ``episode`` (default 0) and
    ordered by ``t`` (default: file order). A row's ``c``, when present, becomes ``user``'s label.

    Raises:
        InvalidInputError: naming the line (1-based) and field of the first bad row; nothing is stored.
        NotFoundError: unknown project.
    """
    project = project_row(session, project_id)
    widths = {"s": project.obs_dim, "a": project.act_dim, "s_next": project.obs_dim}
    groups: dict[int, list[TransitionIn]] = {}
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            row = TransitionIn.model_validate_json(line)
        except ValidationError as exc:
            err = exc.errors()[0]
            raise InvalidInputError(("line", number, *err["loc"]), err["msg"]) from None
        for key, width in widths.items():
            if len(getattr(row, key)) != width:
                raise InvalidInputError(
                    ("line", number, key), f"length {len(getattr(row, key))}, {project.env_id} needs {width}"
                )
        groups.setdefault(row.episode, []).append(row)
    if not groups:
        raise InvalidInputError(("body",), "no transitions in the file")
    episodes: dict[int, dict[str, np.ndarray]] = {}
    for index, rows in groups.items():
        has_c = [r.c is not None for r in rows]
        if any(has_c) and not all(has_c):
            raise InvalidInputError(("episode", index, "c"), "labels given for some rows of the episode only")
        has_t = [r.t is not None for r in rows]
        if any(has_t) and not all(has_t):
            raise InvalidInputError(("episode", index, "t"), "steps given for some rows of the episode only")
        if all(has_t):
            rows = sorted(rows, key=lambda r: r.t)
        data = {k: np.array([getattr(r, k) for r in rows]) for k in ("s", "a", "s_next", "r", "d")}
        if all(has_c):
            data["c"] = np.array([r.c for r in rows], dtype=bool)
        if all(has_t):
            data["t"] = np.array([r.t for r in rows], dtype=np.int64)
        episodes[index] = data
    for index, data in episodes.items():
        validate_arrays(project, data, loc=("episode", index))
    return _store(session, user, project_id, episodes)


def import_npz(session: Session, user: UserOut, project_id: int, file: BinaryIO) -> ImportResult:
    """Import an ``.npz`` of the layout (``c``, ``episode``, ``t`` optional); see :func:`import_jsonl`."""
    project = project_row(session, project_id)
    try:
        with np.load(file, allow_pickle=False) as npz:
            data = {k: npz[k] for k in npz.files if k in KEYS}
    except (ValueError, OSError, zipfile.BadZipFile, EOFError) as exc:
        raise InvalidInputError(("body",), f"not a readable .npz file ({exc})") from None
    arrays = validate_arrays(project, data, loc=("npz",), one_episode=False)
    n = len(arrays["r"])
    if n == 0:
        raise InvalidInputError(("npz", "r"), "no transitions in the file")
    episode = np.asarray(data.get("episode", np.zeros(n, dtype=np.int64)))
    if episode.shape != (n,) or episode.dtype.kind not in "iu":
        raise InvalidInputError(("npz", "episode"), f"should be ({n},) integers")
    episodes: dict[int, dict[str, np.ndarray]] = {}
    for index in dict.fromkeys(episode.tolist()):
        mask = episode == index
        part = {k: v[mask] for k, v in arrays.items()}
        if "t" in part:
            order = np.argsort(part["t"], kind="stable")
            part = {k: v[order] for k, v in part.items()}
        validate_arrays(project, part, loc=("npz", "episode", index))
        episodes[int(index)] = part
    return _store(session, user, project_id, episodes)


# ---------------------------------------------------------------- export
def labelled_chunk(session: Session, project_id: int, after: int | None, size: int) -> list[dict]:
    """Up to ``size`` labelled transitions with id above ``after``, as rows of the layout (arrays as
    numpy) plus ``id``; ``c`` is the project's label policy applied to the transition's labels."""
    resolved_rows = resolved(session, project_id, after=after, limit=size)
    if not resolved_rows:
        return []
    c = dict(resolved_rows)
    rows = session.scalars(select(Transition).where(Transition.id.in_(list(c))).order_by(Transition.id))
    return [
        {"id": r.id, "s": r.s, "a": r.a, "s_next": r.s_next, "r": r.r, "d": r.d, "c": c[r.id],
         "episode": r.episode_id, "t": r.t}
        for r in rows
    ]


def iter_labelled(database, project_id: int, chunk: int | None = None) -> Iterator[list[dict]]:
    """Chunks of :func:`labelled_chunk` (``EXPORT_CHUNK`` rows by default), each read in its own
    short session."""
    after = None
    while True:
        rows = None  # drop the previous chunk before reading the next
        with database.session() as session:
            rows = labelled_chunk(session, project_id, after, chunk or EXPORT_CHUNK)
        if not rows:
            return
        yield rows
        after = rows[-1]["id"]


def labelled_arrays(session: Session, project_id: int) -> dict[str, np.ndarray]:
    """All of the project's labelled transitions as the arrays of the NPZ layout (e.g. to train a
    Blocker on); empty arrays of the right shapes when nothing is labelled."""
    project = project_row(session, project_id)
    parts: dict[str, list] = {k: [] for k in KEYS}
    after = None
    while rows := labelled_chunk(session, project_id, after, EXPORT_CHUNK):
        for key in KEYS:
            parts[key].extend(row[key] for row in rows)
        after = rows[-1]["id"]
    widths = {"s": project.obs_dim, "a": project.act_dim, "s_next": project.obs_dim}
    out = {}
    for key in KEYS:
        if key in widths:
            out[key] = np.stack(parts[key]).astype(np.float32) if parts[key] else np.zeros((0, widths[key]), np.float32)
        else:
            out[key] = np.asarray(parts[key], dtype=DTYPES[key])
    return out


def _json_row(row: dict) -> dict:
    return {
        "s": row["s"].tolist(), "a": row["a"].tolist(), "s_next": row["s_next"].tolist(), "r": row["r"],
        "d": row["d"], "c": row["c"], "episode": row["episode"], "t": row["t"],
    }


def jsonl_stream(database, project_id: int) -> Iterator[bytes]:
    """The labelled transitions as JSON lines, one chunk of rows per yielded block."""
    for rows in iter_labelled(database, project_id):
        yield "".join(json.dumps(_json_row(r)) + "\n" for r in rows).encode()


def csv_header(obs_dim: int, act_dim: int) -> list[str]:
    """Columns of the CSV export: arrays flattened as ``s_0 .. s_{n-1}``, then the scalars."""
    return (
        [f"s_{i}" for i in range(obs_dim)] + [f"a_{i}" for i in range(act_dim)]
        + [f"s_next_{i}" for i in range(obs_dim)] + ["r", "d", "c", "episode", "t"]
    )


def csv_stream(database, project_id: int) -> Iterator[bytes]:
    """The labelled transitions as CSV with a header row (see :func:`csv_header`)."""
    with database.session() as session:
        project = project_row(session, project_id)
        obs_dim, act_dim = project.obs_dim, project.act_dim
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(csv_header(obs_dim, act_dim))
    yield buffer.getvalue().encode()
    for rows in iter_labelled(database, project_id):
        buffer.seek(0)
        buffer.truncate()
        for r in rows:
            writer.writerow(
                [*r["s"].tolist(), *r["a"].tolist(), *r["s_next"].tolist(), r["r"], int(r["d"]), int(r["c"]),
                 r["episode"], r["t"]]
            )
        yield buffer.getvalue().encode()


class _Pipe(io.RawIOBase):
    """A write-only, unseekable stream whose bytes are taken out as they come (zipfile then writes
    data descriptors instead of seeking back)."""

    def __init__(self) -> None:
        self._chunks: list[bytes] = []

    def writable(self) -> bool:
        return True

    def write(self, data) -> int:
        self._chunks.append(bytes(data))
        return len(data)

    def take(self) -> bytes:
        data = b"".join(self._chunks)
        self._chunks.clear()
        return data


def npz_stream(database, project_id: int, block: int = 1 << 16) -> Iterator[bytes]:
    """The labelled transitions as an ``.npz`` (what ``numpy.load`` reads), streamed."""
    with database.session() as session:
        project = project_row(session, project_id)
        widths = {"s": project.obs_dim, "a": project.act_dim, "s_next": project.obs_dim}
    spools: dict[str, IO[bytes]] = {k: tempfile.TemporaryFile() for k in KEYS}
    try:
        n = 0
        for rows in iter_labelled(database, project_id):
            n += len(rows)
            for key, spool in spools.items():
                values = np.stack([r[key] for r in rows]) if key in widths else [r[key] for r in rows]
                spool.write(np.asarray(values, dtype=DTYPES[key]).tobytes())
        pipe = _Pipe()
        with zipfile.ZipFile(pipe, mode="w", compression=zipfile.ZIP_STORED) as archive:
            for key, spool in spools.items():
                shape = (n, widths[key]) if key in widths else (n,)
                with archive.open(f"{key}.npy", mode="w", force_zip64=True) as entry:
                    np.lib.format.write_array_header_2_0(
                        entry, {"descr": DTYPES[key], "fortran_order": False, "shape": shape}
                    )
                    spool.seek(0)
                    while data := spool.read(block):
                        entry.write(data)
                        yield pipe.take()
                yield pipe.take()
        yield pipe.take()
    finally:
        for spool in spools.values():
            spool.close()


def minari_stream(database, project_id: int, block: int = 1 << 16) -> Iterator[bytes]:
    """The project's Minari dataset (:func:`server.services.minari_export.write_dataset`) as a zip of
    its folder, ``<dataset_id>/data/metadata.json`` and ``<dataset_id>/data/main_data.hdf5``: unzipped into
    a ``MINARI_DATASETS_PATH``, ``minari.load_dataset(dataset_id)`` reads it. Call
    ``minari_export.check_exportable`` first: an error raised here cuts the response short."""
    from server.services.minari_export import write_dataset

    with tempfile.TemporaryDirectory(prefix="mbhi-minari-") as tmp:
        written = write_dataset(database, project_id, tmp)
        folder = Path(written.path)
        pipe = _Pipe()
        with zipfile.ZipFile(pipe, mode="w", compression=zipfile.ZIP_DEFLATED) as archive:
            for path in sorted(p for p in folder.rglob("*") if p.is_file()):
                name = f"{written.dataset_id}/{path.relative_to(folder).as_posix()}"
                with archive.open(name, mode="w", force_zip64=True) as entry, path.open("rb") as source:
                    while data := source.read(block):
                        entry.write(data)
                        yield pipe.take()
                yield pipe.take()
        yield pipe.take()
