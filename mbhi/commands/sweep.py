"""``mbhi sweep SPEC``: a grid of training runs on this machine, with a progress bar and a line per run."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    """Add ``mbhi sweep`` to ``app``."""

    @app.command()
    def sweep(
        spec_path: Path = typer.Argument(..., metavar="SPEC", help="The sweep spec (.toml, .yaml or .yml)."),
        workers: int = typer.Option(2, "--workers", min=1, help="Runs at once, each a process on --threads threads."),
        dry_run: bool = typer.Option(False, "--dry-run", help="List the runs and whether each is done, run nothing."),
    ) -> None:
        """Run a sweep's grid (tasks x algorithms x variants x seeds): finished runs are skipped,
        interrupted ones continue from their checkpoints, killed ones are retried; exits 1 if any failed."""
        from rich.console import Console
        from rich.progress import (
            BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn,
        )

        from core.evaluation.run_compare import load_run
        from core.learning.sweep import load_spec, run_sweep

        try:
            spec = load_spec(spec_path)
        except ValueError as error:
            typer.echo(f"error: {error}", err=True)
            raise typer.Exit(code=2) from None
        runs = spec.runs()
        console = Console(stderr=True)
        if dry_run:
            for run in runs:
                state = "finished" if run.finished else "resumes" if (run.config.out_dir / "checkpoint.pt").is_file() else "new"
                typer.echo(f"{run.name:40s} {run.config.steps:>8d} steps  {state}")
            return
        counts = {"finished": 0, "skipped": 0, "failed": 0}
        running: set[str] = set()
        columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                   TimeRemainingColumn())
        with Progress(*columns, console=console) as progress:
            bar = progress.add_task("sweep", total=len(runs))

            def describe() -> str:
                return (f"done {counts['finished'] + counts['skipped']}, running {len(running)}, "
                        f"failed {counts['failed']}")

            def on_start(run, process) -> None:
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

            outcomes = run_sweep(spec, workers, on_start=on_start, on_end=on_end)
        failed = [o for o in outcomes if o.outcome == "failed"]
        typer.echo(f"{len(outcomes) - len(failed)} of {len(outcomes)} runs finished; results in {spec.out}")
        if failed:
            raise typer.Exit(code=1)
