"""A pure tensor function of some modules, compiled ahead of time with the modules' weights as its inputs:
the look-ahead check of ``core.safety.interceptor`` and the training updates of ``core.compiled_update``.

:class:`AheadOfTimeFunction` traces ``function(*args)`` with ``torch.export`` at the arguments' shapes and
compiles it with AOTInductor (``torch._inductor.aoti_compile_and_package``) into a C++ program. The
modules' parameters and buffers are inputs of that program, not constants compiled into it: every call
reads them where the modules hold them now (:class:`TensorSlots`), so training updates in place,
``load_state_dict`` and a parameter replaced by another are all seen, and a module replaced by another
compiles the function again. With ``AOTI_RUNTIME_CHECK_INPUTS`` set (this module sets it) the program
checks every input's shape, strides and dtype against the traced ones and raises on a mismatch. A
function that takes gradients with ``torch.func`` and writes to its inputs in place (a training update:
parameters, Adam's moments, normalisers) is traced by ``make_fx`` first (``through_aten``), and the
program writes those inputs where they are held.

Against ``torch.compile`` a call skips Dynamo's guard evaluation (some 400 guards for the look-ahead
check, mostly on module attributes) and its Python wrapper, which brings the paper-size check of
``core.safety.interceptor`` closer to its weight-stream floor (docs/decisions.md, "Figures behind the code's
choices").

A compiled program is kept between processes (:func:`package_cache_folder`), under a key of everything
it depends on (:func:`program_key`): the traced graph with its shapes, every input's layout, the lifted
constants, inductor's settings, torch's version and the CPU. Since the weights are inputs, not
constants, the next training run of the same sizes loads the program instead of compiling it again
(AOTInductor's C++ build takes tens of seconds; inductor's own caches do not cover it).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import platform
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import torch
from torch import nn
from torch.fx.experimental.proxy_tensor import make_fx
from torch._export.utils import _compiling_state_context
from torch._inductor.runtime.cache_dir_utils import cache_dir

os.environ.setdefault("AOTI_RUNTIME_CHECK_INPUTS", "1")


class TensorSlots:
    """Where a set of modules holds its parameters and buffers, read in a fixed order.

    Args:
        modules: the top modules; every submodule's ``_parameters`` and ``_buffers`` are read.
    """

    def __init__(self, modules: Sequence[nn.Module]) -> None:
        self.modules = tuple(modules)
        # a module that two of them share holds its tensors once (one program input each)
        submodules = list(dict.fromkeys(sub for module in self.modules for sub in module.modules()))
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


def trace(
    function: Callable[..., tuple[torch.Tensor, ...]], slots: TensorSlots, args: Sequence[torch.Tensor],
    *, through_aten: bool = False,
):
    """``torch.export``'s program of ``function(*args)`` with the tensors in ``slots`` as its first inputs.

    With ``through_aten`` the function is first traced to an aten graph by ``make_fx`` on fake tensors:
    ``torch.func`` transforms (a training update's ``torch.func.grad``) do not survive ``torch.export``'s
    own tracing, which lifts the transformed tensors as constants. In-place writes to the inputs (the
    parameters, the optimiser's moments, the normalisers' statistics) stay in-place writes of the program.
    """
    traced: nn.Module = _Traced(function, slots)
    inputs = (slots.tensors(), tuple(args))
    if through_aten:
        inputs = ([tensor.detach() for tensor in inputs[0]], tuple(arg.detach() for arg in inputs[1]))
        with _compiling_state_context():  # as torch.export's tracing: torch.compiler.is_compiling() holds
            traced = make_fx(traced, tracing_mode="fake")(*inputs)  # a GraphModule, exported as it is
    return torch.export.export(traced, inputs, strict=False)


def package_cache_folder() -> Path:
    """Where compiled programs are kept: ``mbhi-aoti`` in inductor's cache folder (``$TORCHINDUCTOR_CACHE_DIR``,
    by default ``/tmp/torchinductor_<user>``), so that clearing inductor's caches clears it too."""
    return Path(cache_dir()) / "mbhi-aoti"


@functools.cache
def _cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; ``platform.processor()`` elsewhere): the C++ program is
    built for the machine's instruction set."""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor()


# inductor's settings that a build writes: AOTInductor leaves the platform it built for (the CPU's ISA,
# the machine; both in the key already) in ``aot_inductor.metadata``, so that it differs after the first build
_WRITTEN_BY_BUILDS = {"aot_inductor.metadata"}


def _graph_text(program: torch.export.ExportedProgram) -> str:
    """The program as text without the source lines its nodes came from (``# File: ...`` comments, which
    name ``make_fx``'s generated code by a counter of the process and the project's files by line)."""
    return "\n".join(line for line in str(program).splitlines() if not line.lstrip().startswith("# File:"))


