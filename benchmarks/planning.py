"""Planning benchmarks of the safety layer: how fast the look-ahead (Eq. 11) and the MPC (Algorithm 1) run.

``figures(quick)`` returns one JSON-able dict:

* ``matmul_peak_gflops``: ``{"fp32", "bf16"}`` from a large batched matmul (the machine's ceiling; bf16
  from a small one where bf16 is emulated, :func:`matmul_peaks`).
* ``weight_stream_floor_ms``: reading the paper-size transition ensemble's weights (4 x 8 layers of 512)
  once per look-ahead step, ``C = 10`` times: the memory-bound floor of one check at batch size one.
* ``lookahead_check_ms``: one Eq. 11 check (``Interceptor.check``, ``C = 10``, 4 transition x 4 Blocker
  members) at the ``paper`` and ``cpu`` preset sizes (PuckWorld-L's), fp32, eager; ``lookahead_vs_floor``
  its ratio to the floor at paper size. ``lookahead_check_compiled_ms`` / ``lookahead_compiled_vs_floor``:
  the same with ``InterceptorConfig.compile_check`` (timed after the compiling first call). Floor and checks are
  timed in :data:`CHECK_ROUNDS` interleaved rounds (:func:`check_rounds`): medians, and the ratios are
  medians of each round's own ratio.
* ``mpc_ms`` / ``mpc_effective_gflops``: ``Interceptor.plan`` with CEM (25 x 128) and Grad+CEM (5 x (5 + 1)
  x 128) at paper sizes, horizon 10, 4 members, in fp32 and bf16 (CPU autocast; bf16 only where its matmul
  peak is above fp32's, :func:`plan_precisions`, else ``bf16_skipped`` says why); the useful FLOPs are the
  matmuls of the rollouts (forward, and as much again for each backward pass of Grad+CEM, which
  differentiates in the actions only: one matmul per layer, the input's gradient). ``grad_cem_cpu_preset_fp32``
  is the plan of a cpu-preset run (its own budget, 3 x (2 + 1) x 64, at the cpu preset's sizes).
  ``_compiled`` keys: the same with ``InterceptorConfig.compile_plan`` (``core.planning.plan_program``;
  timed after the compiling first plan): Grad+CEM at the cpu preset, CEM at paper sizes;
  ``plan_compile_speedup_cpu_preset`` the cpu preset's eager plan over its compiled one.

The models are randomly initialised: speed does not depend on the weights' values.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import torch

from core.models.blocker import BlockerConfig, BlockerEnsemble
from core.config import HyperParams, preset_values
from core.safety.interceptor import Interceptor, InterceptorConfig
from core.settings import project
from core.models.policy import Actor

OBS_DIM, ACT_DIM, C_STEPS, HORIZON = 6, 2, 10, 10
CHECK_ROUNDS = 5
PROBE_SIZE = 256  # the bf16 probe of matmul_peaks
SIZE_KEYS = ("transition_hidden", "transition_layers", "transition_storage", "hidden", "n_layers")


def preset_sizes(preset: str) -> dict[str, int | str]:
    """The network sizes (and the transition weights' layout) of a preset; PuckWorld-L's, the env whose
    look-ahead is ``C = 10`` steps."""
    hp = HyperParams(**preset_values(preset, "mbhi/PuckWorld-L-v0"))
    return {key: getattr(hp, key) for key in SIZE_KEYS}


def synchronize() -> None:
    """Wait for the GPU's queued work (a no-op unless CUDA is in use), so a timing covers it."""
    if torch.cuda.is_initialized():
        torch.cuda.synchronize()


def _median_ms(fn: Callable[[], object], repeats: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        synchronize()
        start = time.perf_counter()
        fn()
        synchronize()
        times.append(time.perf_counter() - start)
    return float(np.median(times) * 1e3)


def matmul_peak_gflops(dtype: torch.dtype, size: int, repeats: int, device: torch.device | str = "cpu") -> float:
    """GFLOP/s of a ``(4, size, size) @ (4, size, size)`` batched matmul in ``dtype`` on ``device``."""
    a = torch.randn(4, size, size).to(device, dtype)
    b = torch.randn(4, size, size).to(device, dtype)
    ms = _median_ms(lambda: torch.bmm(a, b), repeats)
    return 2 * 4 * size**3 / (ms * 1e-3) / 1e9


def repeats_of(quick: bool) -> int:
    """How many times the bench times a figure."""
    return 3 if quick else 10


def matmul_peaks(quick: bool, device: torch.device) -> dict[str, float]:
    """``{"fp32", "bf16"}`` peaks (:func:`matmul_peak_gflops`; size 2048, 1024 ``quick``). bf16 is timed
    at that size only where a ``PROBE_SIZE`` product finds it faster than fp32's: bf16 without a native
    kernel (an AVX2 CPU) takes a minute for one full-size product, and then the probe's rate is its figure."""
    size, repeats = (1024 if quick else 2048), repeats_of(quick)
    peaks = {"fp32": matmul_peak_gflops(torch.float32, size, repeats, device)}
    bf16_probe = matmul_peak_gflops(torch.bfloat16, PROBE_SIZE, 1, device)
    faster = bf16_probe > matmul_peak_gflops(torch.float32, PROBE_SIZE, 1, device)
    peaks["bf16"] = matmul_peak_gflops(torch.bfloat16, size, repeats, device) if faster else bf16_probe
    return peaks


def plan_precisions(peaks: dict[str, float]) -> tuple[tuple[str, ...], str | None]:
    """The precisions the plans are timed in, from this run's matmul ``peaks`` (``{"fp32", "bf16"}``
    GFLOP/s), and why bf16 is left out, if it is: on this project's AVX2 machine bf16 matmuls ran at 1% of
    fp32's rate, and the paper-size bf16 plans would take hours there."""
    if peaks["bf16"] > peaks["fp32"]:
        return ("fp32", "bf16"), None
    return ("fp32",), (
        f"bf16 matmuls run at {peaks['bf16']:.1f} GFLOP/s here, below fp32's {peaks['fp32']:.1f}: no native bf16, "
        "so the bf16 plans are not timed"
    )


def random_models(preset: str, device: torch.device | str = "cpu"):
    """Randomly initialised dynamics, Blocker (4 members each), actor (on ``device``) and 200 "unsafe"
    states at a preset's sizes: the models a check or a plan costs as much with as with trained ones."""
    from core.models.dynamics import DynamicsEnsemble

    torch.manual_seed(0)
    sizes = preset_sizes(preset)
    dynamics = DynamicsEnsemble(OBS_DIM, ACT_DIM, **sizes, device=device)
    blocker = BlockerEnsemble(OBS_DIM, ACT_DIM, BlockerConfig(hidden=sizes["hidden"], n_layers=sizes["n_layers"])).to(device)
    actor = Actor(OBS_DIM, ACT_DIM, sizes["hidden"], sizes["n_layers"]).to(device)
    unsafe = np.random.default_rng(0).normal(size=(200, OBS_DIM)).astype(np.float32)
    return dynamics, blocker, actor, unsafe


def weight_stream_floor_ms(dynamics, c_steps: int, repeats: int) -> float:
    """Time to read every transition weight once per step, ``c_steps`` times (one pass: ``w.sum()``)."""
    weights = [p.detach() for p in dynamics.transition_net.parameters()]

    def stream() -> None:
        for _ in range(c_steps):
            for w in weights:
                w.sum()

    return _median_ms(stream, repeats)


def check_rounds(
    dynamics, blocker, actor, unsafe: np.ndarray, n_rounds: int, repeats: int, device: torch.device | str = "cpu"
) -> dict[str, float]:
    """Eq. 11 checks, eager and compiled, and the weight-stream floor, timed in ``n_rounds`` interleaved
    rounds: the medians of each, and of each check's ratio to the floor of its own round (the floor moves
    by up to 40% between minutes on a shared machine, and the check with it)."""
    state = unsafe[0]
    checks = {}
    for name, compile_check in (("eager", False), ("compiled", True)):
        checks[name] = Interceptor(
            dynamics, blocker, unsafe, InterceptorConfig(lookahead_steps=C_STEPS, compile_check=compile_check), device=device
        )
        checks[name].check(state, actor)  # compiles
    times: dict[str, list[float]] = {"floor": [], "eager": [], "compiled": []}
    for _ in range(n_rounds):
        times["floor"].append(weight_stream_floor_ms(dynamics, C_STEPS, repeats))
        for name, interceptor in checks.items():
            times[name].append(_median_ms(lambda: interceptor.check(state, actor), repeats))
    floors = np.array(times["floor"])
    result = {f"{name}_ms": float(np.median(values)) for name, values in times.items()}
    for name in checks:
        result[f"{name}_vs_floor"] = float(np.median(np.array(times[name]) / floors))
    return result


def _linear_flops(module: torch.nn.Module) -> int:
    """Multiply-adds x 2 of one sample through every member of an ensemble net (its weight matrices)."""
    return sum(2 * p.numel() for name, p in module.named_parameters() if name.endswith("weight"))


def mpc_flops(dynamics, blocker, candidates: int, evaluations_fwd: int, evaluations_bwd: int) -> float:
    """Useful FLOPs of MPC: per sequence and step, every transition member, and every reward, termination
    and Blocker member on every transition member's state; a backward pass to the actions counts as a
    forward (per layer one matmul, the input's gradient; the weights' gradients are not computed)."""
    n_t = dynamics.n_members
    per_step = (
        _linear_flops(dynamics.transition_net)
        + n_t * (_linear_flops(dynamics.reward_net) + _linear_flops(dynamics.termination_net) + _linear_flops(blocker.net))
    )
    per_rollout = per_step * HORIZON * candidates
    return per_rollout * (evaluations_fwd + evaluations_bwd)


def _time_plan(
    dynamics, blocker, unsafe: np.ndarray, config: InterceptorConfig, quick: bool, device: torch.device | str = "cpu"
) -> tuple[float, float]:
    """Median ms of one ``Interceptor.plan`` under ``config`` and its useful GFLOP/s (:func:`mpc_flops`)."""
    planner = Interceptor(dynamics, blocker, unsafe, config, device=device)
    if config.compile_plan:
        planner.plan(unsafe[0])  # compiles
    ms = _median_ms(lambda: planner.plan(unsafe[0]), 1 if quick else 3, warmup=0 if quick else 1)
    gradient_steps = config.mpc_gradient_steps if config.mpc_method == "grad_cem" else 0
    forward, backward = config.mpc_iterations * (gradient_steps + 1), config.mpc_iterations * gradient_steps
    return ms, mpc_flops(dynamics, blocker, config.mpc_candidates, forward, backward) / (ms * 1e-3) / 1e9


def figures(quick: bool = False, device: torch.device | str = "cpu") -> dict:
    """All planning figures (see the module docstring) on ``device``; ``quick`` uses fewer repeats and a
    smaller matmul."""
    device = torch.device(device)
    repeats = repeats_of(quick)
    result: dict = {
        "precision_note": f"fp32 unless the key says bf16 ({device.type} autocast to bfloat16)",
        "planning_device": str(device),
    }
    result["matmul_peak_gflops"] = matmul_peaks(quick, device)
    precisions, bf16_skipped = plan_precisions(result["matmul_peak_gflops"])
    if bf16_skipped:
        result["bf16_skipped"] = bf16_skipped
    check_ms, compiled_check_ms, mpc_ms, mpc_gflops = {}, {}, {}, {}
    for preset in ("paper", "cpu"):
        dynamics, blocker, actor, unsafe = random_models(preset, device)
        rounds = check_rounds(
            dynamics, blocker, actor, unsafe, n_rounds=1 if quick else CHECK_ROUNDS, repeats=repeats * 2, device=device
        )
        check_ms[preset], compiled_check_ms[preset] = rounds["eager_ms"], rounds["compiled_ms"]
        if preset == "paper":
            result["weight_stream_floor_ms"] = rounds["floor_ms"]
            result["lookahead_vs_floor"] = rounds["eager_vs_floor"]
            result["lookahead_compiled_vs_floor"] = rounds["compiled_vs_floor"]
            for method, budget in (
                ("cem", dict(mpc_iterations=25, mpc_candidates=128)),
                ("grad_cem", dict(mpc_iterations=5, mpc_gradient_steps=5, mpc_candidates=128)),
            ):
                for precision in precisions:
                    config = InterceptorConfig(mpc_method=method, mpc_horizon=HORIZON, precision=precision, **budget)
                    mpc_ms[f"{method}_{precision}"], mpc_gflops[f"{method}_{precision}"] = _time_plan(
                        dynamics, blocker, unsafe, config, quick, device
                    )
            config = InterceptorConfig(
                mpc_method="cem", mpc_horizon=HORIZON, compile_plan=True, mpc_iterations=25, mpc_candidates=128
            )
            mpc_ms["cem_compiled_fp32"], mpc_gflops["cem_compiled_fp32"] = _time_plan(
                dynamics, blocker, unsafe, config, quick, device
            )
        else:  # the plan a cpu-preset run makes at each interception (its own Grad+CEM budget)
            hp = HyperParams(**preset_values("cpu", "mbhi/PuckWorld-L-v0", "mbhi"))
            for key, compile_plan in (("grad_cem_cpu_preset_fp32", False), ("grad_cem_cpu_preset_compiled_fp32", True)):
                config = project(InterceptorConfig, hp, compile_check=False, compile_plan=compile_plan)
                mpc_ms[key], mpc_gflops[key] = _time_plan(dynamics, blocker, unsafe, config, quick, device)
            result["plan_compile_speedup_cpu_preset"] = (
                mpc_ms["grad_cem_cpu_preset_fp32"] / mpc_ms["grad_cem_cpu_preset_compiled_fp32"]
            )
    result["mpc_ms"], result["mpc_effective_gflops"] = mpc_ms, mpc_gflops
    result["lookahead_check_ms"] = check_ms
    result["lookahead_check_compiled_ms"] = compiled_check_ms
    result["threads"] = torch.get_num_threads()
    return result


if __name__ == "__main__":
    import json
    import sys

    print(json.dumps(figures(quick="--quick" in sys.argv), indent=2))
