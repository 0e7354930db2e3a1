"""What code made a run: the checkout's commit and whether its tree was clean, and the same read back
from a run's ``config.json`` (new records name both; older ones only a ``code_version`` string).

:func:`probe_code_state` asks git (the one place that does); :class:`CodeState` is its answer and
:meth:`CodeState.record` the fields ``config.json`` keeps. :func:`recorded_code` reads them back from a
record of any age: ``"0.1.0+89879b5+dirty"`` is commit ``89879b5`` on a modified tree, ``"0.1.0"`` alone
an unknown commit. A record is *clean* only when its commit is known and its tree was clean: only then
can it be rebuilt from a commit.
"""

from __future__ import annotations

import subprocess
from dataclasses import dataclass
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
CODE_FOLDERS: tuple[str, ...] = ("core", "envs", "server", "labeling_ui", "migrations", "mbhi", "benchmarks")
"""The distribution's packages (pyproject.toml): an untracked file in one of them is code a run may import,
so it makes the tree dirty; untracked files elsewhere (run folders, data) do not."""


@dataclass(frozen=True)
class CodeState:
    """The code a process runs.

    Attributes:
        package: the installed ``mbhi`` version (``unknown`` when not installed).
        commit: the checkout's full commit hash; None outside a git checkout.
        modified: the paths ``git status`` reports changed (tracked files anywhere, untracked ones
            under :data:`CODE_FOLDERS`), sorted; empty for a clean tree.
    """

    package: str
    commit: str | None
    modified: tuple[str, ...] = ()

    @property
    def clean(self) -> bool:
        """Whether the code can be rebuilt from its commit: one is known and nothing is modified."""
        return self.commit is not None and not self.modified

    @property
    def version(self) -> str:
        """``package+shortcommit`` and ``+dirty`` when modified (the ``code_version`` string older records hold)."""
        if self.commit is None:
            return self.package
        return f"{self.package}+{self.commit[:7]}" + ("+dirty" if self.modified else "")

    def dirty_warning(self, runs: str = "the run") -> str | None:
        """The one line a command that starts ``runs`` prints on a modified tree; None on a clean one (or
        outside a git checkout, where there is no commit to rebuild from in the first place)."""
        if self.commit is None or not self.modified:
            return None
        count = len(self.modified)
        return (f"warning: the working tree has {count} modified file{'s' if count > 1 else ''} (git status): "
                f"{runs} will record {self.version} and cannot be rebuilt from a commit")

    def record(self) -> dict:
        """The fields ``config.json`` keeps: ``code_version`` (for old readers), ``commit``, ``clean`` and
        ``modified_files``."""
        return {"code_version": self.version, "commit": self.commit, "clean": self.clean,
                "modified_files": list(self.modified)}


def _git(root: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10)


def _modified_paths(porcelain: str) -> tuple[str, ...]:
    """The changed paths of ``git status --porcelain`` output: tracked ones, and untracked ones (``??``)
    under :data:`CODE_FOLDERS`."""
    paths = set()
    for line in porcelain.splitlines():
        status, path = line[:2], line[3:].split(" -> ")[-1].strip('"')
        if status == "??" and path.split("/", 1)[0] not in CODE_FOLDERS:
            continue
        paths.add(path)
    return tuple(sorted(paths))


def probe_code_state(root: Path = REPO_ROOT) -> CodeState:
    """The package version and, when ``root`` is a git checkout, its commit and modified files (two
    ``git`` calls)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        package = version("mbhi")
    except PackageNotFoundError:
        package = "unknown"
    try:
        commit = _git(root, "rev-parse", "HEAD")
        status = _git(root, "status", "--porcelain", "--untracked-files=normal")
    except (OSError, subprocess.SubprocessError):
        return CodeState(package, None)
    if commit.returncode != 0 or status.returncode != 0:
        return CodeState(package, None)
    return CodeState(package, commit.stdout.strip(), _modified_paths(status.stdout))


@dataclass(frozen=True)
class RecordedCode:
    """The code a record says made it.

    Attributes:
        version: its ``code_version`` string (``"unrecorded"`` when it has none).
        commit: the commit, full (new records) or short (parsed from ``code_version``); None: unknown.
        clean: whether the commit is known and the tree was clean.
    """

    version: str
    commit: str | None
    clean: bool


def parse_code_version(text: str) -> tuple[str | None, bool]:
    """``(commit, dirty)`` of a ``code_version`` string: ``"0.1.0+89879b5+dirty"`` is
    ``("89879b5", True)``, ``"0.1.0"`` is ``(None, False)`` (no commit recorded)."""
    parts = text.split("+")
    dirty = parts[-1] == "dirty"
    commits = [part for part in parts[1:] if part != "dirty"]
    return (commits[0] if commits else None), dirty


_CODE_KEYS = ("code_version", "commit", "clean")


def earlier_code(previous: dict, now: dict) -> list[dict]:
    """For a resumed run's ``config.json``: the code of its earlier stretches (``previous``, the payload
    it had, and that payload's own ``earlier_code``) that differs from ``now`` (:meth:`CodeState.record`),
    each as its ``code_version``, ``commit`` and ``clean``, once."""
    seen = [*previous.get("earlier_code", []), {key: previous.get(key) for key in _CODE_KEYS}]
    current = {key: now.get(key) for key in _CODE_KEYS}
    distinct: list[dict] = []
    for code in seen:
        if code != current and code not in distinct:
            distinct.append(code)
    return distinct


def recorded_code(payload: dict) -> RecordedCode:
    """What ``config.json``'s payload says of its code: the ``commit`` and ``clean`` fields where it has
    them, else parsed from ``code_version`` (an unknown commit is not clean). A run resumed on other
    code than it started with (``earlier_code``) is not clean: no one commit rebuilds it."""
    version = payload.get("code_version") or "unrecorded"
    if "commit" in payload and "clean" in payload:
        commit = payload["commit"]
        clean = bool(payload["clean"]) and commit is not None and not payload.get("earlier_code")
        return RecordedCode(version, commit, clean)
    commit, dirty = parse_code_version(version)
    return RecordedCode(version, commit, commit is not None and not dirty)


def same_commit(a: str | None, b: str | None) -> bool:
    """Whether two commit hashes (full or abbreviated) name the same commit; an unknown one matches none."""
    return a is not None and b is not None and (a.startswith(b) or b.startswith(a))


def distinct_commits(commits: list[str | None]) -> list[str | None]:
    """The commits among ``commits`` that :func:`same_commit` tells apart, the longest spelling of each,
    sorted (None, an unknown commit, last: it is counted once, as one more version)."""
    known: list[str] = []
    for commit in sorted((c for c in commits if c is not None), key=len, reverse=True):
        if not any(same_commit(commit, seen) for seen in known):
            known.append(commit)
    return sorted(known) + ([None] if None in commits else [])
