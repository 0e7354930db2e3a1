"""The README's screenshots show a real run: the screenshot maker's modules never reach the scripted
scenarios, and its choice of interception and catastrophe is made from a real MBHI run's records."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from labeling_ui.catastrophe_replay import CAUSE_NAMES
from labeling_ui.scene import env_model
from labeling_ui.sources import ReviewSource
from server.run_schemas import BlockerTrainRequest, RunLaunch
from server.services import catastrophes, interceptions
from server.services.demo import DemoPlan
from tests.server.jobs_support import TINY_BLOCKER, TINY_RUN
from tests.support.demo_run import finished_demo
from tests.support.run_picks import checked_steps, earliest_check, pick_catastrophe, pick_interception, rollout_travel
from tests.test_package_boundaries import imported_modules

ROOT = Path(__file__).resolve().parent.parent
SCREENSHOTS = "tests.support.screenshots"
SCRIPTED = "tests.support.scenario"


def support_imports(module: str, root: Path = ROOT, seen: set[str] | None = None) -> set[str]:
    """Every ``tests.support`` module that ``module`` imports, directly or through another of them."""
    seen = set() if seen is None else seen
    tree = ast.parse((root / Path(*module.split("."))).with_suffix(".py").read_text())
    for _, name, _ in imported_modules(tree):
        if name.startswith("tests.support.") and name not in seen:
            seen.add(name)
            support_imports(name, root, seen)
    return seen


def test_the_screenshot_maker_never_reaches_the_scripted_scenarios():
    reached = support_imports(SCREENSHOTS)
    assert {"tests.support.demo_run", "tests.support.run_picks", "tests.support.browser"} <= reached
    assert SCRIPTED not in reached


def test_the_import_reader_would_see_the_scripted_scenarios(tmp_path):
    """The check above can fail: a module that imports the scenarios through another is caught."""
    package = tmp_path / "tests" / "support"
    package.mkdir(parents=True)
    (package / "shots.py").write_text("from tests.support.middle import x\n")
    (package / "middle.py").write_text("from tests.support.scenario import scripted_catastrophe as x\n")
    (package / "scenario.py").write_text("")
    assert SCRIPTED in support_imports("tests.support.shots", tmp_path)


# A demo small enough for a test: episodes that start near the obstacle and a barely trained Blocker,
# whose look-ahead risks on them lie about 0.6 to 0.7; at a threshold among them the short MBHI run both
# intercepts and lets catastrophes through after its random frames (seed 0: 8 and 6, of three causes).
TINY_DEMO = DemoPlan(
    label_transitions=200,
    oracle_transitions=900,
    start_near_obstacle_prob=1.0,
    blocker=BlockerTrainRequest(**TINY_BLOCKER),
    run=RunLaunch(
        algo="mbhi", preset="cpu", steps=300, seed=0,
        overrides={**TINY_RUN, "random_frames": 60, "safe_threshold": 0.66, "release_threshold": None,
                   "start_near_obstacle_prob": 1.0},
    ),
)


@pytest.mark.slow
def test_the_picks_are_the_real_runs_records(tmp_path):
    demo = finished_demo(tmp_path / "data", TINY_DEMO)
    run = demo.run
    assert (run.algo, run.status) == ("mbhi", "succeeded")
    source = ReviewSource(demo.database)
    model = env_model(run.env_id)

    shown = pick_interception(source, run.id, run.env_id)
    with demo.database.session() as session:
        record = interceptions.get_interception(session, shown.interception_id)
        all_ids = [i.id for i in interceptions.list_interceptions(session, run.id)]
    assert record.run_id == run.id and len(all_ids) > 1
    assert shown.imagined_states.tolist() == record.imagined_states and shown.plan_states.shape[1] > 1
    assert len(shown.real_states) > 1  # the run stored its episode: the replay draws the real trajectory
    travels = [rollout_travel(model, source.replay_data(i).imagined_states) for i in all_ids]
    assert rollout_travel(model, shown.imagined_states) == max(travels) > 0.0

    crash = pick_catastrophe(source, run.id, run.env_id)
    with demo.database.session() as session:
        stored = catastrophes.get_catastrophe(session, crash.catastrophe_id)
    assert stored.run_id == run.id and crash.cause == stored.cause in CAUSE_NAMES
    assert crash.from_episode and earliest_check(crash) is not None
    others = [source.catastrophe_data(c.id) for c in source.catastrophes(run.id)]
    assert len(others) > 1 and len(checked_steps(crash)) == max(len(checked_steps(o)) for o in others)