def program_key(program: torch.export.ExportedProgram, inputs: Sequence[torch.Tensor]) -> str:
    """A digest of what AOTInductor's program for ``program`` called on ``inputs`` depends on: the traced
    graph (its operations, shapes and Python constants; not where in the source they came from), each
    input's shape, strides, dtype and device, the lifted constants' values, inductor's settings, torch's
    version and the CPU."""
    digest = hashlib.sha256()

    def add(part: str | bytes) -> None:
        digest.update(part if isinstance(part, bytes) else part.encode())
        digest.update(b"\0")

    settings = torch._inductor.config.save_config_portable()
    for part in (torch.__version__, torch.backends.cpu.get_cpu_capability(), _cpu_model(), _graph_text(program),
                 repr(sorted((name, value) for name, value in settings.items() if name not in _WRITTEN_BY_BUILDS))):
        add(part)
    for tensor in inputs:
        add(f"{tuple(tensor.shape)} {tensor.stride()} {tensor.dtype} {tensor.device}")
    for name, constant in sorted(program.constants.items()):
        add(name)
        if isinstance(constant, torch.Tensor):
            add(constant.detach().cpu().contiguous().view(-1).view(torch.uint8).numpy().tobytes())
        else:
            add(repr(constant))
    return digest.hexdigest()[:40]


class AheadOfTimeFunction:
    """``function(*args) -> tuple of tensors``, reading ``modules``, compiled for ``args``' shapes.

    Build it inside the grad mode and autocast context its calls run in: building traces and compiles
    under them (20 to 40 seconds for the look-ahead check on a 2-core machine), or loads the program a
    build of the same key left in ``cache`` (:attr:`from_cache`; none with inductor's
    ``force_disable_caches``, ``TORCHINDUCTOR_FORCE_DISABLE_CACHES=1``). A call runs the program on
    the modules' tensors as they are then (``slots.hold(modules)`` says whether the modules are still
    the ones it was built for).

    Args:
        function: a function of tensors only, which reads ``modules``' parameters and buffers.
        modules: the modules it reads. args: example arguments (their shapes and dtypes are the program's).
        cache: the folder of kept programs (default :func:`package_cache_folder`).
        through_aten: trace to an aten graph first (:func:`trace`): for functions that take gradients
            with ``torch.func`` or write to their inputs.
    """

    def __init__(
        self,
        function: Callable[..., tuple[torch.Tensor, ...]],
        modules: Sequence[nn.Module],
        args: Sequence[torch.Tensor],
        cache: Path | None = None,
        through_aten: bool = False,
    ) -> None:
        self.slots = TensorSlots(modules)
        program = trace(function, self.slots, args, through_aten=through_aten)
        with contextlib.ExitStack() as stack:
            if torch._inductor.config.force_disable_caches:  # built for this process only
                folder = Path(stack.enter_context(tempfile.TemporaryDirectory()))
            else:
                folder = package_cache_folder() if cache is None else Path(cache)
            key = program_key(program, [*self.slots.tensors(), *args])
            self._loader, self.from_cache = _kept_or_built(program, folder / f"{key}.pt2")

    def __call__(self, *args: torch.Tensor) -> list[torch.Tensor]:
        return self._loader.run([*self.slots.tensors(), *args])


def _kept_or_built(program: torch.export.ExportedProgram, path: Path):
    """The loader of the program kept at ``path`` and ``True``; else (none, or one that does not load,
    with a warning) of ``program`` built and renamed to ``path``, and ``False``."""
    if path.exists():
        try:
            loader = _load(path)
            os.utime(path)  # used now: not pruned (see _compile)
            return loader, True
        except Exception as error:  # noqa: BLE001 -- a damaged or foreign file: compiled again, replaced
            warnings.warn(f"the compiled program {path} could not be loaded, compiling it again: {error}", stacklevel=3)
    path.parent.mkdir(parents=True, exist_ok=True)
    os.replace(_compile(program, path.parent), path)  # whole or not at all, should two processes build it at once
    return _load(path), False


STALE_BUILD_SECONDS = 3600.0
"""A build's temporary file older than this was left by a killed process (a build takes under a minute)."""
UNUSED_PROGRAM_SECONDS = 30 * 86400.0
"""A kept program no run has loaded for this long (30 days) is removed at the next build (2 to 3 MB each)."""


def _compile(program: torch.export.ExportedProgram, folder: Path) -> Path:
    """AOTInductor's package of ``program``, written to a new file in ``folder`` (removed if the build fails).
    The files of builds killed over :data:`STALE_BUILD_SECONDS` ago, and the kept programs unused for
    :data:`UNUSED_PROGRAM_SECONDS` (a load refreshes a program's time), are removed first."""
    for pattern, age in ((".building-*", STALE_BUILD_SECONDS), ("[!.]*.pt2", UNUSED_PROGRAM_SECONDS)):
        for old in folder.glob(pattern):
            with contextlib.suppress(OSError):  # another process may remove it first
                if time.time() - old.stat().st_mtime > age:
                    old.unlink()
    handle, name = tempfile.mkstemp(dir=folder, prefix=".building-", suffix=".pt2")
    os.close(handle)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*LeafSpec", category=FutureWarning)  # torch's own packaging
            return Path(torch._inductor.aoti_compile_and_package(program, package_path=name))
    except BaseException:
        Path(name).unlink(missing_ok=True)
        raise


def _load(path: Path):
    return torch._inductor.aoti_load_package(str(path)).loader
