"""Issue 15's aims against the arithmetic of the cpu-preset step, from one `mbhi bench --json --section
training` record: the FLOPs of a step (torch.utils.flop_counter, as the bench counts them), the fastest
step the machine's own matmul peak allows, and the share of that peak each aim asks of the whole step.
docs/performance.md's table of it is checked against :func:`floor` by tests/test_docs_bench_records.py.

    python results/bench/aot-results-2026-12-22/scripts/flop_floor.py \
        results/bench/aot-updates-2026-12-22/bench-training-1thread-after.json
"""
import json
import sys

AIM_STEPS_PER_S = 370.0  # issue 15: MBHI on PuckWorld-H, one core
BENCH_KEYS = {"mbhi": "cpu", "hirl": "cpu_hirl", "steve": "cpu_steve", "ddpg": "cpu_ddpg"}


def floor(record: dict) -> dict:
    """Per algorithm: MFLOP a step, the step's time and rate at the fp32 matmul peak, the share of the
    peak now, and the shares that 3x the eager step and the issue's 370 steps/s ask for."""
    peak = record["matmul_peak_gflops"]["fp32"]
    out = {"fp32_peak_gflops": peak}
    for algo, key in BENCH_KEYS.items():
        step_s = record["train_step_ms"][key] / 1e3
        gflop = record["train_effective_gflops"][key] * step_s
        eager_steps_per_s = 1e3 / record["train_step_ms"][f"{key}_eager"]
        out[algo] = {
            "mflop_per_step": 1e3 * gflop,
            "floor_ms_at_peak": 1e3 * gflop / peak,
            "steps_per_s_at_peak": peak / gflop,
            "share_of_peak_now": record["train_fraction_of_peak"][key],
            "share_of_peak_for_3x_eager": 3 * eager_steps_per_s * gflop / peak,
            "share_of_peak_for_370_per_s": AIM_STEPS_PER_S * gflop / peak,
        }
    return out


if __name__ == "__main__":
    print(json.dumps(floor(json.load(open(sys.argv[1]))), indent=1))
