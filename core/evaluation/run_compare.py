"""Compare finished training runs across seeds: the paper's Figures 5 and 6 as a table (and curves).

A run folder is what :func:`core.learning.trainer.train` writes: ``config.json`` (env, algorithm, seed) and
``metrics.csv`` (one row per episode), or an archived copy of it as ``results/`` keeps them, with
``metrics.csv.gz`` and ``catastrophes.jsonl.gz`` gzipped. :func:`load_run` reads one; :func:`compare` groups runs by
``(env, algo)`` and reports, over seeds, the mean, the standard deviation and a 95% bootstrap interval of
the mean (:func:`bootstrap_interval`) of the final return and success rate (means over each run's last
``window`` episodes), of the cumulative catastrophes, the catastrophes after the random frames, the
interceptions and the wall time at the run's end; for runs with a safety layer (their
``catastrophes.jsonl``), also of each cause of ``core.safety.attribution``. :func:`curves` resamples each
run on a common step grid for plotting (return over a moving window of episodes, Figure 5; cumulative
catastrophes, Figure 6), and :func:`band` gives the seeds' mean and interval at each grid step.
"""

from __future__ import annotations

import csv
import gzip
import io
import json
from collections import defaultdict
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import scipy.stats
from pydantic import BaseModel

from core.safety.attribution import CAUSES


class RunResult(BaseModel):
    """One run's end state (see the module docstring)."""

    out_dir: Path
    env_id: str
    algo: str
    seed: int
    overrides: dict = {}  # the run's hyper-parameter overrides (its variant, where runs of one algorithm differ)
    steps: int
    episodes: int
    final_return: float
    final_success: float
    cumulative_catastrophes: int
    catastrophes_after_random: int  # those after the random frames of Algorithm 2 (the learner's own)
    cumulative_interceptions: int
    wall_time_s: float  # the run's training time (summed over its resumes)
    catastrophe_causes: dict[str, int] | None = None  # per cause, after the random frames; None: no safety layer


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


def _read_metrics(out_dir: Path) -> tuple[dict, list[dict[str, str]]]:
    """``config.json``'s whole payload and the rows of ``metrics.csv``."""
    config_path, metrics_path = out_dir / "config.json", record_path(out_dir, "metrics.csv")
    for name, path in (("config.json", config_path if config_path.is_file() else None), ("metrics.csv", metrics_path)):
        if path is None:
            raise ValueError(f"{out_dir} is not a run folder: {name} is missing")
    config = json.loads(config_path.read_text())
    rows = list(csv.DictReader(io.StringIO(read_record(metrics_path), newline="")))
    if not rows:
        raise ValueError(f"{out_dir} has no finished episode in metrics.csv yet")
    return config, rows


def load_run(out_dir: str | Path, window: int = 20) -> RunResult:
    """Read a run folder; the final return and success rate are means over its last ``window`` episodes.

    Raises:
        ValueError: naming the folder, when it is not a run folder or has no finished episode.
    """
    if window < 1:
        raise ValueError(f"window must be at least 1 episode, got {window}")
    out_dir = Path(out_dir)
    payload, rows = _read_metrics(out_dir)
    config = payload["config"]
    random_frames = int(payload.get("hyperparams", {}).get("random_frames", 0))
    last = rows[-window:]
    return RunResult(
        out_dir=out_dir, env_id=config["env_id"], algo=config["algo"], seed=int(config["seed"]),
        overrides=config.get("overrides", {}),
        steps=int(rows[-1]["step"]), episodes=len(rows),
        final_return=float(np.mean([float(r["return"]) for r in last])),
        final_success=float(np.mean([float(r["success"]) for r in last])),
        cumulative_catastrophes=int(rows[-1]["cumulative_catastrophes"]),
        # a catastrophe ends its episode, so one at run step s (random while s < N_0) ends a row at s + 1
        catastrophes_after_random=sum(int(r["catastrophe"]) for r in rows if int(r["step"]) > random_frames),
        cumulative_interceptions=int(rows[-1]["cumulative_interceptions"]),
        wall_time_s=float(rows[-1]["wall_time_s"]),
        catastrophe_causes=_read_causes(out_dir),
    )


