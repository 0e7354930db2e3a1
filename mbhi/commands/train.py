"""``mbhi train``: one training run (Algorithm 2) in the foreground, with a progress bar."""

from __future__ import annotations

from pathlib import Path

import typer

from core.sink import NullSink


class ProgressSink(NullSink):
    """A :class:`core.sink.RunSink` that drives a tqdm bar and shows the latest episode's figures
    (the rest of what a run reports goes to its files only)."""

    def __init__(self, total: int) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=total, unit="step", dynamic_ncols=True)

    def on_progress(self, step: int, total: int) -> None:
        self.bar.update(step - self.bar.n)

    def on_metrics(self, row: dict) -> None:
        self.bar.set_postfix(
            ep=row["episode"], ret=f"{row['return']:.0f}", cat=row["cumulative_catastrophes"],
            icpt=row["cumulative_interceptions"], lam=f"{row['lambda']:.2f}", refresh=False,
        )

    def close(self) -> None:
        self.bar.close()


def register(app: typer.Typer) -> None:
    """Add ``mbhi train`` and ``mbhi compare`` to ``app``."""
    register_compare(app)

    @app.command()
    def train(
        env: str = typer.Option(..., "--env", help="Environment id, e.g. mbhi/PuckWorld-H-v0."),
        algo: str = typer.Option("mbhi", "--algo", help="mbhi | hirl | steve | ddpg | ppo."),
        preset: str = typer.Option("cpu", "--preset", help="cpu | paper."),
        steps: int = typer.Option(20_000, "--steps", help="Total env steps (with --resume: the new total)."),
        seed: int = typer.Option(0, "--seed"),
        out: Path = typer.Option(..., "--out", help="Output folder (metrics.csv, checkpoint.pt, ...)."),
        blocker: Path | None = typer.Option(None, "--blocker", help="Blocker file (mbhi, hirl)."),
        oversight_data: Path | None = typer.Option(
            None, "--oversight-data", help="Labelled transitions (NPZ) behind the Blocker; seeds u of Eq. 13."
        ),
        resume: bool = typer.Option(False, "--resume", help="Continue from OUT/checkpoint.pt."),
        overrides: list[str] = typer.Option([], "--set", help="Override a hyper-parameter: key=value (repeatable)."),
        threads: int | None = typer.Option(
            None, "--threads", help="torch threads for this process (1 is fastest for the cpu preset's small nets)."
        ),
    ) -> None:
        """Train an agent (Algorithm 2 of the paper) and write metrics, checkpoints and interceptions."""
        import torch
        from pydantic import ValidationError

        from core.config import TrainConfig, parse_overrides
        from core.trainer import train as run_training

        try:
            config = TrainConfig(
                env_id=env, algo=algo, preset=preset, steps=steps, seed=seed, out_dir=out,
                blocker_path=blocker, oversight_data=oversight_data, overrides=parse_overrides(overrides),
            )
        except ValidationError as error:
            problems = "; ".join(
                f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" if e["loc"] else e["msg"] for e in error.errors()
            )
            raise typer.BadParameter(problems) from None
        except ValueError as error:
            raise typer.BadParameter(str(error)) from None
        if threads is not None:
            if threads < 1:
                raise typer.BadParameter(f"--threads must be >= 1, got {threads}")
            torch.set_num_threads(threads)
        sink = ProgressSink(steps)
        try:
            summary = run_training(config, sink=sink, resume=resume)
        except (FileNotFoundError, ValueError) as error:
            sink.close()
            typer.echo(f"error: {error}", err=True)
            raise typer.Exit(code=2) from None
        sink.close()
        typer.echo(
            f"{summary.steps} steps, {summary.episodes} episodes, "
            f"catastrophes {summary.cumulative_catastrophes}, interceptions {summary.cumulative_interceptions}, "
            f"mean return (last 10) {summary.mean_return_last_10}, wrote {config.out_dir}"
        )


def _plot_curves(rows: list[dict], runs: list, path: Path, window: int) -> None:
    """Figures 5 and 6 of the paper for these runs: return and cumulative catastrophes over env steps,
    mean and standard deviation over seeds, one panel pair per environment."""
    import warnings

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from core.run_compare import curves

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


def register_compare(app: typer.Typer) -> None:
    """Add ``mbhi compare`` to ``app``."""

    @app.command()
    def compare(
        runs: list[Path] = typer.Argument(..., help="Run folders, or folders holding run folders."),
        window: int = typer.Option(20, "--window", help="Episodes the final return and success average over."),
        as_json: bool = typer.Option(False, "--json", help="Print the table as JSON."),
        plot: Path | None = typer.Option(None, "--plot", help="Also draw return and catastrophe curves (PNG)."),
    ) -> None:
        """Compare runs across seeds: final return, success, cumulative catastrophes and interceptions."""
        import json

        from rich.console import Console
        from rich.table import Table

        from core.run_compare import compare as compare_runs
        from core.run_compare import find_runs, load_run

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
        table = Table(title=f"final: mean over each run's last {window} episodes; mean ± std over seeds")
        for name in ("env", "algo", "seeds", "steps", "final return", "final success", "catastrophes",
                     "interceptions"):
            table.add_column(name)
        for row in rows:
            cells = [f"{row[f'{k}_mean']:.{d}f} ± {row[f'{k}_std']:.{d}f}" for k, d in (
                ("final_return", 1), ("final_success", 2), ("cumulative_catastrophes", 1),
                ("cumulative_interceptions", 1))]
            env_name = row["env_id"].removeprefix("mbhi/")
            table.add_row(env_name, row["algo"], ",".join(map(str, row["seeds"])), str(row["steps"]), *cells)
        Console(width=max(Console().width, 120)).print(table)
