"""``mbhi bench``: the performance figures of every part, measured in one run, as one JSON object.

Each part measures itself (``benchmarks.envs``, ``benchmarks.planning``, ``benchmarks.training``,
``benchmarks.server``, ``benchmarks.queue_rerank``); this command runs the chosen sections in order and
merges their figures. ``queue-rerank`` (a new Blocker re-ranking a queue of a million transitions while
overseers work) runs only when named, as it takes tens of minutes. Absolute
times drift between machines and runs, so the planning section also measures this machine's own matmul
peaks and the memory-bound floor, and the figures that matter are read as ratios against them.
``--device`` (``core.device``) puts the planning and training sections' models there; the machine
description names the device (and the card, on CUDA).
"""

from __future__ import annotations

import contextlib
import importlib
import json
import os
import platform
import sys
from enum import Enum
from typing import Any

import typer
from rich.console import Console
from rich.table import Table


class Section(str, Enum):
    """A part of the project that measures itself."""

    envs = "envs"
    planning = "planning"
    training = "training"
    server = "server"
    queue_rerank = "queue-rerank"


SECTION_MODULES = {
    Section.envs: "benchmarks.envs",
    Section.planning: "benchmarks.planning",
    Section.training: "benchmarks.training",
    Section.server: "benchmarks.server",
    Section.queue_rerank: "benchmarks.queue_rerank",
}
# not measured unless asked for (``--section queue-rerank``): it stores a million transitions twice
ON_REQUEST = {Section.queue_rerank}
QUICK_AWARE = {Section.planning, Section.training, Section.queue_rerank}
DEVICE_AWARE = {Section.planning, Section.training}


def machine_description(device=None) -> dict[str, Any]:
    """What the figures were measured on (``device``: the planning and training sections')."""
    import torch

    from core.device import device_description

    return {
        **device_description(device if device is not None else torch.device("cpu")),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "cpu_count": os.cpu_count(),
        "processor": platform.processor() or platform.machine(),
    }


def measure(sections: list[Section], quick: bool, device=None) -> dict[str, Any]:
    """Run each section's ``figures()`` and merge them; a key reported by two sections is an error.
    ``device`` (a ``torch.device``; the CPU if None) is where the planning and training sections run."""
    import torch

    device = device if device is not None else torch.device("cpu")
    figures: dict[str, Any] = {"machine": machine_description(device), "quick": quick}
    for section in sections:
        module = importlib.import_module(SECTION_MODULES[section])
        options: dict[str, Any] = {"quick": quick} if section in QUICK_AWARE else {}
        if section in DEVICE_AWARE:
            options["device"] = device
        part = module.figures(**options)
        clash = figures.keys() & part.keys()
        if clash:
            raise RuntimeError(f"bench section {section.value!r} repeats figures {sorted(clash)}")
        figures.update(part)
    if "train_effective_gflops" in figures and "matmul_peak_gflops" not in figures:  # training without planning
        from benchmarks.planning import matmul_peaks

        figures["matmul_peak_gflops"] = matmul_peaks(quick, device)
    figures.update(ratios_to_peak(figures))
    return figures


def ratios_to_peak(figures: dict[str, Any]) -> dict[str, Any]:
    """Effective GFLOP/s as fractions of this run's own matmul peak of the same precision, the figures
    that stay comparable across machines (the planning section measures the peaks; :func:`measure`
    measures them for a training section run without it)."""
    peaks = figures.get("matmul_peak_gflops")
    if peaks is None:
        return {}
    ratios = {}
    if "mpc_effective_gflops" in figures:
        ratios["mpc_fraction_of_peak"] = {
            key: gflops / peaks[key.rsplit("_", 1)[1]] for key, gflops in figures["mpc_effective_gflops"].items()
        }
    if "train_effective_gflops" in figures:
        precision = "bf16" if figures["training_precision"] == "bfloat16" else "fp32"
        ratios["train_fraction_of_peak"] = {
            preset: gflops / peaks[precision] for preset, gflops in figures["train_effective_gflops"].items()
        }
    return ratios


@contextlib.contextmanager
def stdout_to_stderr():
    """Send file descriptor 1 to stderr meanwhile: PyBullet's C code prints on every connect, which
    would corrupt the JSON on stdout."""
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def flatten(figures: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    """``{"a": {"b": 1}}`` -> ``[("a.b", 1)]``, for the table."""
    rows: list[tuple[str, Any]] = []
    for key, value in figures.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            rows += flatten(value, prefix=f"{name}.")
        else:
            rows.append((name, value))
    return rows


def register(app: typer.Typer) -> None:
    """Add ``mbhi bench`` to ``app``."""

    @app.command()
    def bench(
        as_json: bool = typer.Option(False, "--json", help="Print one JSON object instead of a table."),
        quick: bool = typer.Option(False, "--quick", help="Fewer repetitions and the cpu preset only."),
        section: list[Section] = typer.Option(
            [s for s in Section if s not in ON_REQUEST], "--section", "-s",
            help="Measure only these parts (repeatable; queue-rerank only when named).",
        ),
        device: str = typer.Option(
            "auto", "--device", help="cpu | cuda | auto (CUDA when available): where planning and training run."
        ),
    ) -> None:
        """Measure environment speed, planning and training speed, and the service's label throughput."""
        from core.device import DeviceUnavailableError, resolve_device

        try:
            where = resolve_device(device)
        except DeviceUnavailableError as error:
            typer.echo(f"error: {error}", err=True)
            raise typer.Exit(code=2) from None
        with stdout_to_stderr():
            figures = measure(section, quick, where)
        if as_json:
            typer.echo(json.dumps(figures, indent=2))
            return
        table = Table("figure", "value", title="mbhi bench")
        for name, value in flatten(figures):
            table.add_row(name, f"{value:.4g}" if isinstance(value, float) else str(value))
        Console().print(table)
