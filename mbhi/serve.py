"""The whole service in one process: the REST API under uvicorn, the job runner, the viser view.

The composition root: the one module that assembles ``server`` (the API and the job runner) with
``labeling_ui`` (the view), which is why it lives beside the command line and not in either of them.

``mbhi serve`` runs :meth:`Service.serve` in the foreground (uvicorn handles Ctrl-C and SIGTERM);
tests run :meth:`Service.start` / :meth:`Service.stop`, which serve from a background thread on a
port of their choosing (``0``: a free one). Either way the schema is upgraded first, jobs whose workers
are gone are marked interrupted, and at shutdown the running jobs are stopped in order (they checkpoint
and end interrupted, resumable).

With ``workers > 1`` (``mbhi serve --workers N``) the API is served by N uvicorn worker processes on
the one socket (each builds its app with :func:`worker_app`), while the job runner and the view stay
in the main process. Several such services may share one database (PostgreSQL, or an SQLite file on
one machine): each job is run by exactly one of their runners (``server.jobs.lifecycle``).
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import uvicorn
from fastapi import FastAPI
from uvicorn.supervisors import Multiprocess

from server.api_cpu import pin_serving_thread, serve_pinned
from server.app import create_app
from server.db import Database
from server.jobs import lifecycle
from server.jobs.runner import JobRunner

log = logging.getLogger("mbhi.serve")
WORKER_SETTINGS_ENV = ("MBHI_WORKER_DATABASE_URL", "MBHI_WORKER_DATA_DIR", "MBHI_WORKER_VIEW_PORT", "MBHI_WORKER_PIN_API")


def worker_app() -> FastAPI:
    """The app of one API worker process of ``mbhi serve --workers N``, on the database, data folder
    and view port its parent process put in the environment (``WORKER_SETTINGS_ENV``). Called in the
    thread that runs the worker's event loop, which it pins to a CPU of its own (``server.api_cpu``)
    unless the parent says not to; the claim lasts as long as the process."""
    url, data_dir, view_port, pin_api = (os.environ[name] for name in WORKER_SETTINGS_ENV)
    app = create_app(Database(url), data_dir, view_port=int(view_port), upgrade=False)
    app.state.cpu_claim = pin_serving_thread() if pin_api == "1" else None
    return app


@dataclass
class Service:
    """API, job runner and viser view on one database and data folder.

    Args:
        database: the service's database (upgraded at start).
        data_dir: Blockers, checkpoints and job logs go here.
        host, port: where the API listens (``port=0``: a free port, see :attr:`port` once started).
        view_port: the viser view's port (``0``: a free one); ``None`` starts no view.
        max_jobs: how many jobs this service's runner runs at once.
        workers: API worker processes (1: the API is served from this process).
        job_lease_s: a running job whose heartbeat is older than this has lost its worker (interrupted).
        pin_api: each API process serves from one CPU of its own (``server.api_cpu``); the job runner,
            its training processes and the view are not pinned.
    """

    database: Database
    data_dir: Path
    host: str = "127.0.0.1"
    port: int = 8000
    view_port: int | None = 8080
    max_jobs: int = 2
    workers: int = 1
    job_lease_s: float = lifecycle.LEASE_S
    pin_api: bool = True
    runner: JobRunner | None = field(default=None, init=False)
    view: Any = field(default=None, init=False)
    view_error: str | None = field(default=None, init=False)
    _socket: socket.socket | None = field(default=None, init=False, repr=False)
    _server: uvicorn.Server | None = field(default=None, init=False, repr=False)
    _thread: threading.Thread | None = field(default=None, init=False, repr=False)

    @property
    def url(self) -> str:
        """The API's base URL (``http://host:port``)."""
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        return f"http://{host}:{self.port}"

    @property
    def view_url(self) -> str | None:
        """The viser view's URL, or ``None`` when no view runs."""
        if self.view is None:
            return None
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        return f"http://{host}:{self.view.port}"

    def _prepare(self) -> uvicorn.Server:
        self.data_dir = Path(self.data_dir)
        self.database.upgrade()
        # IPPROTO_TCP named, not left 0: asyncio turns Nagle off (TCP_NODELAY) only on connections whose
        # socket says TCP; with proto 0 every response waited ~40 ms for the client's delayed ACK.
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        self._socket = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
        self._socket.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._socket.bind((self.host, self.port))
        self._socket.listen(2048)  # connections wait in the backlog until the API (or its workers) accepts
        self.port = self._socket.getsockname()[1]
        self._start_view()
        view_port = self.view.port if self.view is not None else (self.view_port or 8080)
        app = create_app(self.database, self.data_dir, view_port=view_port, upgrade=False)
        self.runner = JobRunner(self.database, self.data_dir, max_concurrent=self.max_jobs, lease_s=self.job_lease_s)
        app.state.job_runner = self.runner
        self.runner.start()
        config = uvicorn.Config(app, log_level="warning", lifespan="off", timeout_graceful_shutdown=5)
        self._server = uvicorn.Server(config)
        return self._server

    def _start_view(self) -> None:
        if self.view_port is None:
            return
        try:
            from labeling_ui import start_view

            self.view = start_view(self.database, self.view_port, self.data_dir, self.host)  # where the API listens
        except Exception as error:  # the API and the jobs serve without the view; say why it is missing
            self.view_error = f"the viser view did not start: {type(error).__name__}: {error}"
            log.exception(self.view_error)

    def serve(self, ready: Callable[[Service], None] | None = None) -> None:
        """Serve in the foreground until interrupted (Ctrl-C, SIGTERM), then shut everything down.

        ``ready`` is called once the schema is upgraded, the runner and the view are up and the port is
        bound, just before requests are served (``mbhi serve`` seeds the demo and prints its URLs there).
        """
        server = self._prepare()
        try:
            if ready is not None:
                ready(self)
            if self.workers > 1:
                self._serve_from_workers(server.config)
            else:
                serve_pinned(lambda: server.run(sockets=[self._socket]), self.pin_api)
        finally:
            self._shutdown()

    def _serve_from_workers(self, single: uvicorn.Config) -> None:
        """Serve the bound socket from ``workers`` uvicorn processes until a signal stops them."""
        view_port = self.view.port if self.view is not None else (self.view_port or 8080)
        settings = (self.database.url, str(self.data_dir), str(view_port), "1" if self.pin_api else "0")
        for name, value in zip(WORKER_SETTINGS_ENV, settings, strict=True):
            os.environ[name] = value
        config = uvicorn.Config(
            "mbhi.serve:worker_app", factory=True, workers=self.workers, log_level=single.log_level,
            lifespan="off", timeout_graceful_shutdown=single.timeout_graceful_shutdown,
        )
        Multiprocess(config, sockets=[self._socket]).run()

    def start(self, timeout_s: float = 30.0) -> Service:
        """Serve from a background thread; returns once the API accepts connections."""
        server = self._prepare()
        sockets = [self._socket]
        self._thread = threading.Thread(target=serve_pinned, args=(lambda: server.run(sockets=sockets), self.pin_api), daemon=True)
        self._thread.start()
        deadline = time.monotonic() + timeout_s
        while not server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                self._shutdown()
                raise RuntimeError(f"the API did not start on {self.url}")
            time.sleep(0.02)
        return self

    def stop(self) -> None:
        """Stop serving, stop the jobs (interrupted, resumable) and the view."""
        if self._server is not None:
            self._server.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout=15)
        self._shutdown()

    def _shutdown(self) -> None:
        if self.runner is not None:
            self.runner.stop()
            self.runner = None
        if self.view is not None:
            self.view.stop()
            self.view = None
        if self._socket is not None:
            self._socket.close()
            self._socket = None

