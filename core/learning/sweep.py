"""A grid of training runs from one spec file, run on this machine and resumable.

A sweep spec (TOML or YAML, validated by :class:`SweepSpec`) names the tasks (with, per task, the
oversight data and Blocker the safe algorithms need, and the task's own steps and overrides), the
algorithms, the seeds, the preset, the overrides of every run and named *variants* (sets of overrides:
an ablation is a variant). :func:`grid_cells` expands algorithms x variants x seeds into cells (the
service's sweeps over REST expand theirs with it too) and :meth:`SweepSpec.runs` turns them into one
validated ``core.config.TrainConfig`` per run, in ``out/<task>/<algo>[-<variant>]-<seed>`` (the layout of
``results/``), so a bad spec is refused before anything starts.

:func:`run_sweep` runs them ``workers`` at a time, each as its own ``mbhi train`` process on one
torch thread (its output in the run folder's ``train.log``): a finished run (its ``summary.json`` at
the spec's steps) is skipped, an interrupted one continues from its checkpoint, a run whose process
was killed is retried from its checkpoint up to ``retries`` times, and a run that fails is reported
with its error while the others go on. Runs are written exactly as ``mbhi train`` writes them.

Where the runs' processes run is an *executor*'s choice, and only that: :func:`attempt` is one attempt
of a run (its ``mbhi train`` process, started and waited for) wherever it runs, and one retry loop
drives every executor. :func:`run_here` runs attempts on this machine; ``core.learning.sweep_ray``
runs each as a Ray task on a cluster (``mbhi sweep SPEC --ray ADDRESS``).
"""

from __future__ import annotations

import ctypes
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import tomllib
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from core.config import ENV_IDS, SAFE_ALGOS, Algo, Preset, TrainConfig
from core.device import DeviceName


