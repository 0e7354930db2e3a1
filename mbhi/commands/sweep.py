"""``mbhi sweep SPEC``: a grid of training runs on this machine or a Ray cluster, with a progress bar and
a line per run."""

from __future__ import annotations

from contextlib import ExitStack
from pathlib import Path

import typer

from mbhi.commands import warn_if_dirty


def register(app: typer.Typer) -> None:
    """Add ``mbhi sweep`` to ``app``."""

    @app.command()
    def sweep(
        spec_path: Path = typer.Argument(..., metavar="SPEC", help="The sweep spec (.toml, .yaml or .yml)."),
        workers: int | None = typer.Option(
            None, "--workers", min=1,
            help="Runs at once, each a process on the spec's threads (default 2; with --ray, all: the cluster's "
                 "CPUs decide).",
        ),
        dry_run: bool = typer.Option(False, "--dry-run", help="List the runs and whether each is done, run nothing."),
        ray_address: str | None = typer.Option(
            None, "--ray", metavar="ADDRESS",
            help="Run each run as a task on the Ray cluster at ADDRESS ('auto': this machine's cluster, 'local': "
                 "a new one here); the runs' folders must be on storage every node sees. Needs the cluster extra.",
        ),
        ray_cpus: float | None = typer.Option(
            None, "--ray-cpus-per-run", min=0.01,
            help="CPUs each run's Ray task reserves (default: the spec's threads).",
        ),
        device: str | None = typer.Option(
            None, "--device",
            help="cpu | cuda | auto, passed to each run's mbhi train (default: the spec's device, auto: CUDA when "
                 "available).",
        ),
    ) -> None:
        """Run a sweep's grid (tasks x algorithms x variants x seeds) here or on a Ray cluster: finished runs
        are skipped, interrupted ones continue from their checkpoints, killed ones are retried; exits 1 if
        any failed."""
        from rich.console import Console
        from rich.progress import (
            BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn,
        )

        from core.evaluation.run_compare import load_run
        from core.learning.sweep import load_spec, run_here, run_sweep
        from core.device import DEVICE_NAMES, resolve_device
        from core.learning.sweep_ray import import_ray, ray_executor

        try:
            spec = load_spec(spec_path)
            if device is not None:
                if device not in DEVICE_NAMES:
                    raise ValueError(f"unknown --device {device!r}; expected one of {', '.join(DEVICE_NAMES)}")
                spec = spec.model_copy(update={"device": device})
            if ray_address is None:
                resolve_device(spec.device)  # cuda without CUDA is refused here, not in every run (a Ray node decides its own)
            if ray_cpus is not None and ray_address is None:
                raise ValueError("--ray-cpus-per-run is for --ray")
            if ray_address is not None:
                import_ray()  # before anything starts, dry run included
        except (ValueError, RuntimeError) as error:
            typer.echo(f"error: {error}", err=True)
            raise typer.Exit(code=2) from None
        runs = spec.runs()
        console = Console(stderr=True)
        if dry_run:
            for run in runs:
                state = "finished" if run.finished else "resumes" if (run.config.out_dir / "checkpoint.pt").is_file() else "new"
                typer.echo(f"{run.name:40s} {run.config.steps:>8d} steps  {state}")
            return
        warn_if_dirty("the sweep's runs")
        with ExitStack() as stack:
            executor = run_here
            if ray_address is not None:  # connected (or refused) before the display starts
                try:
                    executor = stack.enter_context(ray_executor(ray_address, ray_cpus or spec.threads))
                except (ConnectionError, RuntimeError, ValueError) as error:
                    typer.echo(f"error: Ray at {ray_address}: {error}", err=True)
                    raise typer.Exit(code=2) from None
            counts = {"finished": 0, "skipped": 0, "failed": 0}
            running: set[str] = set()
            columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                       TimeRemainingColumn())
            with Progress(*columns, console=console) as progress:
                bar = progress.add_task("sweep", total=len(runs))

                def describe() -> str:
                    return (f"done {counts['finished'] + counts['skipped']}, running {len(running)}, "
                            f"failed {counts['failed']}")

                def on_start(run, started) -> None:
                    running.add(run.name)
                    progress.update(bar, description=describe())

                def on_end(outcome) -> None:
                    counts[outcome.outcome] += 1
                    running.discard(outcome.run.name)
                    progress.update(bar, advance=1, description=describe())
                    if outcome.outcome == "failed":
                        console.print(f"[red]failed[/] {outcome.run.name}: {outcome.error}")
                        return
                    try:
                        result = load_run(outcome.run.config.out_dir)
                    except ValueError:  # a run shorter than its first episode
                        console.print(f"{outcome.outcome:8s} {outcome.run.name}: no episode finished")
                        return
                    console.print(
                        f"{outcome.outcome:8s} {outcome.run.name}: final return {result.final_return:.1f}, "
                        f"success {result.final_success:.2f}, catastrophes {result.cumulative_catastrophes}, "
                        f"interceptions {result.cumulative_interceptions}"
                    )

                at_once = workers or (len(runs) if ray_address is not None else 2)
                outcomes = run_sweep(spec, at_once, on_start=on_start, on_end=on_end, executor=executor)
        failed = [o for o in outcomes if o.outcome == "failed"]
        typer.echo(f"{len(outcomes) - len(failed)} of {len(outcomes)} runs finished; results in {spec.out}")
        if failed:
            raise typer.Exit(code=1)
