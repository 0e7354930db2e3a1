"""docs/performance.md's bench tables hold the figures of the records behind them: the AVX2 machine's
(results/bench/avx2-zen3-2026-12-19) and the updates compiled ahead of time
(results/bench/aot-updates-2026-12-22) and its FLOP floor (results/bench/aot-results-2026-12-22), each
cell made again from the JSON."""

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RECORDS = ROOT / "results/bench/avx2-zen3-2026-12-19"
SECTION = "## A second machine: AVX2 only, no native bf16"


def _record(name: str) -> dict:
    return json.loads((RECORDS / name).read_text())


def _table_rows(heading: str) -> dict[str, list[str]]:
    """The rows of the tables in the section under ``heading``: first cell -> the others."""
    text = (ROOT / "docs/performance.md").read_text()
    section = text[text.index(heading):]
    section = section[: section.index("\n## ", 1)]
    rows = [line.strip("| ").split(" | ") for line in section.splitlines() if line.startswith("| ") and "---" not in line]
    return {cells[0]: cells[1:] for cells in rows}


def _avx2_cells() -> dict[str, str]:
    """The table's rows: figure -> the AVX2 machine's cell."""
    rows = list(_table_rows(SECTION).items())
    return {figure: cells[0] for figure, cells in rows[1:]}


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


def test_the_ahead_of_time_updates_table_is_made_from_its_records():
    records = ROOT / "results/bench/aot-updates-2026-12-22"
    before, after = (json.loads((records / f"bench-training-1thread-{when}.json").read_text()) for when in ("before", "after"))
    algos, shares = ("mbhi", "hirl", "steve", "ddpg"), ("cpu", "cpu_hirl", "cpu_steve", "cpu_ddpg")
    steps, share = after["env_steps_per_s_training"], after["train_fraction_of_peak"]
    expected = {
        "compiled over eager, same rounds, before": [f"{before['update_speedup'][a]:.2f}x" for a in algos],
        "compiled over eager, same rounds, now": [f"**{after['update_speedup'][a]:.2f}x**" for a in algos],
        "env steps/s now, compiled / eager": [f"{steps[a]:,.0f} / {steps[f'{a}_eager']:,.0f}" for a in algos],
        "share of the fp32 peak now, compiled / eager": [f"{share[k]:.2f} / {share[f'{k}_eager']:.2f}" for k in shares],
    }
    names = {"mbhi": "MBHI", "hirl": "HIRL", "steve": "STEVE", "ddpg": "DDPG"}
    for line in (records / "inproc-round1.jsonl").read_text().splitlines():  # the two ways in one process
        run = json.loads(line)
        expected[f"{names[run['algo']]}, {run['env'][5:-3]}"] = [
            f"{run['torch_compile']:.2f}", f"{run['aoti']:.2f}", f"{run['torch_compile'] / run['aoti']:.2f}x"]
    rows = _table_rows("## The updates compiled ahead of time")
    assert {figure: rows[figure] for figure in expected} == expected
    assert before["machine"]["torch_threads"] == after["machine"]["torch_threads"] == 1


def test_the_flop_floor_table_is_made_from_its_record():
    """Issue 15's aims against the step's FLOPs: each cell from results/bench/aot-results-2026-12-22's
    ``flop_floor.floor`` of the bench record it names."""
    script = ROOT / "results/bench/aot-results-2026-12-22/scripts/flop_floor.py"
    spec = importlib.util.spec_from_file_location("flop_floor", script)
    flop_floor = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(flop_floor)
    floor = flop_floor.floor(json.loads((ROOT / "results/bench/aot-updates-2026-12-22/bench-training-1thread-after.json").read_text()))
    algos = list(flop_floor.BENCH_KEYS)
    expected = {
        f"cpu preset, PuckWorld-H, one thread, fp32 peak {floor['fp32_peak_gflops']:.0f} GFLOP/s": ["MBHI", "HIRL", "STEVE", "DDPG"],
        "FLOPs of a step (`torch.utils.flop_counter`, as the bench counts)": [f"{floor[a]['mflop_per_step']:.0f} M" for a in algos],
        "the step at the matmul peak, all else free":
            [f"{floor[a]['floor_ms_at_peak']:.2f} ms ({floor[a]['steps_per_s_at_peak']:,.0f} /s)" for a in algos],
        "share of the peak now (compiled)": [f"{floor[a]['share_of_peak_now']:.2f}" for a in algos],
        "share of the peak that 3x the eager step needs": [f"{floor[a]['share_of_peak_for_3x_eager']:.2f}" for a in algos],
        "share of the peak that the issue's 370 steps/s needs": [f"{floor[a]['share_of_peak_for_370_per_s']:.2f}" for a in algos],
    }
    rows = _table_rows("## The updates compiled ahead of time")
    assert {figure: rows.get(figure) for figure in expected} == expected


def test_the_queue_instructions_table_is_made_from_its_records():
    """Issue 19's upserts of arrays: each cell from the callgrind counts of
    results/bench/queue-instructions-2026-12-22, in the order they were counted."""
    counts = [json.loads(line) for line in (ROOT / "results/bench/queue-instructions-2026-12-22/instructions-ab.jsonl").read_text().splitlines()]

    def cell(backend: str, code: str) -> str:
        cells = ", ".join(f"{r['millions_per_pair']:.2f}" for r in counts if r["backend"] == backend and r["code"] == code)
        return f"**{cells}**" if (backend, code) == ("pg", "/work/main") else cells

    expected = {
        "API instructions a pair, millions": ["base (82ba354)", "arrays"],
        "SQLite": [cell("sqlite", "/tmp/base"), cell("sqlite", "/work/main")],
        "PostgreSQL": [cell("pg", "/tmp/base"), cell("pg", "/work/main")],
    }
    assert {r["pairs"] for r in counts} == {100} and len(counts) == 8
    rows = _table_rows("## The labelling queue with 8 overseers")
    assert {figure: rows.get(figure) for figure in expected} == expected
