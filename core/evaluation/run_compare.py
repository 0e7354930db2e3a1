"""Compare training runs across seeds: the paper's Figures 5 and 6 as a table (and curves).

A run's results are computed from its records (:class:`RunRecords`): ``config.json``'s payload (env,
algorithm, seed, the resolved hyper-parameters), the rows of ``metrics.csv`` (one per episode) and, for
runs with a safety layer, how many of its attributed catastrophes had each cause. A run folder is what
:func:`core.learning.trainer.train` writes, or an archived copy of it as ``results/`` keeps them, with
``metrics.csv.gz`` and ``catastrophes.jsonl.gz`` gzipped; :func:`read_run` reads its records (the service
builds the same records from its database, ``server.services.results``). :func:`summarize` makes a
:class:`RunResult` of them and :func:`load_run` reads a folder's; :func:`compare` groups runs by
``(env, algo)`` and reports the code versions each group's runs were made by (:func:`code_versions`:
mixed when they span commits, not clean when one ran on a modified tree or an unknown commit) and, over seeds, the mean, the standard deviation and a 95% bootstrap interval of
the mean (:func:`bootstrap_interval`) of the final return and success rate (means over each run's last
``window`` episodes), of the cumulative catastrophes, the catastrophes after the random frames, the
interceptions and the wall time at the run's end; for runs with a safety layer, also of each cause of
``core.safety.attribution``; :func:`by_stretch` gives the return and the success rate along the way.
:func:`metric_curves` resamples a run's metrics rows on a common step grid for plotting (return over a
moving window of episodes, Figure 5; cumulative catastrophes, Figure 6),
:func:`band` gives the seeds' mean and interval at each grid step, and :func:`group_curves` does both for
every ``(env, algo, variant)``.
"""

from __future__ import annotations

import csv
import glob
import gzip
import io
import json
from collections import defaultdict
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.stats
from pydantic import BaseModel

from core.learning.code_state import distinct_commits, recorded_code
from core.safety.attribution import CAUSES, block_began_in_window


class RunResult(BaseModel):
    """One run's end state (see the module docstring)."""

    out_dir: Path
    env_id: str
    algo: str
    seed: int
    overrides: dict = {}  # the run's hyper-parameter overrides (its variant, where runs of one algorithm differ)
    step_budget: int | None = None  # the steps the run was launched (or resumed) for; None: not recorded
    steps: int
    episodes: int
    final_return: float
    final_success: float
    cumulative_catastrophes: int
    catastrophes_after_random: int  # those after the random frames of Algorithm 2 (the learner's own)
    cumulative_interceptions: int
    wall_time_s: float  # the run's training time (summed over its resumes)
    catastrophe_causes: dict[str, int] | None = None  # per cause, after the random frames; None: no safety layer
    late_blocks: int | None = None  # of those blocked and not saved, the ones blocked first inside their window
    hyperparams: dict = {}  # the resolved hyper-parameters config.json records (the database's runs: random_frames only)
    blocker: str | None = None  # the file name of the Blocker the run checked with (mbhi, hirl); None: none recorded
    code_version: str = "unrecorded"  # the code that made it (core.learning.code_state.recorded_code)
    commit: str | None = None  # its commit, full or abbreviated; None: unknown
    clean: bool = False  # whether that commit is known and its tree was clean (the run can be rebuilt)
    overseen_online: bool = False  # whether it took up a new Blocker while it trained (:func:`blocker_changes`)


def record_path(out_dir: Path, name: str) -> Path | None:
    """``out_dir/name``, or its gzipped copy ``name.gz``; None when neither exists."""
    for path in (out_dir / name, out_dir / f"{name}.gz"):
        if path.is_file():
            return path
    return None


def read_record(path: Path) -> str:
    """The text of a run record, gunzipped if its name ends in ``.gz``."""
    if path.suffix == ".gz":
        with gzip.open(path, "rt", newline="") as f:
            return f.read()
    return path.read_text()


