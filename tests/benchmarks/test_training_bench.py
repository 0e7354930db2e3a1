"""benchmarks/training.py: the training-speed figures are measured and sane."""

import pytest

from benchmarks import training as bench_training
from tests.support.threads import single_thread  # noqa: F401  (fixture)


@pytest.mark.slow
@pytest.mark.usefixtures("single_thread")
def test_figures_quick():
    figures = bench_training.figures(quick=True)
    for preset in ("cpu", "paper"):
        assert figures["train_step_ms"][preset] > 0
        assert figures["train_effective_gflops"][preset] > 0
        assert 0.5 < figures["safety_overhead_vs_steve"][preset] < 3.0
    # the paper preset's 8x512 transition model costs more per step than the cpu preset
    assert figures["train_step_ms"]["paper"] > figures["train_step_ms"]["cpu"]
    assert figures["env_steps_per_s_training"]["mbhi"] > 0
    # the compiled check is measured beside the eager one, in the same interleaved rounds
    assert 0.5 < figures["safety_overhead_vs_steve"]["cpu_compiled"] < 3.0
    assert figures["env_steps_per_s_training"]["mbhi_compiled"] > 0
    # every off-policy algorithm of the cpu preset, compiled and eager, with its FLOP rate and its dispatch count
    algos = {"mbhi", "hirl", "steve", "ddpg"}
    assert set(figures["env_steps_per_s_training"]) == algos | {f"{a}_eager" for a in algos} | {"mbhi_compiled"}
    assert {"cpu_hirl", "cpu_steve", "cpu_ddpg", "cpu_eager", "cpu_ddpg_eager"} <= set(figures["train_effective_gflops"])
    assert set(figures["update_speedup"]) == algos | {"paper", "paper_steve"}
    calls = figures["aten_calls_per_step"]
    assert calls["ddpg_eager"] < calls["steve_eager"] < calls["mbhi_eager"]
    assert all(calls[algo] < calls[f"{algo}_eager"] for algo in algos)  # the compiled programs dispatch less
    assert figures["training_precision"] == "float32"

