"""The ``mbhi`` commands, one module per group; what several of them share is here."""

from __future__ import annotations

import typer


def warn_if_dirty(made: str) -> None:
    """Print the one-line warning (``core.learning.code_state.CodeState.dirty_warning``) of a command that
    makes ``made`` (runs, or a file runs depend on: a Blocker, oversight data) on a modified tree, before
    the work starts."""
    from core.learning.code_state import probe_code_state

    warning = probe_code_state().dirty_warning(made)
    if warning is not None:
        typer.echo(warning, err=True)