_NO_EPISODE = "{} has no finished episode in metrics.csv yet"


@dataclass(frozen=True)
class RunRecords:
    """What a run's results are computed from, wherever the run is kept (a folder, the service's database).

    Attributes:
        out_dir: where the run writes (or wrote) its files.
        config: ``config.json``'s payload: ``{"config": TrainConfig dump, "hyperparams": {...}}``
            (``hyperparams`` may name only ``random_frames``).
        metrics: the rows of ``metrics.csv`` in step order (strings from a file, numbers from the database).
        causes: per cause of ``core.safety.attribution``, how many of its catastrophes after the random
            frames had it; None for a run without a safety layer.
        late_blocks: how many of its ``blocked_not_saved`` catastrophes were blocked first inside their
            window, fewer than C steps before (``core.safety.attribution.block_began_in_window``); None
            where the records do not say (a run without a safety layer, the service's database).
    """

    out_dir: Path
    config: dict
    metrics: Sequence[Mapping]
    causes: dict[str, int] | None = None
    late_blocks: int | None = None


def _read_metrics(out_dir: Path) -> tuple[dict, list[dict[str, str]]]:
    """``config.json``'s whole payload and the rows of ``metrics.csv``."""
    config_path, metrics_path = out_dir / "config.json", record_path(out_dir, "metrics.csv")
    for name, path in (("config.json", config_path if config_path.is_file() else None), ("metrics.csv", metrics_path)):
        if path is None:
            raise ValueError(f"{out_dir} is not a run folder: {name} is missing")
    config = json.loads(config_path.read_text())
    rows = list(csv.DictReader(io.StringIO(read_record(metrics_path), newline="")))
    return config, rows


def read_run(out_dir: str | Path) -> RunRecords:
    """A run folder's records (``config.json``, ``metrics.csv`` and ``catastrophes.jsonl``, or their
    gzipped copies).

    Raises:
        ValueError: naming the folder (or the record), when it is not a run folder or a record is malformed.
    """
    out_dir = Path(out_dir)
    config, rows = _read_metrics(out_dir)
    causes, late_blocks = _read_catastrophes(out_dir)
    return RunRecords(out_dir=out_dir, config=config, metrics=rows, causes=causes, late_blocks=late_blocks)


def summarize(records: RunRecords, window: int = 20) -> RunResult:
    """A run's end state from its records; the final return and success rate are means over its last
    ``window`` episodes.

    Raises:
        ValueError: when ``window`` is below 1 or the run has no finished episode.
    """
    if window < 1:
        raise ValueError(f"window must be at least 1 episode, got {window}")
    rows = records.metrics
    if not rows:
        raise ValueError(_NO_EPISODE.format(records.out_dir))
    config = records.config["config"]
    code = recorded_code(records.config)
    random_frames = int(records.config.get("hyperparams", {}).get("random_frames", 0))
    last = rows[-window:]
    return RunResult(
        out_dir=records.out_dir, env_id=config["env_id"], algo=config["algo"], seed=int(config["seed"]),
        overrides=config.get("overrides", {}), step_budget=config.get("steps"),
        steps=int(rows[-1]["step"]), episodes=len(rows),
        final_return=float(np.mean([float(r["return"]) for r in last])),
        final_success=float(np.mean([float(r["success"]) for r in last])),
        cumulative_catastrophes=int(rows[-1]["cumulative_catastrophes"]),
        # a catastrophe ends its episode, so one at run step s (random while s < N_0) ends a row at s + 1
        catastrophes_after_random=sum(int(r["catastrophe"]) for r in rows if int(r["step"]) > random_frames),
        cumulative_interceptions=int(rows[-1]["cumulative_interceptions"]),
        wall_time_s=float(rows[-1]["wall_time_s"]),
        catastrophe_causes=records.causes,
        late_blocks=records.late_blocks,
        hyperparams=records.config.get("hyperparams", {}),
        blocker=Path(config["blocker_path"]).name if config.get("blocker_path") else None,
        code_version=code.version, commit=code.commit, clean=code.clean, overseen_online=bool(blocker_changes(rows)),
    )


