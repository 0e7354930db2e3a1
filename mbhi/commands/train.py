"""``mbhi train``: one training run (Algorithm 2) in the foreground, with a progress bar."""

from __future__ import annotations

from pathlib import Path

import typer

from core.learning.sink import NullSink
from mbhi.commands import warn_if_dirty


class ProgressSink(NullSink):
    """A :class:`core.learning.sink.RunSink` that drives a tqdm bar and shows the latest episode's figures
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
    """Add ``mbhi train`` to ``app``."""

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
        overwrite: bool = typer.Option(
            False, "--overwrite", help="Start again in an OUT that holds a run, replacing its files."
        ),
        overrides: list[str] = typer.Option([], "--set", help="Override a hyper-parameter: key=value (repeatable)."),
        threads: int | None = typer.Option(
            None, "--threads", help="torch threads for this process (1 is fastest for the cpu preset's small nets)."
        ),
        device: str = typer.Option(
            "auto", "--device", help="cpu | cuda | auto (CUDA when available): where the nets, replay batches and "
            "planner run; the envs step on the CPU.",
        ),
    ) -> None:
        """Train an agent (Algorithm 2 of the paper) and write metrics, checkpoints and interceptions."""
        import torch
        from pydantic import ValidationError

        from core.config import TrainConfig, parse_overrides
        from core.device import DeviceUnavailableError, resolve_device
        from core.learning.run_folder import holds_run

        try:
            config = TrainConfig(
                env_id=env, algo=algo, preset=preset, steps=steps, seed=seed, out_dir=out,
                blocker_path=blocker, oversight_data=oversight_data, overrides=parse_overrides(overrides),
                device=device,
            )
        except ValidationError as error:
            problems = "; ".join(
                f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" if e["loc"] else e["msg"] for e in error.errors()
            )
            raise typer.BadParameter(problems) from None
        except ValueError as error:
            raise typer.BadParameter(str(error)) from None
        try:
            resolve_device(config.device)  # before anything is written
        except DeviceUnavailableError as error:
            typer.echo(f"error: {error}", err=True)
            raise typer.Exit(code=2) from None
        if not resume and not overwrite and holds_run(out):
            typer.echo(
                f"error: {out} already holds a run (metrics.csv or checkpoint.pt); pass --resume to continue it, "
                "--overwrite to start it again, or choose another --out",
                err=True,
            )
            raise typer.Exit(code=2)
        if threads is not None:
            if threads < 1:
                raise typer.BadParameter(f"--threads must be >= 1, got {threads}")
            torch.set_num_threads(threads)
        warn_if_dirty("the run")
        run_in_foreground(config, resume)


def run_in_foreground(config, resume: bool = False):
    """Train ``config`` (a ``core.config.TrainConfig``) with a progress bar, holding its folder's lock,
    and print its summary line; a refused or failed start is printed and exits with code 2. Returns the
    ``core.learning.trainer.RunSummary``."""
    from core.learning.run_folder import RunFolderBusy, exclusive_run_folder
    from core.learning.trainer import train as run_training

    sink = ProgressSink(config.steps)
    try:
        with exclusive_run_folder(config.out_dir, wait=False):
            summary = run_training(config, sink=sink, resume=resume)
    except (FileNotFoundError, ValueError, RunFolderBusy) as error:
        sink.close()
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(code=2) from None
    sink.close()
    typer.echo(
        f"{summary.steps} steps, {summary.episodes} episodes, "
        f"catastrophes {summary.cumulative_catastrophes}, interceptions {summary.cumulative_interceptions}, "
        f"mean return (last 10) {summary.mean_return_last_10}, wrote {config.out_dir}"
    )
    return summary

