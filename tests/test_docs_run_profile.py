"""docs/performance.md's run profiles (where a real run's time goes, ``benchmarks.run_profile``) are made
from the JSON records in results/bench/run-profile/: the block between ``<!-- run profiles -->`` and
``<!-- end run profiles -->`` is made again here from them, and ``python -m tests.test_docs_run_profile``
rewrites it after a record is added. The phase clock itself is tested on functions of known cost."""

import json
import time
from pathlib import Path

import pytest

from benchmarks.run_profile import PHASES, PhaseClock
from tests.support.doc_block import DocBlock

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs/performance.md"
BLOCK = DocBlock(DOC, "run profiles")
RECORDS = ROOT / "results/bench/run-profile"


def records() -> list[dict]:
    paths = sorted(RECORDS.glob("*.json"))
    assert paths, f"no run profile under {RECORDS}"
    return [json.loads(path.read_text()) for path in paths]


def _task(record: dict) -> str:
    return record["config"]["env_id"].removeprefix("mbhi/").removesuffix("-v0")


def _per_call_ms(run: dict, phase: str, calls: int | None = None) -> str:
    """A phase's milliseconds a call (``calls``: a count other than the clock's, e.g. one plan an
    interception where the clock also counts the replan's quick return); blank where it never ran."""
    count = run["phases"][phase]["calls"] if calls is None else calls
    return f"{1e3 * run['phases'][phase]['seconds'] / count:.1f}" if count else ""


def render() -> str:
    """One row per profiled run: its time per timed step, MBHI's or HIRL's step against STEVE's on the same
    task (the safety layer's cost), the time of one check and of one plan, and each phase's share."""
    runs = sorted(records(), key=lambda r: (_task(r), r["config"]["algo"] != "steve", r["config"]["algo"]))
    steve_ms = {_task(r): 1e3 * r["timed_wall_s"] / r["timed_steps"] for r in runs if r["config"]["algo"] == "steve"}
    lines = [
        "| task | algo | timed steps | ms a step | over STEVE | interceptions | ms a check | ms a plan | "
        + " | ".join(PHASES) + " |",
        "|---|---|---|---|---|---|---|---|" + "---|" * len(PHASES),
    ]
    for run in runs:
        ms = 1e3 * run["timed_wall_s"] / run["timed_steps"]
        ratio = f"{ms / steve_ms[_task(run)]:.2f}x" if _task(run) in steve_ms else ""
        shares = " | ".join(f"{run['phases'][phase]['share']:.0%}" for phase in PHASES)
        check, plan = _per_call_ms(run, "check"), _per_call_ms(run, "plan", calls=run["interceptions"])
        lines.append(
            f"| {_task(run)} | {run['config']['algo']} | {run['timed_steps']:,} | {ms:.2f} | {ratio} | "
            f"{run['interceptions']} | {check} | {plan} | {shares} |"
        )
    return "\n".join(lines)


def test_the_run_profiles_table_is_made_from_its_records():
    assert BLOCK.single() == render(), "regenerate with `python -m tests.test_docs_run_profile`"


def test_each_profile_is_one_whole_run_of_the_cpu_preset_on_one_thread():
    for run in records():
        assert run["config"]["preset"] == "cpu" and run["torch_threads"] == 1
        assert sum(row["share"] for row in run["phases"].values()) == pytest.approx(1.0, abs=1e-6)
        assert run["timed_wall_s"] <= run["run_wall_s"]
    by_task: dict[str, set] = {}
    for run in records():
        by_task.setdefault(_task(run), set()).add((run["config"]["seed"], run["config"]["steps"]))
    assert all(len(pairs) == 1 for pairs in by_task.values()), "a task's profiles share their seed and steps"


def test_the_clock_keeps_each_phase_s_own_time_without_its_callees():
    clock = PhaseClock()
    inner = clock.timed("check", lambda: time.sleep(0.05))

    def outer() -> None:
        time.sleep(0.02)
        inner()

    timed_outer = clock.timed("act", outer)
    timed_outer()  # before start: not counted
    clock.start()
    timed_outer()
    clock.stop()
    profile = clock.profile()
    assert profile["check"]["calls"] == 1 and profile["act"]["calls"] == 1
    assert profile["check"]["seconds"] >= 0.05 and profile["act"]["seconds"] >= 0.02
    wall = clock.stopped - clock.started  # the callee counted once, in its own phase: nothing is left over
    assert profile["act"]["seconds"] + profile["check"]["seconds"] == pytest.approx(wall, abs=2e-3)
    assert profile["other"]["seconds"] < 2e-3
    assert sum(row["share"] for row in profile.values()) == pytest.approx(1.0)


if __name__ == "__main__":
    BLOCK.rewrite(render())
