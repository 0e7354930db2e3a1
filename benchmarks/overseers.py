"""The eight overseers of ``benchmarks.server``'s queue figure, and the floor it is compared with, and the
overseers who work on while ``benchmarks.queue_rerank`` re-ranks the queue, run in a process of their own.

A lab's overseers are browsers on other machines; in the bench's own process their eight HTTP clients
would share the server's interpreter lock and stretch every request it serves. This module imports only
httpx, so the spawned process starts in well under a second.
"""

from __future__ import annotations

import threading
import time

import httpx

WARMUP_ROUNDS = 1


def queue_latencies(url: str, project_id: int, tokens: list[str], rounds: int, warmup: int = WARMUP_ROUNDS) -> list[float]:
    """Each overseer (one thread per token) asks the queue at ``url`` for 10 items and labels them,
    ``warmup`` + ``rounds`` times; the latencies (s) of the queue requests after the warm-up rounds.

    The warm-up keeps a server's first requests out of the figure: each process compiles the queue's
    statements and imports what its first request needs once, and eight overseers arriving together
    make eight such requests, 5% of 160 (the bench's rounds were 20 then), which set the p95 of a cold
    server (200 to 700 ms each).

    Raises:
        RuntimeError: naming the first error an overseer met (the request, the status and the answer's
            body, or an empty queue), after every thread has ended. httpx's own errors cannot cross back
            to the parent process: they do not unpickle, and the parent would see a broken process pool.
    """
    latencies: list[float] = []
    lock = threading.Lock()

    def overseer(client: httpx.Client, _errors: list) -> None:
        for round_ in range(warmup + rounds):
            start = time.perf_counter()
            response = client.post(f"/api/projects/{project_id}/queue", params={"n": 10})
            elapsed = time.perf_counter() - start
            response.raise_for_status()
            if round_ >= warmup:
                with lock:
                    latencies.append(elapsed)
            items = response.json()
            if not items:  # the bench's project holds thousands of open transitions
                raise RuntimeError(f"the queue at {url} answered an overseer no items (round {round_})")
            body = {"labels": [{"transition_id": i["transition"]["id"], "catastrophe": False} for i in items]}
            client.post("/api/labels", json=body).raise_for_status()

    errors = _each_overseer(url, tokens, overseer, timeout=60)
    if errors:
        raise errors[0]
    return latencies


def _each_overseer(url: str, tokens: list[str], work, timeout: float) -> list[RuntimeError]:
    """Run ``work(client, errors)`` in one thread per token, each with its own signed-in client, and return
    the errors they met as ``RuntimeError``s naming the request, status and body (httpx's own errors do not
    unpickle across processes; see :func:`queue_latencies`), once every thread has ended; ``work`` may stop
    at its next round once ``errors`` holds one."""
    errors: list[RuntimeError] = []

    def overseer(token: str) -> None:
        try:
            with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {token}"}, timeout=timeout) as client:
                work(client, errors)
        except httpx.HTTPStatusError as exc:
            errors.append(RuntimeError(f"{exc}; the answer's body: {exc.response.text[:1000]}"))
        except httpx.HTTPError as exc:
            errors.append(RuntimeError(f"{type(exc).__name__} on {exc.request.method} {exc.request.url}: {exc}"))
        except RuntimeError as exc:
            errors.append(exc)

    threads = [threading.Thread(target=overseer, args=(t,)) for t in tokens]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    return errors


def timed_requests(url: str, project_id: int, tokens: list[str], stop, out) -> None:
    """Each overseer (one thread per token) asks the queue at ``url`` for 10 items and labels them, round
    after round, until ``stop`` (a ``multiprocessing.Event``) is set; then puts on ``out`` (a
    ``multiprocessing.Queue``) one list of ``(kind, started, seconds)``: ``kind`` ``"queue"`` or
    ``"label"``, ``started`` the request's start on the wall clock (``time.time()``, to set against the
    database's timestamps), or one ``RuntimeError`` naming the first error an overseer met (see
    :func:`queue_latencies`; an empty queue is one too: the bench's project holds a million open
    transitions).
    """
    records: list[tuple[str, float, float]] = []
    lock = threading.Lock()

    def timed(kind: str, send):
        started, start = time.time(), time.perf_counter()
        response = send()
        elapsed = time.perf_counter() - start
        response.raise_for_status()
        with lock:
            records.append((kind, started, elapsed))
        return response

    def overseer(client: httpx.Client, errors: list) -> None:
        while not stop.is_set() and not errors:
            items = timed("queue", lambda: client.post(f"/api/projects/{project_id}/queue", params={"n": 10})).json()
            if not items:
                raise RuntimeError(f"the queue at {url} answered an overseer no items")
            body = {"labels": [{"transition_id": i["transition"]["id"], "catastrophe": False} for i in items]}
            timed("label", lambda: client.post("/api/labels", json=body))

    errors = _each_overseer(url, tokens, overseer, timeout=120)
    out.put(errors[0] if errors else records)


def floor_requests(url: str, n: int) -> None:
    """``n`` requests of the service's index page (no token, no database) from one client: the HTTP
    stack's own cost of a request, the floor ``benchmarks.server`` divides the queue's CPU by.

    Raises:
        RuntimeError: naming the status and body of an answer other than 200 (see :func:`queue_latencies`).
    """
    with httpx.Client(base_url=url, timeout=60) as client:
        for _ in range(n):
            response = client.get("/")
            if response.status_code != 200:
                raise RuntimeError(f"GET {url}/ answered {response.status_code}: {response.text[:1000]}")
