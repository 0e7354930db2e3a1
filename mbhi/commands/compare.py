"""``mbhi compare``: finished runs grouped by environment and algorithm, statistics over seeds, curves."""

from __future__ import annotations

from pathlib import Path

import typer


CURVES = {"return": "return", "catastrophes": "cumulative_catastrophes"}


def _plot_curves(records: list, path: Path, window: int, which: str) -> None:
    """Figures 5 and 6 of the paper for these runs (``core.evaluation.run_compare.RunRecords``): return
    and cumulative catastrophes over env steps, the seeds' mean and 95% bootstrap band
    (``core.evaluation.run_compare.group_curves``), one line per algorithm and variant, one panel per
    environment (``which``: both rows, or one of them); a dotted line marks each step where a run took up
    a new Blocker (``GroupCurves.blocker_changes``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from core.evaluation.run_compare import group_curves
    from core.evaluation.run_tables import curve_title

    keys = list(CURVES.values()) if which == "both" else [CURVES[which]]
    groups = group_curves(records, window)
    env_ids = sorted({group.env_id for group in groups})
    # one colour per algorithm and variant across every panel
    labels = sorted({group.label for group in groups})
    palette = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    colours = {label: palette[i % len(palette)] for i, label in enumerate(labels)}
    fig, axes = plt.subplots(len(keys), len(env_ids), figsize=(4.5 * len(env_ids), 3.5 * len(keys)), squeeze=False)
    for group in groups:
        column = env_ids.index(group.env_id)
        for axis, key in zip(axes[:, column], keys):
            mean, low, high = group.bands[key]
            colour = colours[group.label]
            axis.plot(group.grid, mean, color=colour, label=f"{group.label}, {len(group.seeds)} seeds")
            axis.fill_between(group.grid, low, high, alpha=0.2, color=colour, linewidth=0)
            for step, label in group.blocker_changes:  # a run took up a new Blocker while it trained
                axis.axvline(step, color=colour, linestyle=":", linewidth=1)
                axis.annotate(label, (step, 1.0), xycoords=("data", "axes fraction"), fontsize="x-small",
                              color=colour, ha="left", va="top")
    for column, env_id in enumerate(env_ids):
        axes[0, column].set_title(env_id.removeprefix("mbhi/"))
        for axis, key in zip(axes[:, column], keys):
            axis.set_ylabel(curve_title(key, window))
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
        stretch: int | None = typer.Option(
            None, "--stretch", help="Also the return and success rate over each stretch of this many env steps (how fast they learn)."
        ),
        late_blocks: bool = typer.Option(
            False, "--late-blocks",
            help="Also split the catastrophes blocked and not saved by when the block began: inside the check's "
            "window (fewer than C steps before: the check fired late) or from its first step (the plans had C steps).",
        ),
        versions: bool = typer.Option(
            False, "--versions", help="With --markdown: also the table of each group's code versions (always in the text output)."
        ),
    ) -> None:
        """Compare runs across seeds: final return, success, cumulative catastrophes and interceptions, and the
        code versions of each group (mixed: more than one commit; dirty: a modified tree)."""
        import json

        from rich.console import Console
        from rich.table import Table

        from core.evaluation.run_compare import compare as compare_runs
        from core.evaluation.run_compare import (
            by_stretch, find_runs, hidden_differences, read_run, repeated_seeds, summarize,
        )
        from core.evaluation.run_tables import as_markdown, compare_tables, versions_table

        if curves not in ("both", *CURVES):
            typer.echo(f"error: --curves must be both, {' or '.join(CURVES)}, got {curves!r}", err=True)
            raise typer.Exit(code=2)
        try:
            records = [read_run(path) for path in find_runs(runs)]
            results = [summarize(record, window) for record in records]
        except (OSError, ValueError) as error:
            typer.echo(f"error: {error}", err=True)
            raise typer.Exit(code=2) from None
        rows = compare_runs(results)
        if stretch is not None:
            try:
                for row, stretches in zip(rows, by_stretch(records, results, stretch)):
                    row["by_stretch"] = stretches
            except ValueError as error:
                typer.echo(f"error: --stretch {error}", err=True)
                raise typer.Exit(code=2) from None
        for warning in [*hidden_differences(results), *repeated_seeds(results)]:
            typer.echo(f"warning: {warning}", err=True)
        if plot is not None:
            _plot_curves(records, plot, window, curves)
        if as_json:
            typer.echo(json.dumps(rows, indent=2))
            return
        tables = compare_tables(rows, window, late_blocks)
        if markdown:
            typer.echo("\n\n".join(as_markdown(*table) for table in [*tables, *([versions_table(rows)] if versions else [])]))
            return
        tables.append(versions_table(rows))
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
        keep_inputs: bool = typer.Option(
            True, "--keep-inputs/--no-keep-inputs",
            help="Keep a copy of each small input file (the Blocker) beside the records; with --no-keep-inputs "
            "the record names it by sha256 only (for a Blocker kept once elsewhere: `mbhi rerun --blocker`).",
        ),
    ) -> None:
        """Keep finished runs' records (config, summary, gzipped metrics, catastrophes and small interception
        files; no checkpoint) where `mbhi compare` reads them, e.g. results/<task>/<run>."""
        from core.evaluation.run_archive import archive_run

        for run in runs:
            try:
                written = archive_run(run, into / run.name, overwrite=overwrite, keep_inputs=keep_inputs)
            except (OSError, ValueError) as error:
                typer.echo(f"error: {error}", err=True)
                raise typer.Exit(code=2) from None
            typer.echo(f"{run} -> {into / run.name}: {', '.join(path.name for path in written)}")
