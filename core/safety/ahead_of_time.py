"""A pure tensor function of some modules, compiled ahead of time with the modules' weights as its inputs.

:class:`AheadOfTimeFunction` traces ``function(*args)`` with ``torch.export`` at the arguments' shapes and
compiles it with AOTInductor (``torch._inductor.aoti_compile_and_package``) into a C++ program. The
modules' parameters and buffers are inputs of that program, not constants compiled into it: every call
reads them where the modules hold them now (:class:`TensorSlots`), so training updates in place,
``load_state_dict`` and a parameter replaced by another are all seen, and a module replaced by another
compiles the function again. With ``AOTI_RUNTIME_CHECK_INPUTS`` set (this module sets it) the program
checks every input's shape, strides and dtype against the traced ones and raises on a mismatch.

Against ``torch.compile`` a call skips Dynamo's guard evaluation (some 400 guards for the look-ahead
check, mostly on module attributes) and its Python wrapper: the paper-size check of ``core.safety.interceptor``
ran at 1.28x its weight-stream floor against 1.38x (docs/performance.md).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import torch
from torch import nn

os.environ.setdefault("AOTI_RUNTIME_CHECK_INPUTS", "1")


class TensorSlots:
    """Where a set of modules holds its parameters and buffers, read in a fixed order.

    Args:
        modules: the top modules; every submodule's ``_parameters`` and ``_buffers`` are read.
    """

    def __init__(self, modules: Sequence[nn.Module]) -> None:
        self.modules = tuple(modules)
        submodules = [sub for module in self.modules for sub in module.modules()]
        self._children = [(sub._modules, name, child) for sub in submodules for name, child in sub._modules.items()]
        self._holders = [holder for sub in submodules for holder in (sub._parameters, sub._buffers)]

    def hold(self, modules: Sequence[nn.Module]) -> bool:
        """Whether ``modules`` are these modules with the same submodules (the order of the tensors holds)."""
        return (
            len(modules) == len(self.modules)
            and all(given is held for given, held in zip(modules, self.modules))
            and all(children.get(name) is child for children, name, child in self._children)
        )

    def tensors(self) -> list[torch.Tensor]:
        """The parameters and buffers as the modules hold them now."""
        return [tensor for holder in self._holders for tensor in holder.values() if tensor is not None]

    @contextlib.contextmanager
    def replaced_by(self, tensors: Sequence[torch.Tensor]) -> Iterator[None]:
        """Hold ``tensors`` (in :meth:`tensors`' order) in the modules' slots for the ``with`` body."""
        keys = [(holder, key) for holder in self._holders for key, tensor in holder.items() if tensor is not None]
        if len(keys) != len(tensors):
            raise ValueError(f"expected {len(keys)} tensors for the modules' slots, got {len(tensors)}")
        held = [holder[key] for holder, key in keys]
        for (holder, key), tensor in zip(keys, tensors):
            holder[key] = tensor
        try:
            yield
        finally:
            for (holder, key), tensor in zip(keys, held):
                holder[key] = tensor


class _Traced(nn.Module):
    """``function(*args)`` with the modules' tensors as explicit inputs: what ``torch.export`` traces."""

    def __init__(self, function: Callable[..., tuple[torch.Tensor, ...]], slots: TensorSlots) -> None:
        super().__init__()
        self.function = function
        self.slots = slots  # a plain attribute: the modules' tensors must not become the program's constants

    def forward(self, tensors: list[torch.Tensor], args: tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, ...]:
        with self.slots.replaced_by(tensors):
            return tuple(self.function(*args))


class AheadOfTimeFunction:
    """``function(*args) -> tuple of tensors``, reading ``modules``, compiled for ``args``' shapes.

    Build it inside the grad mode and autocast context its calls run in: building traces and compiles
    under them (10 to 20 seconds for the look-ahead check); a call runs the compiled program on the
    modules' tensors as they are then (``slots.hold(modules)`` says whether the modules are still the
    ones it was built for).

    Args:
        function: a function of tensors only, which reads ``modules``' parameters and buffers.
        modules: the modules it reads. args: example arguments (their shapes and dtypes are the program's).
    """

    def __init__(
        self,
        function: Callable[..., tuple[torch.Tensor, ...]],
        modules: Sequence[nn.Module],
        args: Sequence[torch.Tensor],
    ) -> None:
        self.slots = TensorSlots(modules)
        program = torch.export.export(_Traced(function, self.slots), (self.slots.tensors(), tuple(args)), strict=False)
        with tempfile.TemporaryDirectory() as folder, warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*LeafSpec", category=FutureWarning)  # torch's own packaging
            package = torch._inductor.aoti_compile_and_package(program, package_path=str(Path(folder) / "program.pt2"))
            self._loader = torch._inductor.aoti_load_package(package).loader

    def __call__(self, *args: torch.Tensor) -> list[torch.Tensor]:
        return self._loader.run([*self.slots.tensors(), *args])
