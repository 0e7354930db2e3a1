"""docs/performance.md's table is made from the `mbhi bench --json` records behind it: every cell is made
again here from the JSON files in results/bench/, so the table cannot drift from them. The table lies
between the markers

    <!-- mbhi bench records -->
    (the table :func:`render` prints)
    <!-- end mbhi bench records -->

and ``python -m tests.test_docs_bench_records`` rewrites it after a record is added or replaced."""

import json
import statistics
from pathlib import Path

from tests.support.doc_block import DocBlock

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs/performance.md"
BLOCK = DocBlock(DOC, "mbhi bench records")

# The records, by the name the table's last column gives them (docs/performance.md says which command
# made each): the newest full run, the newest training section, the newest server sections and the
# queue's re-rank at a million transitions.
FULL = "results/bench/avx2-zen3-2026-12-19/bench.json"
TRAINING = "results/bench/aot-updates-2026-12-22/bench-training-1thread-after.json"
SERVER = "results/bench/queue-instructions-2026-12-22/spread/bench-server-upsert-*.json"
RERANK = "results/bench/queue-rerank-2026-12-23/bench-queue-rerank.json"
RERANK_AB = "results/bench/queue-rerank-2026-12-23/ab-100000.jsonl"  # the code before the fix, then after
RECORDS = {"full": FULL, "training": TRAINING, "server": SERVER, "queue-rerank": RERANK, "queue-rerank-ab": RERANK_AB}
ALGOS = {"mbhi": "MBHI", "hirl": "HIRL", "steve": "STEVE", "ddpg": "DDPG"}
SHARE_KEYS = {"mbhi": "cpu", "hirl": "cpu_hirl", "steve": "cpu_steve", "ddpg": "cpu_ddpg"}
TASKS = ("PuckWorld-L", "PuckWorld-H", "Reacher", "Ant-Limit", "Ant-Block")


def _load(pattern: str) -> list[dict]:
    """The records of the files ``pattern`` matches: a JSON object each, or one a line (``.jsonl``)."""
    paths = sorted(ROOT.glob(pattern))
    assert paths, f"no record matches {pattern}"
    if pattern.endswith(".jsonl"):
        return [json.loads(line) for path in paths for line in path.read_text().splitlines() if line.strip()]
    return [json.loads(path.read_text()) for path in paths]


def _spread(runs: list[dict], key: str, digits: int) -> str:
    """``median [lowest, highest]`` of one figure over several runs of a section."""
    values = [run[key] for run in runs]
    return f"{statistics.median(values):,.{digits}f} [{min(values):,.{digits}f}, {max(values):,.{digits}f}]"


def _thousands(x: float) -> str:
    return f"{x / 1e3:.1f}k"


