"""The oversight view: a viser server with one :class:`~labeling_ui.client_view.ClientView` per tab.

``mbhi serve`` calls :func:`start_view` beside uvicorn. Each browser tab that connects gets its own GUI,
scene, playback and overseer session (viser's per-client API); two threads serve them all: a ticker
that advances every client's playback, and a poller, which reads the service layer every
``live_poll_s`` seconds for the clients watching a run and for every client's run lists, Catastrophes
list, Results tab and Oversight tab, and sends again the labels kept while the database was away.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import viser

from labeling_ui.client_view import ClientView
from labeling_ui.replay import Recorder
from labeling_ui.session import OverseerSession
from labeling_ui.sources import ReviewSource
from server.db import Database
from server.db_outage import is_outage


class OversightView:
    """The running view.

    Args:
        database: the service's database (every read and write goes through ``server.services``).
        port: where to serve; ``0`` picks a free port (viser also moves on when a port is taken, so
            read :attr:`port`).
        data_dir: the service's data folder.
        host: interface to bind (``0.0.0.0``: every one; ``mbhi serve`` passes its ``--host``).
        tick_hz: playback updates per second.
        live_poll_s: seconds between reads of a watched run's latest episode (and of the runs'
            catastrophes the clients list).
    """

    def __init__(
        self,
        database: Database,
        port: int = 8080,
        data_dir: Path | str = ".",
        *,
        host: str = "127.0.0.1",
        tick_hz: float = 20.0,
        live_poll_s: float = 2.0,
    ) -> None:
        self.database = database
        self.data_dir = Path(data_dir)
        self.reviews = ReviewSource(database)
        self.recorder = Recorder()
        self.clients: dict[int, ClientView] = {}
        self._clients_lock = threading.Lock()
        self._stop = threading.Event()
        self._tick_s = 1.0 / tick_hz
        self._live_poll_s = live_poll_s
        self.server = viser.ViserServer(host=host, port=port, label="MBHI oversight", verbose=False)
        self.server.gui.configure_theme(control_width="large", show_share_button=False, show_logo=False)
        self.server.gui.main_panel.dock_right()
        self.server.scene.set_up_direction("+z")
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        self._threads = [
            threading.Thread(target=self._tick_loop, name="oversight-ticker", daemon=True),
            threading.Thread(target=self._poll_loop, name="oversight-live", daemon=True),
        ]
        for thread in self._threads:
            thread.start()

    @property
    def port(self) -> int:
        """The port the view listens on."""
        return self.server.get_port()

    def _on_connect(self, client: viser.ClientHandle) -> None:
        view = ClientView(client, OverseerSession(self.database), self.reviews, self.recorder)
        with self._clients_lock:
            self.clients[client.client_id] = view

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._clients_lock:
            view = self.clients.pop(client.client_id, None)
        if view is not None:
            view.close()

    def _snapshot(self) -> list[ClientView]:
        with self._clients_lock:
            return list(self.clients.values())

    def _tick_loop(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(self._tick_s):
            now = time.monotonic()
            dt, last = now - last, now
            for view in self._snapshot():
                try:
                    view.tick(dt)
                except Exception as exc:  # a client that went away mid-update must not stop the others
                    view.playback.pause()
                    print(f"[oversight] playback of client {view.client.client_id} stopped: {exc!r}")

    def _poll_loop(self) -> None:
        while not self._stop.wait(self._live_poll_s):
            for view in self._snapshot():
                self._refresh(view, "kept labels", view.resend_kept)
                self._refresh(view, "runs", view.poll_runs)
                self._refresh(view, "catastrophes", view.poll_catastrophes)
                self._refresh(view, "results", view.poll_results)
                self._refresh(view, "oversight", view.poll_oversight)
                if view.live_run_id is None:
                    continue
                try:
                    view.poll_live()
                except Exception as exc:
                    view.live_run_id = None
                    print(f"[oversight] live watch of client {view.client.client_id} stopped: {exc!r}")

    @staticmethod
    def _refresh(view: ClientView, what: str, poll) -> None:
        """One of a client's lists refreshed by the poller; a failed read is reported and tried again next time."""
        try:
            poll()
        except Exception as exc:
            if not is_outage(exc):  # a database that is away is said once, by its outage tracker
                print(f"[oversight] {what} of client {view.client.client_id} not refreshed: {exc!r}")

    def stop(self) -> None:
        """Stop the threads and the viser servers."""
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=2.0)
        self.recorder.stop()
        self.server.stop()


def start_view(database: Database, port: int, data_dir: Path, host: str = "127.0.0.1") -> OversightView:
    """Start the oversight view on ``host``'s ``port`` (``mbhi serve`` calls this beside uvicorn, with
    the API's interface)."""
    return OversightView(database, port, data_dir, host=host)