def load_run(out_dir: str | Path, window: int = 20) -> RunResult:
    """Read a run folder (:func:`read_run`) and :func:`summarize` it.

    Raises:
        ValueError: naming the folder, when it is not a run folder or has no finished episode.
    """
    return summarize(read_run(out_dir), window)


def _read_catastrophes(out_dir: Path) -> tuple[dict[str, int] | None, int | None]:
    """How many of the run's attributed catastrophes (``catastrophes.jsonl``) had each cause, and how many
    of those blocked and not saved were blocked first inside their window (:attr:`RunRecords.late_blocks`);
    ``(None, None)`` without the record."""
    path = record_path(out_dir, "catastrophes.jsonl")
    if path is None:
        return None, None
    counts = dict.fromkeys(CAUSES, 0)
    late_blocks = 0
    for number, line in enumerate(read_record(path).splitlines(), start=1):
        try:
            record = json.loads(line)
            cause = record["cause"]
            if cause == "blocked_not_saved":
                late_blocks += block_began_in_window([bool(step["blocked"]) for step in record["window"]])
        except (ValueError, KeyError, TypeError):
            raise ValueError(f"{path}, line {number}: not a catastrophe record") from None
        if cause not in counts:
            raise ValueError(f"{path}, line {number}: unknown cause {cause!r}")
        counts[cause] += 1
    return counts, late_blocks


def find_runs(paths: Iterable[str | Path]) -> list[Path]:
    """Run folders among ``paths``: a path holding ``metrics.csv`` (or ``metrics.csv.gz``) is one;
    otherwise the folders below it that hold one are, at any depth (a sweep's parent folder, or
    ``results/`` with a folder per task). A path that does not exist but holds a glob pattern
    (``results/PuckWorld-H/algos/mbhi-*``) stands for the paths it matches, so that the docs' table
    commands read the same without a shell.

    Raises:
        ValueError: naming a path that is neither, or a pattern that matches nothing.
    """
    found: list[Path] = []
    for path in _expand(map(Path, paths)):
        if record_path(path, "metrics.csv") is not None:
            found.append(path)
            continue
        children = []
        if path.is_dir():
            children = sorted({m.parent for name in ("metrics.csv", "metrics.csv.gz") for m in path.rglob(name)})
        if not children:
            raise ValueError(f"{path} is neither a run folder nor a folder of run folders")
        found.extend(children)
    return found


def _expand(paths: Iterable[Path]) -> Iterable[Path]:
    """Each path, or the sorted matches of a glob pattern that is not itself a path."""
    for path in paths:
        if path.exists() or not glob.has_magic(str(path)):
            yield path
            continue
        matches = sorted(glob.glob(str(path)))
        if not matches:
            raise ValueError(f"{path} matches no folder")
        yield from map(Path, matches)


CONFIDENCE = 0.95
BOOTSTRAP_RESAMPLES = 9999