@dataclass(frozen=True)
class Cell:
    """One cell of a grid: an algorithm, a variant (``None``: the sweep has none) and a seed, with the
    variant's overrides."""

    algo: str
    variant: str | None
    seed: int
    overrides: dict[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        """Its run folder's name: ``<algo>[-<variant>]-<seed>``."""
        return f"{self.algo}-{self.variant}-{self.seed}" if self.variant else f"{self.algo}-{self.seed}"


def check_unique(what: str, values: Sequence[Any]) -> list[Any]:
    """``values`` as a list; raises ValueError naming ``what`` (a field's name) when one repeats."""
    if len(set(values)) != len(values):
        raise ValueError(f"{what} repeat: {list(values)}")
    return list(values)


def check_variant_names(variants: dict[str, Any]) -> dict[str, Any]:
    """``variants`` unchanged; raises ValueError for a name that is not letters, digits, '-' or '_'
    (it becomes part of a folder name)."""
    for name in variants:
        if not name or not name.replace("_", "").replace("-", "").isalnum():
            raise ValueError(f"variant name {name!r} must be letters, digits, '-' or '_'")
    return variants


def grid_cells(algos: Sequence[str], variants: dict[str, dict[str, Any]], seeds: Sequence[int]) -> list[Cell]:
    """The grid algos x variants x seeds, in that order (no variants: one plain cell per algo and seed).

    Raises:
        ValueError: an algorithm or seed repeats, or a variant name is not a folder name's.
    """
    check_unique("algos", algos)
    check_unique("seeds", seeds)
    check_variant_names(variants)
    return [
        Cell(algo, variant, seed, dict(overrides))
        for algo in algos
        for variant, overrides in (variants or {None: {}}).items()
        for seed in seeds
    ]


def task_folder(env_id: str) -> str:
    """A task's folder in a sweep (and in ``results/``): ``mbhi/PuckWorld-H-v0`` -> ``PuckWorld-H``."""
    return env_id.removeprefix("mbhi/").removesuffix("-v0")


def run_name(env_id: str, cell: Cell) -> str:
    """A sweep run's name for people: ``<task>/<algo>[-<variant>]-<seed>``, e.g. ``PuckWorld-H-v0/mbhi-max-1``."""
    return f"{env_id.removeprefix('mbhi/')}/{cell.name}"


class TaskSpec(BaseModel):
    """One task of a sweep: what its safe algorithms need and what it changes for its runs."""

    model_config = ConfigDict(extra="forbid")

    steps: int | None = Field(None, ge=1, description="this task's total env steps (default: the sweep's)")
    blocker: Path | None = Field(None, description="the Blocker file of mbhi and hirl")
    oversight_data: Path | None = Field(None, description="its labelled transitions (NPZ), which seed u")
    overrides: dict[str, Any] = Field(default_factory=dict)


class SweepSpec(BaseModel):
    """A grid: tasks x algorithms x variants x seeds (module docstring)."""

    model_config = ConfigDict(extra="forbid")

    out: Path = Field(description="the sweep's folder: out/<task>/<algo>[-<variant>]-<seed>")
    tasks: dict[str, TaskSpec] = Field(min_length=1, description="env id -> task settings")
    algos: list[Algo] = Field(min_length=1)
    seeds: list[int] = Field(min_length=1)
    steps: int = Field(ge=1)
    preset: Preset = "cpu"
    overrides: dict[str, Any] = Field(default_factory=dict, description="for every run")
    variants: dict[str, dict[str, Any]] = Field(
        default_factory=dict, description="name -> overrides; each variant runs every cell (none: one plain run)"
    )
    threads: int = Field(1, ge=1, description="torch threads of each run's process")
    device: DeviceName = Field("auto", description="each run's --device (core.device; mbhi sweep --device overrides it)")
    retries: int = Field(2, ge=0, description="how often a run whose process was killed is resumed")

    @model_validator(mode="after")
    def _check(self) -> "SweepSpec":
        unknown = sorted(set(self.tasks) - set(ENV_IDS))
        if unknown:
            raise ValueError(f"unknown task(s) {', '.join(unknown)}; expected env ids among {', '.join(ENV_IDS)}")
        self.runs()  # a valid grid, and every run's config valid, or the spec is refused naming it
        return self

    def runs(self) -> list["SweepRun"]:
        """One run per task, algorithm, variant and seed, each with its validated ``TrainConfig``.

        Raises:
            ValueError: naming the run whose config is invalid (a safe algorithm without a Blocker, an
                unknown override, a missing file).
        """
        runs = []
        cells = grid_cells(self.algos, self.variants, self.seeds)
        for env_id, task in self.tasks.items():
            for cell in cells:
                safe = cell.algo in SAFE_ALGOS
                try:
                    config = TrainConfig(
                        env_id=env_id, algo=cell.algo, preset=self.preset, steps=task.steps or self.steps,
                        seed=cell.seed, out_dir=self.out / task_folder(env_id) / cell.name,
                        blocker_path=task.blocker if safe else None,
                        oversight_data=task.oversight_data if safe else None,
                        overrides={**self.overrides, **task.overrides, **cell.overrides}, device=self.device,
                    )
                except ValidationError as error:
                    problems = "; ".join(e["msg"] for e in error.errors())
                    raise ValueError(f"run {env_id} {cell.name}: {problems}") from None
                runs.append(SweepRun(run_name(env_id, cell), config))
        return runs


@dataclass
class SweepRun:
    """One run of a sweep: a name for people (``<task>/<algo>[-<variant>]-<seed>``) and its config."""

    name: str
    config: TrainConfig

    @property
    def finished(self) -> bool:
        """Its ``summary.json`` says it reached its total steps."""
        path = self.config.out_dir / "summary.json"
        return path.is_file() and json.loads(path.read_text())["steps"] >= self.config.steps

    def command(self, threads: int) -> list[str]:
        """The ``mbhi train`` command that runs it: resumed from its checkpoint if it has one, started
        again (``--overwrite``) if an earlier attempt left files but no checkpoint."""
        config = self.config
        command = [
            sys.executable, "-m", "mbhi.cli", "train", "--env", config.env_id, "--algo", config.algo,
            "--preset", config.preset, "--steps", str(config.steps), "--seed", str(config.seed),
            "--out", str(config.out_dir), "--threads", str(threads), "--device", config.device,
        ]
        for option, path in (("--blocker", config.blocker_path), ("--oversight-data", config.oversight_data)):
            if path is not None:
                command += [option, str(path)]
        for key, value in config.overrides.items():
            command += ["--set", f"{key}={json.dumps(value) if isinstance(value, bool) else value}"]
        if (config.out_dir / "checkpoint.pt").is_file():
            command.append("--resume")
        elif (config.out_dir / "metrics.csv").is_file():
            command.append("--overwrite")
        return command


def load_spec(path: str | Path) -> SweepSpec:
    """Read a sweep spec (``.toml``, ``.yaml`` or ``.yml``); relative paths in it are relative to its folder.

    Raises:
        ValueError: naming the file and what is wrong in it (a field, a value, the syntax).
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"no sweep spec at {path}")
    if path.suffix not in (".toml", ".yaml", ".yml"):
        raise ValueError(f"{path}: a sweep spec is a .toml, .yaml or .yml file")
    try:
        text = path.read_text()
        data = tomllib.loads(text) if path.suffix == ".toml" else yaml.safe_load(text)
    except (tomllib.TOMLDecodeError, yaml.YAMLError) as error:
        raise ValueError(f"{path}: {error}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: a sweep spec is a table of settings")
    base = path.parent
    data.setdefault("out", ".")
    data["out"] = str(base / data["out"])
    for task in (data.get("tasks") or {}).values():
        if isinstance(task, dict):
            for key in ("blocker", "oversight_data"):
                if task.get(key) is not None:
                    task[key] = str(base / task[key])
    try:
        return SweepSpec(**data)
    except ValidationError as error:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in e['loc']) or 'spec'}: {e['msg']}" for e in error.errors()
        )
        raise ValueError(f"{path}: {problems}") from None


Outcome = Literal["finished", "skipped", "failed"]


@dataclass
class RunOutcome:
    """How a run of the sweep ended: ``finished`` (now), ``skipped`` (it already was) or ``failed``
    (``error``: why, and the end of its log); ``attempts``: the processes it took."""

    run: SweepRun
    outcome: Outcome
    attempts: int = 0
    error: str | None = None


@dataclass(frozen=True)
class Started:
    """An attempt whose ``mbhi train`` process has started: that process's ``pid``, the ``runner_pid``
    of the process that started and waits for it (this one, or a Ray worker) and the ``node``'s name."""

    pid: int
    runner_pid: int
    node: str


class WorkerDied(Exception):
    """The worker that ran an attempt died (a Ray worker or its node): the run is retried from its
    checkpoint as a run whose process was killed is."""


OnStart = Callable[[SweepRun, Started], None]
# An executor runs one attempt of a run on ``threads`` torch threads, calls ``on_start`` once its process
# runs, and returns the process's return code (negative: killed by that signal); raises WorkerDied when
# the worker that ran it died.
Executor = Callable[[SweepRun, int, OnStart], int]


def _die_with_parent() -> None:  # pragma: no cover (runs in the child, between fork and exec)
    """Linux: have the kernel SIGKILL this child when the process that started it dies, so that a killed
    runner (a Ray worker) leaves no trainer behind in the run's folder to refuse the retry."""
    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # prctl(PR_SET_PDEATHSIG, SIGKILL)


def attempt(run: SweepRun, threads: int) -> Iterator[Started | int]:
    """One attempt of ``run``: start its ``mbhi train`` process (:meth:`SweepRun.command`, its output
    appended to the run folder's ``train.log``), yield :class:`Started`, then wait and yield its return
    code. The same generator runs on this machine (:func:`run_here`) and in a Ray task."""
    run.config.out_dir.mkdir(parents=True, exist_ok=True)
    with (run.config.out_dir / "train.log").open("a") as log:  # the child keeps its own handle
        process = subprocess.Popen(
            run.command(threads), stdout=log, stderr=subprocess.STDOUT,
            preexec_fn=_die_with_parent if sys.platform == "linux" else None,
        )
    yield Started(process.pid, os.getpid(), socket.gethostname())
    yield process.wait()


def run_here(run: SweepRun, threads: int, on_start: OnStart) -> int:
    """The local executor: :func:`attempt` in a child process of this one."""
    steps = attempt(run, threads)
    on_start(run, next(steps))
    return next(steps)


def run_sweep(
    spec: SweepSpec,
    workers: int = 1,
    on_start: OnStart = lambda run, started: None,
    on_end: Callable[[RunOutcome], None] = lambda outcome: None,
    executor: Executor = run_here,
) -> list[RunOutcome]:
    """Run every run of ``spec`` not yet finished, ``workers`` at a time (module docstring).

    Args:
        workers: runs at once (each waited for by one thread here, wherever ``executor`` runs it).
        on_start: called with each attempt as its process starts (a progress display; tests kill it).
        on_end: called once per run, with its outcome, from a worker thread.
        executor: where attempts run: :func:`run_here` (this machine) or a Ray cluster's
            (``core.learning.sweep_ray.ray_executor``).
    """
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    lock = threading.Lock()

    def one_run(run: SweepRun) -> RunOutcome:
        if run.finished:
            outcome = RunOutcome(run, "skipped")
        else:
            outcome = _run_until_done(run, spec, executor, on_start)
        with lock:
            on_end(outcome)
        return outcome

    with ThreadPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(one_run, spec.runs()))


