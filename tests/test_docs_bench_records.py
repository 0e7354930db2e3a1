"""docs/performance.md's table of the AVX2 machine holds the figures of the bench records behind it
(results/bench/avx2-zen3-2026-12-19): each of its cells in the AVX2 column, made again from the JSON."""

import json
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RECORDS = ROOT / "results/bench/avx2-zen3-2026-12-19"
SECTION = "## A second machine: AVX2 only, no native bf16"


def _record(name: str) -> dict:
    return json.loads((RECORDS / name).read_text())


def _avx2_cells() -> dict[str, str]:
    """The table's rows: figure -> the AVX2 machine's cell."""
    text = (ROOT / "docs/performance.md").read_text()
    section = text[text.index(SECTION):]
    section = section[: section.index("\n## ", 1)]
    rows = [line.split(" | ") for line in section.splitlines() if line.startswith("| ") and "---" not in line]
    return {cells[0].lstrip("| "): cells[1] for cells in rows[1:]}


def test_the_avx2_table_is_made_from_its_records():
    full, one_thread, quick = (_record(f"bench{s}.json") for s in ("", "-training-1thread", "-training-1thread-quick"))
    peaks, mpc, share, steps = full["matmul_peak_gflops"], full["mpc_ms"], full["mpc_fraction_of_peak"], full["env_steps_per_s_training"]
    steps_1t = one_thread["env_steps_per_s_training"]
    speedup = mpc["grad_cem_cpu_preset_fp32"] / mpc["grad_cem_cpu_preset_compiled_fp32"]
    expected = {
        "matmul peak fp32 / bf16, GFLOP/s": f"{peaks['fp32']:.0f} / {peaks['bf16']:.1f} (emulated)",
        "CEM 25 x 128, paper sizes, compiled, share of the fp32 peak":
            f"**{share['cem_compiled_fp32']:.2f}** ({mpc['cem_compiled_fp32'] / 1e3:.1f} s)",
        "CEM 25 x 128, paper sizes, eager": f"{share['cem_fp32']:.2f} ({mpc['cem_fp32'] / 1e3:.1f} s)",
        "cpu-preset Grad+CEM plan, eager / compiled":
            f"{mpc['grad_cem_cpu_preset_fp32']:.0f} / {mpc['grad_cem_cpu_preset_compiled_fp32']:.0f} ms, **{speedup:.2f}x**",
        "look-ahead check, paper sizes, compiled, over the weight-stream floor": f"{full['lookahead_compiled_vs_floor']:.2f}x",
        "MBHI env steps/s while training, cpu preset, compiled / eager":
            f"{steps['mbhi']:.0f} / {steps['mbhi_eager']:.0f}, {full['update_speedup']['mbhi']:.2f}x "
            f"({steps_1t['mbhi']:.0f} / {steps_1t['mbhi_eager']:.0f}, {one_thread['update_speedup']['mbhi']:.2f}x)",
        "the cpu-preset MBHI step's share of the fp32 peak of its thread count":
            f"{full['train_fraction_of_peak']['cpu']:.2f} at two threads; one thread (`--quick`): "
            f"{quick['train_fraction_of_peak']['cpu']:.2f} of its {quick['matmul_peak_gflops']['fp32']:.0f} GFLOP/s",
        "the paper-size MBHI step's share of the fp32 peak":
            f"{full['train_fraction_of_peak']['paper']:.2f}; one thread (`--quick`): {quick['train_fraction_of_peak']['paper']:.2f}",
        "labelling queue p95, 8 overseers, SQLite / PostgreSQL":
            f"{full['queue_p95_ms_8_overseers']:.0f} / {full['queue_p95_ms_8_overseers_postgresql']:.0f} ms",
    }
    assert full["machine"]["torch_threads"] == 2 and one_thread["machine"]["torch_threads"] == 1
    assert "bf16_skipped" in full  # the run whose bench now ends on this machine
    assert _avx2_cells() == expected
