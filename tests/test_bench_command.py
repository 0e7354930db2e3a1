"""``mbhi bench``: one clean JSON object on stdout, and ratios against the run's own peak."""

import json
import subprocess
import sys

import pytest

import envs
from benchmarks.planning import plan_precisions
from mbhi.commands.bench import ratios_to_peak


def test_bench_json_is_one_object_on_stdout_although_pybullet_prints():
    out = subprocess.run(
        [sys.executable, "-m", "mbhi.cli", "bench", "--json", "--quick", "--section", "envs"],
        capture_output=True, text=True, timeout=300, check=True,
    ).stdout
    figures = json.loads(out)
    assert set(figures["env_steps_per_s"]) == set(envs.ENV_IDS)
    assert all(rate > 0 for rate in figures["env_steps_per_s"].values())


def test_effective_flops_are_read_against_the_peak_of_their_precision():
    figures = {
        "matmul_peak_gflops": {"fp32": 200.0, "bf16": 400.0},
        "mpc_effective_gflops": {"cem_fp32": 100.0, "cem_bf16": 100.0},
        "train_effective_gflops": {"paper": 50.0},
        "training_precision": "float32",
    }
    ratios = ratios_to_peak(figures)
    assert ratios["mpc_fraction_of_peak"] == {"cem_fp32": 0.5, "cem_bf16": 0.25}
    assert ratios["train_fraction_of_peak"] == {"paper": 0.25}
    del figures["mpc_effective_gflops"]  # the training section alone (its peak measured by measure())
    assert ratios_to_peak(figures) == {"train_fraction_of_peak": {"paper": 0.25}}


def test_bf16_plans_are_timed_only_where_bf16_matmuls_outrun_fp32():
    """On a CPU without bf16 instructions (this project's AVX2 machine: 1.1 GFLOP/s against 86 in fp32) the
    paper-size bf16 plans would take hours; the bench leaves them out and says why."""
    assert plan_precisions({"fp32": 178.0, "bf16": 390.0}) == (("fp32", "bf16"), None)
    precisions, why = plan_precisions({"fp32": 86.0, "bf16": 1.1})
    assert precisions == ("fp32",)
    assert "1.1 GFLOP/s" in why and "86.0" in why and "not timed" in why


@pytest.mark.slow  # compiles the check
def test_check_rounds_time_both_checks_against_the_floor_of_their_round():
    from benchmarks.planning import check_rounds, random_models

    rounds = check_rounds(*random_models("cpu"), n_rounds=1, repeats=3)
    assert set(rounds) == {"floor_ms", "eager_ms", "compiled_ms", "eager_vs_floor", "compiled_vs_floor"}
    assert all(value > 0 for value in rounds.values())
    for name in ("eager", "compiled"):  # one round: the ratio is that round's own
        assert rounds[f"{name}_vs_floor"] == rounds[f"{name}_ms"] / rounds["floor_ms"]