def rows() -> list[tuple[str, str, str, str]]:
    """The table's rows: figure, value, the value against the machine's own matmul peak (or the floor
    it is read against), and the record it comes from."""
    (full,), (training,), server = (_load(RECORDS[name]) for name in ("full", "training", "server"))
    peak2, peak1 = full["matmul_peak_gflops"], training["matmul_peak_gflops"]
    env = full["env_steps_per_s"]
    mpc, mpc_share = full["mpc_ms"], full["mpc_fraction_of_peak"]
    check, check_compiled = full["lookahead_check_ms"], full["lookahead_check_compiled_ms"]
    steps, share, speedup = (training[k] for k in ("env_steps_per_s_training", "train_fraction_of_peak", "update_speedup"))
    step_ms, gflops = training["train_step_ms"], training["train_effective_gflops"]
    mflop = step_ms["cpu"] * gflops["cpu"]  # ms x GFLOP/s = MFLOP of one step
    at_peak_ms = mflop / peak1["fp32"]
    table = [
        ("fp32 matmul peak, 2 threads / 1 thread", f"{peak2['fp32']:.0f} / {peak1['fp32']:.0f} GFLOP/s", "1", "full / training"),
        ("bf16 matmul, 2 threads (no native bf16: the bf16 plans are not timed)", f"{peak2['bf16']:.1f} GFLOP/s",
         f"{peak2['bf16'] / peak2['fp32']:.2f}", "full"),
        ("env steps/s through `gymnasium.make`, " + ", ".join(TASKS),
         ", ".join(_thousands(env[f"mbhi/{task}-v0"]) for task in TASKS)
         + f"; the bare PyBullet ant {_thousands(full['pybullet_ant_bare_steps_per_s'])}", "", "full"),
        ("weight-stream floor: the paper-size transition weights read C = 10 times", f"{full['weight_stream_floor_ms']:.1f} ms",
         "", "full"),
        ("look-ahead check (Eq. 11, C = 10), paper sizes, eager / compiled",
         f"{check['paper']:.1f} / {check_compiled['paper']:.1f} ms",
         f"{full['lookahead_vs_floor']:.2f}x / {full['lookahead_compiled_vs_floor']:.2f}x the floor", "full"),
        ("look-ahead check (Eq. 11, C = 10), cpu preset, eager / compiled",
         f"{check['cpu']:.2f} / {check_compiled['cpu']:.2f} ms", "", "full"),
        ("CEM 25 x 128, paper sizes, eager / compiled", f"{mpc['cem_fp32'] / 1e3:.1f} / {mpc['cem_compiled_fp32'] / 1e3:.1f} s",
         f"{mpc_share['cem_fp32']:.2f} / {mpc_share['cem_compiled_fp32']:.2f}", "full"),
        ("Grad+CEM 5 x (5 + 1) x 128, paper sizes, eager", f"{mpc['grad_cem_fp32'] / 1e3:.1f} s",
         f"{mpc_share['grad_cem_fp32']:.2f}", "full"),
        ("Grad+CEM 3 x (2 + 1) x 64, the cpu preset's plan, eager / compiled",
         f"{mpc['grad_cem_cpu_preset_fp32']:.0f} / {mpc['grad_cem_cpu_preset_compiled_fp32']:.0f} ms, "
         f"{full['plan_compile_speedup_cpu_preset']:.2f}x",
         f"{mpc_share['grad_cem_cpu_preset_fp32']:.2f} / {mpc_share['grad_cem_cpu_preset_compiled_fp32']:.2f}", "full"),
    ]
    for algo, name in ALGOS.items():
        table.append((
            f"{name} env steps/s while training, cpu preset, PuckWorld-H, 1 thread, updates compiled / eager",
            f"{steps[algo]:,.0f} / {steps[f'{algo}_eager']:,.0f}, {speedup[algo]:.2f}x",
            f"{share[SHARE_KEYS[algo]]:.2f} / {share[SHARE_KEYS[algo] + '_eager']:.2f}", "training"))
    overhead = training["safety_overhead_vs_steve"]
    table += [
        ("MBHI with its check compiled too, env steps/s", f"{steps['mbhi_compiled']:,.0f}", "", "training"),
        ("MBHI step over STEVE step, cpu preset: check eager / compiled; paper sizes",
         f"{overhead['cpu']:.2f} / {overhead['cpu_compiled']:.2f}; {overhead['paper']:.2f}", "", "training"),
        ("the cpu-preset MBHI step's FLOPs, and that step at the 1-thread peak, all else free",
         f"{mflop:.0f} MFLOP, {at_peak_ms:.2f} ms ({1e3 / at_peak_ms:,.0f} steps/s)", "", "training"),
        ("MBHI step at paper sizes, updates compiled / eager", f"{step_ms['paper']:.0f} / {step_ms['paper_eager']:.0f} ms",
         f"{share['paper']:.2f} / {share['paper_eager']:.2f}", "training"),
        (f"labelling queue p95, 8 overseers, SQLite: one API process / `--workers 2` ({len(server)} runs)",
         f"{_spread(server, 'queue_p95_ms_8_overseers', 1)} / {_spread(server, 'queue_p95_ms_8_overseers_workers2', 1)} ms",
         "", "server"),
        (f"labelling queue p95, 8 overseers, PostgreSQL: one API process / `--workers 2` ({len(server)} runs)",
         f"{_spread(server, 'queue_p95_ms_8_overseers_postgresql', 1)} / "
         f"{_spread(server, 'queue_p95_ms_8_overseers_workers2_postgresql', 1)} ms", "", "server"),
        ("API CPU a queue-and-label pair, SQLite / PostgreSQL",
         f"{_spread(server, 'queue_server_cpu_ms_per_pair', 2)} / {_spread(server, 'queue_server_cpu_ms_per_pair_postgresql', 2)} ms",
         f"{_spread(server, 'queue_pair_cpu_over_floor', 1)} / {_spread(server, 'queue_pair_cpu_over_floor_postgresql', 1)}"
         " bare requests", "server"),
        ("labels/s, one per request, SQLite / PostgreSQL",
         f"{_spread(server, 'labels_per_s_single', 0)} / {_spread(server, 'labels_per_s_single_postgresql', 0)}", "", "server"),
        ("labels/s, batched by 100, SQLite / PostgreSQL",
         f"{_spread(server, 'labels_per_s_batched', 0)} / {_spread(server, 'labels_per_s_batched_postgresql', 0)}", "", "server"),
    ]
    return table + rerank_rows(*_load(RECORDS["queue-rerank"])) + rerank_ab_rows(_load(RECORDS["queue-rerank-ab"]))


