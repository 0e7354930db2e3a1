"""core/evaluation/bench_training.py: the training-speed figures are measured and sane."""

import pytest

from core.evaluation import bench_training
from learning_fixtures import single_thread  # noqa: F401  (fixture)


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
    # every off-policy algorithm of the cpu preset, with its FLOP rate and its dispatch count
    assert set(figures["env_steps_per_s_training"]) == {"mbhi", "mbhi_compiled", "hirl", "steve", "ddpg"}
    assert {"cpu_hirl", "cpu_steve", "cpu_ddpg"} <= set(figures["train_effective_gflops"])
    calls = figures["aten_calls_per_step"]
    assert set(calls) == {"mbhi", "hirl", "steve", "ddpg"} and calls["ddpg"] < calls["steve"] < calls["mbhi"]
    assert figures["training_precision"] == "float32"