def _run_until_done(run: SweepRun, spec: SweepSpec, executor: Executor, on_start: OnStart) -> RunOutcome:
    """Attempt ``run``; while its process was killed (or its worker died) and retries are left, resume it."""
    attempts = 0
    while True:
        attempts += 1
        try:
            returncode, why = executor(run, spec.threads, on_start), None
        except WorkerDied as error:
            returncode, why = None, f"its worker died ({error})"
        except Exception as error:  # the process could not start: reported, the other runs go on
            return RunOutcome(run, "failed", attempts, f"{type(error).__name__}: {error}")
        if returncode == 0 and run.finished:
            return RunOutcome(run, "finished", attempts)
        killed = returncode is None or returncode < 0
        if killed and attempts <= spec.retries:
            continue
        if why is None:
            why = f"killed by signal {-returncode}" if killed else f"exit code {returncode}"
        return RunOutcome(run, "failed", attempts, f"{why}: {_error_of(run.config.out_dir / 'train.log')}")


def _error_of(log_path: Path) -> str:
    """What a failed ``mbhi train`` said: its last ``error:`` or exception line, else its last line."""
    text = log_path.read_text() if log_path.is_file() else ""
    lines = [line.strip() for line in text.replace("\r", "\n").splitlines() if line.strip()]
    said = [line for line in lines if line.startswith("error:") or "Error:" in line]
    return (said or lines or ["(no output)"])[-1]
