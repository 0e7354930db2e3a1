"""``mbhi rerun``: remake a run from its record's folder and say whether its metrics equal the record's."""

from __future__ import annotations

from pathlib import Path

import typer


def _fail(message: str) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code=2)


def register(app: typer.Typer) -> None:
    """Add ``mbhi rerun`` to ``app``."""

    @app.command()
    def rerun(
        run_folder: Path = typer.Argument(..., help="A run folder, or its archived copy (results/<task>/<run>)."),
        out: Path = typer.Option(..., "--out", help="Folder for the rerun's files."),
        blocker: Path | None = typer.Option(
            None, "--blocker", help="The Blocker file, where it is not beside the record or at its recorded path."
        ),
        oversight_data: Path | None = typer.Option(
            None, "--oversight-data", help="The oversight data (NPZ), where it is not beside the record or at its recorded path."
        ),
        force: bool = typer.Option(
            False, "--force", help="Rerun on other code than the record's (another commit, a modified tree): the metrics may differ."
        ),
        threads: int | None = typer.Option(
            None, "--threads", help="torch threads. Default: the record's (torch_threads), else torch's default."
        ),
        overwrite: bool = typer.Option(False, "--overwrite", help="Replace a run that OUT already holds."),
    ) -> None:
        """Rerun a record with its config, seed, device, threads and input files (checked by sha256) on its
        commit, then compare the new metrics.csv with the record's (every column but the wall time)."""
        import torch

        from core.learning.code_state import probe_code_state, recorded_code
        from core.learning.rerun import RerunError, code_refusals, metric_differences, read_payload, rerun_config
        from core.learning.run_folder import holds_run
        from mbhi.commands.train import run_in_foreground

        try:
            payload = read_payload(run_folder)
        except RerunError as error:
            _fail(str(error))
        refusals = code_refusals(recorded_code(payload), probe_code_state())
        if refusals and not force:
            _fail(f"cannot rerun {run_folder} on this checkout: {'; '.join(refusals)} (or pass --force, and the "
                  "metrics may differ)")
        for refusal in refusals:
            typer.echo(f"warning: {refusal}", err=True)
        if out.resolve() == run_folder.resolve():
            _fail(f"--out {out} is the record's own folder; choose another")
        if holds_run(out) and not overwrite:
            _fail(f"{out} already holds a run (metrics.csv or checkpoint.pt); pass --overwrite or choose another --out")
        try:
            config, notes = rerun_config(run_folder, out, payload,
                                         {"blocker_path": blocker, "oversight_data": oversight_data})
        except RerunError as error:
            _fail(str(error))
        for note in notes:
            typer.echo(note)
        threads = threads if threads is not None else payload.get("torch_threads")
        if threads is not None:
            if threads < 1:
                _fail(f"--threads must be >= 1, got {threads}")
            torch.set_num_threads(threads)
        run_in_foreground(config)
        differences = metric_differences(run_folder, out)
        if differences:
            typer.echo(f"the rerun's metrics.csv differs from the record's: {'; '.join(differences)}", err=True)
            raise typer.Exit(code=1)
        typer.echo(f"{out / 'metrics.csv'} equals the record's in every column but wall_time_s")
