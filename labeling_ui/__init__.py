"""The viser 3D oversight view: labelling, live watch, interception and catastrophe replay.

``start_view(database, port, data_dir, host) -> OversightView`` (``.port``, ``.stop()``) is what ``mbhi
serve`` calls, with the interface its API listens on; everything the view reads or writes goes through ``server.services``. The viser and
service imports wait until the view is started, so ``labeling_ui.playback`` and ``labeling_ui.timeline``
import without them.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from labeling_ui.app import OversightView
    from server.db import Database

__all__ = ["OversightView", "start_view"]


def start_view(database: Database, port: int, data_dir: Path, host: str = "127.0.0.1") -> OversightView:
    """Start the oversight view on ``host``'s ``port`` (``0``: a free one); see
    :class:`labeling_ui.app.OversightView`."""
    from labeling_ui.app import start_view as _start_view

    return _start_view(database, port, data_dir, host)


def __getattr__(name: str):
    if name == "OversightView":
        from labeling_ui.app import OversightView

        return OversightView
    raise AttributeError(f"module 'labeling_ui' has no attribute {name!r}")