def rerank_rows(rerank: dict) -> list[tuple[str, str, str, str]]:
    """The rows of the queue's re-rank by a new Blocker, SQLite and PostgreSQL (``benchmarks.queue_rerank``)."""
    def both(key: str, digits: int, unit: str) -> str:
        return f"{rerank[key]:,.{digits}f} / {rerank[f'{key}_postgresql']:,.{digits}f}{unit}"

    n = f"{rerank['rerank_transitions'] / 1e6:g}M transitions"
    rows = [
        (f"storing {n} through the service (1,000 episodes), SQLite / PostgreSQL", both("rerank_insert_s", 0, " s"), "",
         "queue-rerank"),
        (f"a new Blocker to a re-ranked queue, {n}, 8 overseers working, SQLite / PostgreSQL; a first Blocker",
         f"{both('rerank_s', 0, ' s')}; {both('rerank_first_ranking_s', 0, ' s')}", "", "queue-rerank"),
    ]
    for suffix, backend in (("", "SQLite"), ("_postgresql", "PostgreSQL")):
        figure = {key: rerank[f"rerank_{key}{suffix}"] for key in (
            "queue_p50_ms_idle", "queue_p95_ms_idle", "queue_p50_ms_during", "queue_p95_ms_during",
            "queue_p95_during_over_idle", "label_p95_ms_idle", "label_p95_ms_during", "label_p95_during_over_idle")}
        rows += [
            (f"labelling queue p50 / p95, 8 overseers, {n}, {backend}: idle / during the re-rank",
             f"{figure['queue_p50_ms_idle']:.0f} / {figure['queue_p95_ms_idle']:.0f} ms; "
             f"{figure['queue_p50_ms_during']:.0f} / {figure['queue_p95_ms_during']:.0f} ms",
             f"p95 {figure['queue_p95_during_over_idle']:.2f}x idle", "queue-rerank"),
            (f"label writes (10 a request) p95, the same overseers, {backend}: idle / during the re-rank",
             f"{figure['label_p95_ms_idle']:.0f} / {figure['label_p95_ms_during']:.0f} ms",
             f"{figure['label_p95_during_over_idle']:.2f}x idle", "queue-rerank"),
        ]
    return rows


def rerank_ab_rows(runs: list[dict]) -> list[tuple[str, str, str, str]]:
    """The re-rank before the fix (the queue took a new Blocker up at once, each request scoring 4096
    transitions) and after, at 100,000 transitions: the queue's p95 during the re-rank over idle."""
    by_code = {run["code"]: run for run in runs}
    base, fixed = by_code["base"], by_code["fixed"]
    rows = []
    for suffix, backend in (("", "SQLite"), ("_postgresql", "PostgreSQL")):
        def pair(key: str, digits: int) -> str:
            return f"{base[key + suffix]:,.{digits}f} / {fixed[key + suffix]:,.{digits}f}"

        rows.append((
            f"before the fix / after, 100k transitions, {backend}: queue p95 during the re-rank; "
            "label writes' p95; queue requests answered during it",
            f"{pair('rerank_queue_p95_ms_during', 0)} ms; {pair('rerank_label_p95_ms_during', 0)} ms; "
            f"{pair('rerank_requests_during', 0)}",
            f"{pair('rerank_queue_p95_during_over_idle', 2)}x idle", "queue-rerank-ab"))
    return rows


def render() -> str:
    """The markdown table of :func:`rows`."""
    lines = ["| figure | value | against the peak | record |", "|---|---|---|---|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows()]
    return "\n".join(lines)


def test_the_performance_table_is_made_from_its_records():
    assert BLOCK.single() == render(), "regenerate with `python -m tests.test_docs_bench_records`"


def test_the_records_are_what_the_table_says_they_are():
    """The full record is a whole `mbhi bench --json` run at 2 threads on the AVX2 machine (no bf16), the
    training record one thread, the server records the server section alone."""
    (full,), (training,), server = (_load(RECORDS[name]) for name in ("full", "training", "server"))
    assert full["machine"]["torch_threads"] == 2 and full["machine"]["cpu_count"] == 2 and not full["quick"]
    assert "bf16_skipped" in full and {"env_steps_per_s", "mpc_ms", "train_step_ms", "queue_p95_ms_8_overseers"} <= set(full)
    assert training["machine"]["torch_threads"] == 1 and not training["quick"] and "mpc_ms" not in training
    assert len(server) == 12 and all("train_step_ms" not in run and not run["quick"] for run in server)
    (rerank,) = _load(RECORDS["queue-rerank"])
    assert not rerank["quick"] and "train_step_ms" not in rerank and "rerank_postgresql_skipped" not in rerank
    assert rerank["rerank_transitions"] == rerank["rerank_transitions_postgresql"] == 1_000_000
    ab = _load(RECORDS["queue-rerank-ab"])
    assert [run["code"] for run in ab] == ["base", "fixed"] and {run["rerank_transitions"] for run in ab} == {100_000}


def test_each_record_named_in_the_doc_exists():
    text = DOC.read_text()
    for pattern in RECORDS.values():
        assert f"`{pattern}`" in text and list(ROOT.glob(pattern)), pattern


if __name__ == "__main__":
    BLOCK.rewrite(render())