def bootstrap_interval(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The 95% percentile-bootstrap interval of the mean over seeds (axis 0), by ``scipy.stats.bootstrap``
    with a fixed generator, so that a table prints the same interval every time.

    The percentile method, as ``rliable`` uses for few runs: BCa's acceleration is undefined for a
    handful of seeds that agree. With 3 seeds the interval spans little less than their range; it is
    honest about how little 3 seeds say, not a claim of precision.

    Args:
        values: ``(seeds,)`` or ``(seeds, points)``; at least 2 seeds.

    Returns:
        ``(low, high)``, each of shape ``values.shape[1:]``.
    """
    values = np.asarray(values, dtype=float)
    if len(values) < 2:
        raise ValueError(f"a bootstrap interval needs at least 2 seeds, got {len(values)}")
    result = scipy.stats.bootstrap(
        (values,), np.mean, axis=0, vectorized=True, confidence_level=CONFIDENCE, n_resamples=BOOTSTRAP_RESAMPLES,
        method="percentile", rng=np.random.default_rng(0),
    )
    return result.confidence_interval.low, result.confidence_interval.high


def _statistics(name: str, values: list[float]) -> dict[str, float | None]:
    """``<name>_mean``, ``_std`` and the bootstrap interval ``_ci_low``, ``_ci_high`` (None for one seed)."""
    low, high = bootstrap_interval(values) if len(values) > 1 else (None, None)
    return {
        f"{name}_mean": float(np.mean(values)), f"{name}_std": float(np.std(values)),
        f"{name}_ci_low": None if low is None else float(low), f"{name}_ci_high": None if high is None else float(high),
    }


def band(values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The seeds' mean and 95% bootstrap interval (:func:`bootstrap_interval`) at each point of curves
    ``(seeds, points)``; NaN where a seed has no value yet (before its first episode ended), and the
    interval is the mean itself for a single seed."""
    values = np.asarray(values, dtype=float)
    mean = np.full(values.shape[1], np.nan)
    low, high = mean.copy(), mean.copy()
    seen = ~np.isnan(values).any(axis=0)
    if seen.any():
        mean[seen] = values[:, seen].mean(axis=0)
        if len(values) > 1:
            low[seen], high[seen] = bootstrap_interval(values[:, seen])
        else:
            low[seen], high[seen] = mean[seen], mean[seen]
    return mean, low, high


def variant_labels(results: list[RunResult]) -> list[str]:
    """Each run's variant: the overrides in which runs of its ``(env_id, algo)`` differ, as
    ``key=value`` pairs (``""`` where all runs of that algorithm share their overrides), ``steps=N``
    where their step budgets differ (a run resumed to a longer budget is not a seed of the shorter one),
    ``blocker=NAME`` where they checked with Blocker files of different names (a remade Blocker),
    ``overseen_online=True`` for runs that took up a new Blocker while they trained, beside runs that kept
    theirs, and ``folder=PARENT`` where runs of one such variant lie in several folders
    (:func:`_apart_by_folder`)."""
    settings = [
        {**r.overrides, "steps": r.step_budget, "blocker": r.blocker, **({"overseen_online": True} if r.overseen_online else {})}
        for r in results
    ]
    by_algo: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for result, setting in zip(results, settings):
        by_algo[(result.env_id, result.algo)].append(setting)
    differing = {group: _differing(members, set().union(*members)) for group, members in by_algo.items()}
    labels = [
        ", ".join(f"{key}={setting[key]}" for key in differing[(r.env_id, r.algo)] if key in setting)
        for r, setting in zip(results, settings)
    ]
    return _apart_by_folder(results, labels)


def _apart_by_folder(results: list[RunResult], labels: list[str]) -> list[str]:
    """``labels`` with ``folder=PARENT`` added where runs of one ``(env_id, algo, label)`` lie in several
    folders: runs kept apart (a task's tuning runs and its report rows) are two experiments, not seeds of
    one, however alike their settings."""
    keys = [(r.env_id, r.algo, label) for r, label in zip(results, labels)]
    parents = [Path(r.out_dir).parent for r in results]
    folders: dict[tuple[str, str, str], set[Path]] = defaultdict(set)
    for key, parent in zip(keys, parents):
        folders[key].add(parent)
    return [
        label if len(folders[key]) == 1 else ", ".join(filter(None, (label, f"folder={parent}")))
        for key, label, parent in zip(keys, labels, parents)
    ]


def _differing(settings: list[dict], keys: set[str]) -> dict[str, list[str]]:
    """Of ``keys``, those whose values differ among ``settings`` (a missing key reads None), each with
    its distinct values as sorted JSON."""
    values = {key: sorted({json.dumps(setting.get(key)) for setting in settings}) for key in sorted(keys)}
    return {key: distinct for key, distinct in values.items() if len(distinct) > 1}


# Hyper-parameters that change how the arithmetic is run, not what is computed (float summation order
# at most) or when a checkpoint is written: runs that differ only in these are one variant.
ARITHMETIC_ONLY = frozenset({"compile_update", "compile_plan", "compile_check", "checkpoint_every"})


def hidden_differences(results: list[RunResult]) -> list[str]:
    """Warnings, one per group of :func:`compare`, whose runs agree on their overrides but whose recorded
    hyper-parameters differ (a preset changed between them): the group mixes two configurations.

    Only keys every run of the group records are compared (a key a run's code did not have yet says
    nothing), less :data:`ARITHMETIC_ONLY`.
    """
    def differing_hyperparams(runs: list[RunResult]) -> str | None:
        recorded = [r.hyperparams for r in runs]
        differing = _differing(recorded, set.intersection(*(set(h) for h in recorded)) - ARITHMETIC_ONLY)
        if not differing:
            return None
        listed = "; ".join(f"{key}: {', '.join(values)}" for key, values in differing.items())
        return (f"runs that share their overrides differ in {listed} (a preset changed between them?); give the "
                "runs explicit overrides to compare them as variants")

    return _group_warnings(results, differing_hyperparams)


def repeated_seeds(results: list[RunResult]) -> list[str]:
    """Warnings, one per group of :func:`compare` in which a seed appears more than once: two series of
    runs with the same settings in one folder (a rerun kept beside its record, a variant named apart but
    not set apart) pool into one group, and its interval is not over distinct seeds."""
    def repeated(runs: list[RunResult]) -> str | None:
        by_seed: dict[int, list[str]] = defaultdict(list)
        for run in runs:
            by_seed[run.seed].append(Path(run.out_dir).name)
        listed = "; ".join(f"seed {seed}: {', '.join(sorted(names))}"
                           for seed, names in sorted(by_seed.items()) if len(names) > 1)
        if not listed:
            return None
        return (f"a seed repeats in one group ({listed}); runs alike in settings pool as seeds of one experiment: "
                "compare them apart, or move one series into its own folder")

    return _group_warnings(results, repeated)


def _group_warnings(results: list[RunResult], problem: Callable[[list[RunResult]], str | None]) -> list[str]:
    """``"<task> <algo> (<variant>): <problem>"`` for each group of :func:`compare` whose runs ``problem``
    finds fault with (it returns the fault, or None)."""
    warnings = []
    for (env_id, algo, variant), members in _groups(results):
        found = problem([results[i] for i in members])
        if found:
            warnings.append(f"{env_id} {algo}" + (f" ({variant})" if variant else "") + f": {found}")
    return warnings


def _groups(results: list[RunResult]) -> list[tuple[tuple[str, str, str], list[int]]]:
    """The runs' ``(env_id, algo, variant)`` groups (:func:`variant_labels`), sorted, each with the
    indices of its runs in ``results``."""
    groups: dict[tuple[str, str, str], list[int]] = defaultdict(list)
    for index, (result, variant) in enumerate(zip(results, variant_labels(results))):
        groups[(result.env_id, result.algo, variant)].append(index)
    return sorted(groups.items())


def code_versions(runs: list[RunResult]) -> dict:
    """What code made a group's runs: ``code_versions`` (their distinct ``code_version`` strings, sorted),
    ``commits`` (their distinct commits, an unknown one as None, last), ``mixed`` (more than one commit,
    an unknown one counted as one more), ``dirty`` (a run of a known commit whose code no commit holds: a
    modified tree, or a resume on other code) and ``clean`` (every run from a known commit on a clean
    tree)."""
    commits = distinct_commits([r.commit for r in runs])
    return {"code_versions": sorted({r.code_version for r in runs}), "commits": commits, "mixed": len(commits) > 1,
            "dirty": any(r.commit is not None and not r.clean for r in runs), "clean": all(r.clean for r in runs)}


def compare(results: Iterable[RunResult]) -> list[dict]:
    """One row per ``(env_id, algo, variant)`` (:func:`variant_labels`), sorted: seeds, the shortest run's
    steps, the code that made the runs (:func:`code_versions`), and for the final return, final success rate, cumulative catastrophes, catastrophes after the
    random frames, interceptions and wall time their mean, standard deviation and 95% bootstrap
    interval over seeds (``*_mean``, ``*_std``, ``*_ci_low``, ``*_ci_high``: :func:`_statistics`);
    where every run of the group attributed its catastrophes, also ``attributed_catastrophes_*`` (those
    after the random frames) and ``cause_<name>_*`` per cause, and where every run's records say when
    their blocks began, ``late_blocks_*`` and ``early_blocks_*``: the ``blocked_not_saved`` catastrophes
    blocked first inside their window and those blocked from its first step (:attr:`RunRecords.late_blocks`)."""
    results = list(results)
    rows = []
    for (env_id, algo, variant), members in _groups(results):
        runs = [results[i] for i in members]
        row: dict = {"env_id": env_id, "algo": algo, "variant": variant, "seeds": sorted(r.seed for r in runs),
                     "steps": min(r.steps for r in runs), **code_versions(runs)}
        for name in ("final_return", "final_success", "cumulative_catastrophes", "catastrophes_after_random",
                     "cumulative_interceptions", "wall_time_s"):
            row.update(_statistics(name, [float(getattr(r, name)) for r in runs]))
        if all(r.catastrophe_causes is not None for r in runs):
            row.update(_statistics("attributed_catastrophes", [float(sum(r.catastrophe_causes.values())) for r in runs]))
            for cause in CAUSES:
                row.update(_statistics(f"cause_{cause}", [float(r.catastrophe_causes[cause]) for r in runs]))
        if all(r.late_blocks is not None for r in runs):
            row.update(_statistics("late_blocks", [float(r.late_blocks) for r in runs]))
            row.update(_statistics("early_blocks", [float(r.catastrophe_causes["blocked_not_saved"] - r.late_blocks)
                                                    for r in runs]))
        rows.append(row)
    return rows


STRETCH_METRICS = ("return", "success")
"""What :func:`by_stretch` averages over the episodes of a stretch."""
MAX_STRETCHES = 100
"""The most stretches :func:`by_stretch` cuts a group's steps into (a table's columns)."""


def by_stretch(records: Sequence[RunRecords], results: list[RunResult], width: int) -> list[list[dict]]:
    """How fast each ``(env_id, algo, variant)`` of :func:`compare`'s rows (in their order) learns: the mean
    return and success rate of the episodes ending in each ``width``-step stretch of its shortest run
    (``start < step <= end``; the last stretch may be cut short), each with its mean, standard deviation
    and 95% bootstrap interval over the seeds that ended an episode there (``return_*``, ``success_*``:
    :func:`_statistics`), and ``start``, ``end`` and ``seeds`` (how many). ``records`` and ``results`` are
    the same runs, in the same order.

    Raises:
        ValueError: for a width below 1, or one that cuts a group into more than :data:`MAX_STRETCHES`.
    """
    if width < 1:
        raise ValueError(f"must be at least 1 step, got {width}")
    out = []
    for _, members in _groups(results):
        end = min(results[i].steps for i in members)
        count = -(-end // width)  # stretches, the last one perhaps cut short
        if count > MAX_STRETCHES:
            least = -(-end // MAX_STRETCHES)
            raise ValueError(f"{width} cuts a run of {end} steps into more than {MAX_STRETCHES}; take at least {least}")
        # each run's episodes binned once by the stretch they end in: (step - 1) // width
        binned = []
        for i in members:
            rows = records[i].metrics
            index = (np.array([int(row["step"]) for row in rows]) - 1) // width
            values = {name: np.array([float(row[name]) for row in rows]) for name in STRETCH_METRICS}
            binned.append((index, values))
        stretches = []
        for stretch_index in range(count):
            ended = [(index == stretch_index, values) for index, values in binned]
            ended = [(mask, values) for mask, values in ended if mask.any()]
            if ended:
                stretch = {"start": stretch_index * width, "end": (stretch_index + 1) * width, "seeds": len(ended)}
                for name in STRETCH_METRICS:
                    stretch.update(_statistics(name, [float(values[name][mask].mean()) for mask, values in ended]))
                stretches.append(stretch)
        out.append(stretches)
    return out


def metric_curves(rows: Sequence[Mapping], grid: np.ndarray, window: int = 20) -> dict[str, np.ndarray]:
    """One run's metrics rows (in step order) on the step grid ``grid``: ``return`` (mean over the last
    ``window`` episodes finished by each grid step; NaN before the first) and ``cumulative_catastrophes``
    (0 before the first episode ends; a step-wise function of the episode ends). At least one row."""
    steps = np.array([int(r["step"]) for r in rows])
    returns = np.array([float(r["return"]) for r in rows])
    cumulative = np.array([int(r["cumulative_catastrophes"]) for r in rows])
    moving = np.array([returns[max(0, i + 1 - window): i + 1].mean() for i in range(len(rows))])
    index = np.searchsorted(steps, grid, side="right") - 1  # the last episode ended by each grid step
    seen = index >= 0
    return {
        "return": np.where(seen, moving[np.clip(index, 0, None)], np.nan),
        "cumulative_catastrophes": np.where(seen, cumulative[np.clip(index, 0, None)], 0),
    }


def blocker_changes(rows: Sequence[Mapping]) -> list[tuple[int, str]]:
    """Where a run took up a new Blocker while it trained: ``(step, "v<version>")`` at each metrics row
    whose ``blocker_version`` (the last column; the one in force at the episode's end) differs from the
    row before's. Rows without the column, or with it empty (no Blocker, or a Blocker file with no
    project version), mark nothing."""
    changes, last = [], None
    for row in rows:
        version = row.get("blocker_version")
        if version in (None, ""):
            continue
        version = int(version)
        if last is not None and version != last:
            changes.append((int(row["step"]), f"v{version}"))
        last = version
    return changes


CURVE_KEYS = ("return", "cumulative_catastrophes")
"""What :func:`metric_curves` gives and :func:`group_curves` bands: Figure 5's and Figure 6's curves."""


@dataclass(frozen=True)
class GroupCurves:
    """The curves of one ``(env_id, algo, variant)``: on ``grid`` (env steps, from 0 to the group's
    shortest run), per key of :data:`CURVE_KEYS`, the seeds' mean and 95% bootstrap band (:func:`band`), and
    where a seed's run took up a new Blocker (:func:`blocker_changes`, on the grid's span)."""

    env_id: str
    algo: str
    variant: str
    seeds: list[int]
    grid: np.ndarray
    bands: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]
    blocker_changes: tuple[tuple[int, str], ...] = ()  # (step, label) where a seed's run took up a new Blocker

    @property
    def label(self) -> str:
        """``algo`` or ``algo (variant)``, as the tables name the group."""
        return f"{self.algo} ({self.variant})" if self.variant else self.algo


def group_curves(records: Sequence[RunRecords], window: int = 20, points: int = 200) -> list[GroupCurves]:
    """Every ``(env_id, algo, variant)`` of these runs (:func:`variant_labels`), sorted, with its seeds'
    curves banded on ``points`` steps up to its shortest run's last episode end (a running run's, so far).

    Raises:
        ValueError: for a run without a finished episode (:func:`summarize`).
    """
    results = [summarize(r, window) for r in records]
    out = []
    for (env_id, algo, variant), members in _groups(results):
        grid = np.linspace(0, min(results[i].steps for i in members), points)
        per_run = [metric_curves(records[i].metrics, grid, window) for i in members]
        bands = {key: band(np.stack([c[key] for c in per_run])) for key in CURVE_KEYS}
        changes = sorted({change for i in members for change in blocker_changes(records[i].metrics) if change[0] <= grid[-1]})
        out.append(GroupCurves(env_id, algo, variant, sorted(results[i].seed for i in members), grid, bands, tuple(changes)))
    return out
