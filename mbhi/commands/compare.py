"""``mbhi compare``: finished runs grouped by environment and algorithm, statistics over seeds, curves."""

from __future__ import annotations

from pathlib import Path

import typer


def _plot_curves(rows: list[dict], runs: list, path: Path, window: int) -> None:
    """Figures 5 and 6 of the paper for these runs: return and cumulative catastrophes over env steps,
    mean and standard deviation over seeds, one panel pair per environment."""
    import warnings

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from core.evaluation.run_compare import curves

    env_ids = sorted({row["env_id"] for row in rows})
    fig, axes = plt.subplots(2, len(env_ids), figsize=(5 * len(env_ids), 7), squeeze=False)
    for column, env_id in enumerate(env_ids):
        for row in (r for r in rows if r["env_id"] == env_id):
            members = [r for r in runs if r.env_id == env_id and r.algo == row["algo"]]
            grid = np.linspace(0, row["steps"], 200)
            per_run = [curves(r.out_dir, grid, window) for r in members]
            for axis, key in zip(axes[:, column], ("return", "cumulative_catastrophes")):
                values = np.stack([c[key] for c in per_run]).astype(float)
                with warnings.catch_warnings():  # grid steps before any episode ended are NaN for all seeds
                    warnings.simplefilter("ignore", RuntimeWarning)
                    mean, std = np.nanmean(values, 0), np.nanstd(values, 0)
                axis.plot(grid, mean, label=f"{row['algo']} ({len(members)} seeds)")
                axis.fill_between(grid, mean - std, mean + std, alpha=0.2)
        axes[0, column].set_title(env_id)
        axes[0, column].set_ylabel(f"return (last {window} episodes)")
        axes[1, column].set_ylabel("cumulative catastrophes")
        axes[1, column].set_xlabel("env steps")
        axes[0, column].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def register(app: typer.Typer) -> None:
    """Add ``mbhi compare`` to ``app``."""

    @app.command()
    def compare(
        runs: list[Path] = typer.Argument(..., help="Run folders, or folders holding run folders."),
        window: int = typer.Option(20, "--window", help="Episodes the final return and success average over."),
        as_json: bool = typer.Option(False, "--json", help="Print the table as JSON."),
        plot: Path | None = typer.Option(None, "--plot", help="Also draw return and catastrophe curves (PNG)."),
        markdown: bool = typer.Option(False, "--markdown", help="Print the tables as markdown (for docs/)."),
    ) -> None:
        """Compare runs across seeds: final return, success, cumulative catastrophes and interceptions."""
        import json

        from rich.console import Console
        from rich.table import Table

        from core.evaluation.run_compare import compare as compare_runs
        from core.evaluation.run_compare import find_runs, load_run

        try:
            results = [load_run(path, window) for path in find_runs(runs)]
        except (OSError, ValueError) as error:
            typer.echo(f"error: {error}", err=True)
            raise typer.Exit(code=2) from None
        rows = compare_runs(results)
        if plot is not None:
            _plot_curves(rows, results, plot, window)
        if as_json:
            typer.echo(json.dumps(rows, indent=2))
            return
        tables = [_summary_table(rows, window)]
        attributed = [row for row in rows if "attributed_catastrophes_mean" in row]
        if attributed:
            tables.append(_causes_table(attributed))
        if markdown:
            typer.echo("\n\n".join(_as_markdown(*table) for table in tables))
            return
        console = Console(width=max(Console().width, 120))
        for title, headers, cells in tables:
            table = Table(title=title)
            for name in headers:
                table.add_column(name)
            for row in cells:
                table.add_row(*row)
            console.print(table)

    @app.command()
    def archive(
        runs: list[Path] = typer.Argument(..., help="Run folders to keep."),
        into: Path = typer.Option(..., "--into", help="Folder to archive them in, one sub-folder per run (results/<task>)."),
        overwrite: bool = typer.Option(False, "--overwrite", help="Replace runs archived there before."),
    ) -> None:
        """Keep finished runs' records (config, summary, gzipped metrics, catastrophes and small interception
        files; no checkpoint) where `mbhi compare` reads them, e.g. results/<task>/<run>."""
        from core.evaluation.run_archive import archive_run

        for run in runs:
            try:
                written = archive_run(run, into / run.name, overwrite=overwrite)
            except (OSError, ValueError) as error:
                typer.echo(f"error: {error}", err=True)
                raise typer.Exit(code=2) from None
            typer.echo(f"{run} -> {into / run.name}: {', '.join(path.name for path in written)}")


def _algo(row: dict) -> str:
    return f"{row['algo']} ({row['variant']})" if row["variant"] else row["algo"]


def _mean_std(row: dict, key: str, digits: int) -> str:
    return f"{row[f'{key}_mean']:.{digits}f} ± {row[f'{key}_std']:.{digits}f}"


def _summary_table(rows: list[dict], window: int) -> tuple[str, list[str], list[list[str]]]:
    """Title, headers and cells of the runs' table (Figures 5 and 6 at the runs' ends)."""
    headers = ["task", "algo", "seeds", "steps", "final return", "final success", "catastrophes",
               "after the random frames", "interceptions"]
    keys = (("final_return", 1), ("final_success", 2), ("cumulative_catastrophes", 1),
            ("catastrophes_after_random", 1), ("cumulative_interceptions", 1))
    cells = [
        [row["env_id"].removeprefix("mbhi/"), _algo(row), ",".join(map(str, row["seeds"])), str(row["steps"]),
         *(_mean_std(row, key, digits) for key, digits in keys)]
        for row in rows
    ]
    return f"final: mean over each run's last {window} episodes; mean ± std over seeds", headers, cells


def _causes_table(rows: list[dict]) -> tuple[str, list[str], list[list[str]]]:
    """Why the catastrophes after the random frames got past the safety layer (core.safety.attribution)."""
    from core.safety.attribution import CAUSES

    headers = ["task", "algo", "attributed", *(cause.replace("_", " ") for cause in CAUSES)]
    keys = ("attributed_catastrophes", *(f"cause_{cause}" for cause in CAUSES))
    cells = [[row["env_id"].removeprefix("mbhi/"), _algo(row), *(_mean_std(row, key, 1) for key in keys)] for row in rows]
    return "catastrophes after the random frames, by cause; mean ± std over seeds", headers, cells


def _as_markdown(title: str, headers: list[str], cells: list[list[str]]) -> str:
    """A table as GitHub markdown, its title as a caption line above it."""
    lines = [f"{title}:", "", "| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(row) + " |" for row in cells]
    return "\n".join(lines)
