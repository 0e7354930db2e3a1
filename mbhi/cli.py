"""The ``mbhi`` command line: one typer app, each group of commands registered by its own module."""

import typer

from mbhi.commands import bench, compare, export, rerun, safety, server, sweep, train

app = typer.Typer(
    name="mbhi",
    help="Safe model-based RL with human intervention (MBHI): train, oversee, serve, benchmark.",
    no_args_is_help=True,
    add_completion=False,
)



@app.callback()
def main() -> None:
    """Safe model-based RL with human intervention (MBHI): train, oversee, serve, benchmark."""


for commands in (train, rerun, sweep, compare, safety, server, export, bench):
    commands.register(app)


if __name__ == "__main__":
    app()
