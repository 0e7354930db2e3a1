"""A run that takes up a new Blocker while it trains (core/learning/trainer.py, core/safety/blocker_version.py):
its checks change at the step of the swap, every record names the Blocker that made it, and a resume
keeps the Blocker the run had taken up."""

import csv
import json

import pytest
import torch

from core.config import TrainConfig
from core.learning.sink import NullSink
from core.evaluation.run_compare import blocker_changes, group_curves, read_run
from core.learning.trainer import METRIC_COLUMNS, train
from core.models.blocker import BlockerConfig, BlockerEnsemble
from core.safety.blocker_version import BlockerFile, blocker_version_of
from mbhi.commands.compare import _plot_curves
from learning_fixtures import TINY, metrics_rows, shared_oracle_blocker, single_thread  # noqa: F401

pytestmark = pytest.mark.usefixtures("single_thread")
ENV = "mbhi/PuckWorld-H-v0"
SWAP_AT = 320  # after TINY's 150 random frames and the first episode (at most 300 steps)


def _always_blocking_blocker(path, obs_dim=6, act_dim=2):
    """A Blocker whose every member says 'catastrophe' with probability ~1 on any transition."""
    blocker = BlockerEnsemble(obs_dim, act_dim, BlockerConfig(n_members=2, hidden=8, n_layers=1))
    with torch.no_grad():
        blocker.net.net[2].bias.fill_(30.0)
        blocker.net.net[2].weight.zero_()
    blocker.save(path)
    return path


class _SwapAt(NullSink):
    """Asks for ``blocker`` from env step ``at`` on (the trainer asks before each step)."""

    def __init__(self, at, blocker):
        self.at, self.blocker, self.step, self.switches = at, blocker, 0, []

    def on_progress(self, step, total):
        self.step = step

    def requested_blocker(self, current):
        return self.blocker if self.step >= self.at else None

    def on_blocker(self, step, version):
        self.switches.append((step, version))


@pytest.fixture(scope="module")
def blockers(tmp_path_factory):
    first, data = shared_oracle_blocker()
    second = _always_blocking_blocker(tmp_path_factory.mktemp("swap") / "always.pt")
    return first, data, BlockerFile(version=blocker_version_of(second, id=42, version=2), path=second)


def _config(tmp_path, steps, first, data, algo="mbhi"):
    return TrainConfig(
        env_id=ENV, algo=algo, steps=steps, seed=3, out_dir=tmp_path / "run", overrides=TINY,
        blocker_path=first, oversight_data=data, blocker_id=7, blocker_version=1,
    )


def _lines(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


def _swapped_run(tmp_path, blockers, algo, steps):
    """A run of ``steps`` that takes up the always-blocking Blocker at :data:`SWAP_AT`; checks that its
    checks, interceptions and catastrophes name the Blocker in force and that the check changed there.
    Returns the run folder and the launch Blocker's version."""
    first, data, second = blockers
    sink = _SwapAt(SWAP_AT, second)
    train(_config(tmp_path, steps, first, data, algo), sink=sink)
    out = tmp_path / "run"
    launch = blocker_version_of(first, id=7, version=1)
    assert sink.switches == [(0, launch), (SWAP_AT, second.version)]
    assert [(line["run_step"], line["version"]) for line in _lines(out / "blockers.jsonl")] == [(0, 1), (SWAP_AT, 2)]

    interceptions = _lines(out / "interceptions.jsonl")
    before = [r for r in interceptions if r["run_step"] < SWAP_AT]
    after = [r for r in interceptions if r["run_step"] >= SWAP_AT]
    assert all(r["blocker"] == launch.model_dump() for r in before)
    assert all(r["blocker"] == second.version.model_dump() for r in after)
    # the always-blocking Blocker fires at every step from the swap on (the oracle Blocker did not)
    assert [r["run_step"] for r in after] == list(range(SWAP_AT, steps))
    assert len(before) < (SWAP_AT - 150) / 2

    for record in _lines(out / "catastrophes.jsonl"):
        expected = second.version if record["run_step"] >= SWAP_AT else launch
        assert record["blocker"] == expected.model_dump()
        assert all(step["blocker"] == (second.version if step["run_step"] >= SWAP_AT else launch).model_dump()
                   for step in record["window"])
    return out


def test_hirl_checks_with_the_new_blocker_from_the_swap_on(tmp_path, blockers):
    _swapped_run(tmp_path, blockers, "hirl", SWAP_AT + 80)


@pytest.mark.slow
def test_mbhi_checks_with_the_new_blocker_from_the_swap_on_and_its_curves_mark_it(tmp_path, blockers):
    # an episode lasts at most 300 steps: the one under way at the swap ends by SWAP_AT + 300
    out = _swapped_run(tmp_path, blockers, "mbhi", SWAP_AT + 300)
    with open(out / "metrics.csv") as f:
        assert next(csv.reader(f))[-1] == "blocker_version" == METRIC_COLUMNS[-1]
    versions = [(int(r["step"]), r["blocker_version"]) for r in metrics_rows(out / "metrics.csv")]
    assert all(v == ("1" if step < SWAP_AT else "2") for step, v in versions)

    # mbhi compare's curves mark the change, at the end of the first episode checked by the new Blocker
    records = read_run(out)
    first_new = next(step for step, v in versions if v == "2")
    assert blocker_changes(records.metrics) == [(first_new, "v2")]
    (group,) = group_curves([records])
    assert group.blocker_changes == ((first_new, "v2"),)
    _plot_curves([records], tmp_path / "curves.png", 20, "both")
    assert (tmp_path / "curves.png").stat().st_size > 0


def test_a_resume_keeps_the_blocker_the_run_took_up(tmp_path, blockers):
    first, data, second = blockers
    train(_config(tmp_path, 360, first, data), sink=_SwapAt(SWAP_AT, second))
    train(_config(tmp_path, 400, first, data), resume=True)  # no sink asks for a Blocker now
    out = tmp_path / "run"
    assert [line["version"] for line in _lines(out / "blockers.jsonl")] == [1, 2]
    after = [r for r in _lines(out / "interceptions.jsonl") if r["run_step"] >= 360]
    assert [r["run_step"] for r in after] == list(range(360, 400))  # still the always-blocking Blocker
    assert all(r["blocker"]["version"] == 2 for r in after)


def test_a_blocker_of_other_widths_is_refused(tmp_path, blockers):
    first, data, _ = blockers
    wrong = _always_blocking_blocker(tmp_path / "wide.pt", obs_dim=7)
    sink = _SwapAt(SWAP_AT, BlockerFile(version=blocker_version_of(wrong), path=wrong))
    with pytest.raises(ValueError, match="obs 7 / act 2, this agent has obs 6 / act 2"):
        train(_config(tmp_path, SWAP_AT + 1, first, data), sink=sink)
