"""Where a run's tensors live: the ``--device`` setting and the copies between host and device.

``cpu``, ``cuda`` or ``auto`` (CUDA when ``torch.cuda.is_available()``, else the CPU), resolved once
per run by :func:`resolve_device`; ``cuda`` without CUDA is refused there, naming the problem. On the
device live the networks, their optimisers, each replay batch and the planner; the environments step
on the CPU, so every env step copies its observation up and the action down.

:func:`to_device` and :func:`to_host` make those copies one per direction: on the CPU they are the
plain ``torch.from_numpy`` and ``.numpy()`` of before (nothing moves, so no result does); on another
device the arrays are packed into one buffer, copied once, and split there.
"""

from __future__ import annotations

import contextlib
import platform
from collections.abc import Sequence
from typing import Literal

import numpy as np
import torch

DeviceName = Literal["auto", "cpu", "cuda"]
DEVICE_NAMES: tuple[str, ...] = ("auto", "cpu", "cuda")


class DeviceUnavailableError(ValueError):
    """The device asked for is not there (``cuda`` on a machine or torch build without CUDA)."""


def resolve_device(name: str | torch.device) -> torch.device:
    """The device a run uses for ``name``: ``auto`` is ``cuda`` when CUDA is available, else ``cpu``.

    Raises:
        DeviceUnavailableError: ``cuda`` without CUDA (a CPU build of torch or no GPU), or a name that
            is none of ``auto``, ``cpu``, ``cuda`` (``cuda:N`` picks a GPU).
    """
    text = str(name)
    if text == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(text)
    except RuntimeError:
        raise DeviceUnavailableError(f"unknown device {text!r}; expected one of {', '.join(DEVICE_NAMES)}") from None
    if device.type == "cpu":
        return device
    if device.type != "cuda":
        raise DeviceUnavailableError(f"unsupported device {text!r}; expected one of {', '.join(DEVICE_NAMES)}")
    if not torch.cuda.is_available():
        build = "this torch build has no CUDA" if torch.version.cuda is None else "no CUDA GPU is visible"
        raise DeviceUnavailableError(
            f"device {text!r} asked for, but CUDA is not available ({build}, torch {torch.__version__}); "
            "use --device cpu, or install a CUDA build of torch (README)"
        )
    if device.index is not None and device.index >= torch.cuda.device_count():
        raise DeviceUnavailableError(f"device {text!r} asked for, but only {torch.cuda.device_count()} CUDA device(s) exist")
    return device


def device_description(device: torch.device) -> dict[str, str]:
    """What a run records of its device (``config.json``, ``mbhi bench``): ``device`` and, on CUDA,
    ``device_name`` (the card)."""
    described = {"device": str(device)}
    if device.type == "cuda":
        described["device_name"] = torch.cuda.get_device_name(device)
    return described


def to_device(device: torch.device, *arrays: np.ndarray) -> tuple[torch.Tensor, ...]:
    """float32 tensors of ``arrays`` on ``device``: on the CPU ``torch.from_numpy`` of each (no copy);
    elsewhere packed into one host buffer and copied up once, then split on the device."""
    host = [np.asarray(array, dtype=np.float32) for array in arrays]
    if device.type == "cpu":
        return tuple(torch.from_numpy(array) for array in host)
    flat = torch.from_numpy(np.concatenate([array.reshape(-1) for array in host]))
    packed = flat.to(device, non_blocking=False)
    pieces, start = [], 0
    for array in host:
        pieces.append(packed[start : start + array.size].view(array.shape))
        start += array.size
    return tuple(pieces)


def to_host(*tensors: torch.Tensor) -> list[np.ndarray]:
    """float32 numpy arrays of ``tensors``: on the CPU ``.numpy()`` of each; on another device the
    tensors are packed into one, copied down once and split on the host."""
    if all(tensor.device.type == "cpu" for tensor in tensors):
        return [tensor.float().numpy() for tensor in tensors]
    packed = torch.cat([tensor.detach().float().reshape(-1) for tensor in tensors]).cpu().numpy()
    arrays, start = [], 0
    for tensor in tensors:
        n = tensor.numel()
        arrays.append(packed[start : start + n].reshape(tensor.shape))
        start += n
    return arrays


def bf16_emulated(device: torch.device) -> bool:
    """Whether ``device``'s bf16 matmuls lack a native kernel: an x86 CPU without AVX-512, which oneDNN's
    bf16 kernels need, and emulate it far slower than fp32 (docs/decisions.md, "Figures behind the code's
    choices"). False for CUDA and other CPUs."""
    if device.type != "cpu" or platform.machine().lower() not in ("x86_64", "amd64"):
        return False
    return not torch.cpu._is_avx512_supported()


def autocast(device: torch.device, precision: str) -> contextlib.AbstractContextManager:
    """bf16 autocast on ``device``'s type for ``precision="bf16"`` (the Interceptor's option), else nothing."""
    if precision == "bf16":
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


def module_devices(*modules: torch.nn.Module, optimizers: Sequence[torch.optim.Optimizer] = ()) -> set[torch.device]:
    """Every device that ``modules``' parameters and buffers and ``optimizers``' states live on (the
    placement tests: one device, the run's)."""
    devices = {t.device for m in modules for t in [*m.parameters(), *m.buffers()]}
    for optimizer in optimizers:
        devices |= {p.device for group in optimizer.param_groups for p in group["params"]}
        devices |= {v.device for state in optimizer.state.values() for v in state.values() if isinstance(v, torch.Tensor)}
    return devices