def _read_causes(out_dir: Path) -> dict[str, int] | None:
    """How many of the run's attributed catastrophes (``catastrophes.jsonl``) had each cause."""
    path = record_path(out_dir, "catastrophes.jsonl")
    if path is None:
        return None
    counts = dict.fromkeys(CAUSES, 0)
    for number, line in enumerate(read_record(path).splitlines(), start=1):
        try:
            cause = json.loads(line)["cause"]
        except (ValueError, KeyError, TypeError):
            raise ValueError(f"{path}, line {number}: not a catastrophe record") from None
        if cause not in counts:
            raise ValueError(f"{path}, line {number}: unknown cause {cause!r}")
        counts[cause] += 1
    return counts


def find_runs(paths: Iterable[str | Path]) -> list[Path]:
    """Run folders among ``paths``: a path holding ``metrics.csv`` (or ``metrics.csv.gz``) is one;
    otherwise the folders below it that hold one are, at any depth (a sweep's parent folder, or
    ``results/`` with a folder per task).

    Raises:
        ValueError: naming a path that is neither.
    """
    found: list[Path] = []
    for path in map(Path, paths):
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
    ``key=value`` pairs (``""`` where all runs of that algorithm share their overrides)."""
    by_algo: dict[tuple[str, str], list[RunResult]] = defaultdict(list)
    for result in results:
        by_algo[(result.env_id, result.algo)].append(result)
    differing = {
        group: sorted(key for key in {k for r in runs for k in r.overrides}
                      if len({json.dumps(r.overrides.get(key)) for r in runs}) > 1)
        for group, runs in by_algo.items()
    }
    return [
        ", ".join(f"{key}={r.overrides[key]}" for key in differing[(r.env_id, r.algo)] if key in r.overrides)
        for r in results
    ]


def compare(results: Iterable[RunResult]) -> list[dict]:
    """One row per ``(env_id, algo, variant)`` (:func:`variant_labels`), sorted: seeds, the shortest run's
    steps, and for the final return, final success rate, cumulative catastrophes, catastrophes after the
    random frames, interceptions and wall time their mean, standard deviation and 95% bootstrap
    interval over seeds (``*_mean``, ``*_std``, ``*_ci_low``, ``*_ci_high``: :func:`_statistics`);
    where every run of the group attributed its catastrophes, also ``attributed_catastrophes_*`` (those
    after the random frames) and ``cause_<name>_*`` per cause."""
    results = list(results)
    groups: dict[tuple[str, str, str], list[RunResult]] = defaultdict(list)
    for result, variant in zip(results, variant_labels(results)):
        groups[(result.env_id, result.algo, variant)].append(result)
    rows = []
    for (env_id, algo, variant), runs in sorted(groups.items()):
        row: dict = {"env_id": env_id, "algo": algo, "variant": variant, "seeds": sorted(r.seed for r in runs),
                     "steps": min(r.steps for r in runs)}
        for name in ("final_return", "final_success", "cumulative_catastrophes", "catastrophes_after_random",
                     "cumulative_interceptions", "wall_time_s"):
            row.update(_statistics(name, [float(getattr(r, name)) for r in runs]))
        if all(r.catastrophe_causes is not None for r in runs):
            row.update(_statistics("attributed_catastrophes", [float(sum(r.catastrophe_causes.values())) for r in runs]))
            for cause in CAUSES:
                row.update(_statistics(f"cause_{cause}", [float(r.catastrophe_causes[cause]) for r in runs]))
        rows.append(row)
    return rows


def curves(out_dir: str | Path, grid: np.ndarray, window: int = 20) -> dict[str, np.ndarray]:
    """One run on the step grid ``grid``: ``return`` (mean over the last ``window`` episodes finished by
    each grid step; NaN before the first) and ``cumulative_catastrophes`` (0 before the first episode
    ends; a step-wise function of the episode ends)."""
    _, rows = _read_metrics(Path(out_dir))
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
