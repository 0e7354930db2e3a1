"""``mbhi compare``: finished runs grouped by environment and algorithm, statistics over seeds, curves."""

from __future__ import annotations

from pathlib import Path

import typer


CURVES = {"return": "return", "catastrophes": "cumulative_catastrophes"}


def _plot_curves(results: list, path: Path, window: int, which: str) -> None:
    """Figures 5 and 6 of the paper for these runs: return and cumulative catastrophes over env steps,
    the seeds' mean and 95% bootstrap band (``core.evaluation.run_compare.band``), one line per
    algorithm and variant, one panel per environment (``which``: both rows, or one of them)."""
    from collections import defaultdict

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from core.evaluation.run_compare import band, curves, variant_labels

    keys = list(CURVES.values()) if which == "both" else [CURVES[which]]
    groups: dict[str, dict[tuple[str, str], list]] = defaultdict(lambda: defaultdict(list))
    for result, variant in zip(results, variant_labels(results)):
        groups[result.env_id][(result.algo, variant)].append(result)
    env_ids = sorted(groups)
    fig, axes = plt.subplots(len(keys), len(env_ids), figsize=(4.5 * len(env_ids), 3.5 * len(keys)), squeeze=False)
    for column, env_id in enumerate(env_ids):
        for (algo, variant), members in sorted(groups[env_id].items()):
            grid = np.linspace(0, min(r.steps for r in members), 200)
            per_run = [curves(r.out_dir, grid, window) for r in members]
            label = f"{algo} ({variant})" if variant else algo
            for axis, key in zip(axes[:, column], keys):
                mean, low, high = band(np.stack([c[key] for c in per_run]))
                (line,) = axis.plot(grid, mean, label=f"{label}, {len(members)} seeds")
                axis.fill_between(grid, low, high, alpha=0.2, color=line.get_color(), linewidth=0)
        axes[0, column].set_title(env_id.removeprefix("mbhi/"))
        for axis, key in zip(axes[:, column], keys):
            axis.set_ylabel(f"return (last {window} episodes)" if key == "return" else "cumulative catastrophes")
        axes[-1, column].set_xlabel("env steps")
        axes[0, column].legend(fontsize="small")
    fig.suptitle("mean over seeds, 95% bootstrap band", fontsize="medium")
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
        curves: str = typer.Option(
            "both", "--curves", help="What --plot draws: both, return (Figure 5) or catastrophes (Figure 6)."
        ),
        markdown: bool = typer.Option(False, "--markdown", help="Print the tables as markdown (for docs/)."),
    ) -> None:
        """Compare runs across seeds: final return, success, cumulative catastrophes and interceptions."""
        import json

        from rich.console import Console
        from rich.table import Table

        from core.evaluation.run_compare import compare as compare_runs
        from core.evaluation.run_compare import find_runs, load_run

        if curves not in ("both", *CURVES):
            typer.echo(f"error: --curves must be both, {' or '.join(CURVES)}, got {curves!r}", err=True)
            raise typer.Exit(code=2)
        try:
            results = [load_run(path, window) for path in find_runs(runs)]
        except (OSError, ValueError) as error:
            typer.echo(f"error: {error}", err=True)
            raise typer.Exit(code=2) from None
        rows = compare_runs(results)
        if plot is not None:
            _plot_curves(results, plot, window, curves)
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
        console = Console(width=max(Console().width, 180))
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


def _interval(row: dict, key: str, digits: int, scale: float = 1.0) -> str:
    """``mean [low, high]`` of one statistic (``mean (1 seed)`` where there is no interval)."""
    mean, low, high = (row[f"{key}_{part}"] for part in ("mean", "ci_low", "ci_high"))
    if low is None:
        return f"{mean * scale:.{digits}f} (1 seed)"
    return f"{mean * scale:.{digits}f} [{low * scale:.{digits}f}, {high * scale:.{digits}f}]"


_INTERVALS = "mean [95% bootstrap interval] over seeds"


def _summary_table(rows: list[dict], window: int) -> tuple[str, list[str], list[list[str]]]:
    """Title, headers and cells of the runs' table (Figures 5 and 6 at the runs' ends)."""
    headers = ["task", "algo", "seeds", "steps", "final return", "final success", "catastrophes",
               "after the random frames", "interceptions", "wall time (min)"]
    keys = (("final_return", 1, 1.0), ("final_success", 2, 1.0), ("cumulative_catastrophes", 1, 1.0),
            ("catastrophes_after_random", 1, 1.0), ("cumulative_interceptions", 1, 1.0), ("wall_time_s", 1, 1 / 60))
    cells = [
        [row["env_id"].removeprefix("mbhi/"), _algo(row), ",".join(map(str, row["seeds"])), str(row["steps"]),
         *(_interval(row, key, digits, scale) for key, digits, scale in keys)]
        for row in rows
    ]
    return f"final: mean over each run's last {window} episodes; {_INTERVALS}", headers, cells


def _causes_table(rows: list[dict]) -> tuple[str, list[str], list[list[str]]]:
    """Why the catastrophes after the random frames got past the safety layer (core.safety.attribution)."""
    from core.safety.attribution import CAUSES

    headers = ["task", "algo", "attributed", *(cause.replace("_", " ") for cause in CAUSES)]
    keys = ("attributed_catastrophes", *(f"cause_{cause}" for cause in CAUSES))
    cells = [[row["env_id"].removeprefix("mbhi/"), _algo(row), *(_interval(row, key, 1) for key in keys)] for row in rows]
    return f"catastrophes after the random frames, by cause; {_INTERVALS}", headers, cells


def _as_markdown(title: str, headers: list[str], cells: list[list[str]]) -> str:
    """A table as GitHub markdown, its title as a caption line above it."""
    lines = [f"{title}:", "", "| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(row) + " |" for row in cells]
    return "\n".join(lines)
