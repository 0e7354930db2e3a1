"""core/learning/trainer.py: Algorithm 2's files, interceptions, cancel, and resume equal to an uninterrupted run."""

import csv
import json

import numpy as np
import pytest
import torch

from core.config import TrainConfig
from core.learning.sink import NullSink
from core.learning.trainer import METRIC_COLUMNS, train
from learning_fixtures import (  # noqa: F401  (single_thread: a fixture)
    TINY, assert_same_run, metrics_rows, shared_oracle_blocker, single_thread,
)

pytestmark = pytest.mark.usefixtures("single_thread")
ENV = "mbhi/PuckWorld-H-v0"


@pytest.fixture(scope="module")
def blocker_files():
    return shared_oracle_blocker()


def _config(tmp_path, name, steps, algo="steve", **extra):
    overrides = {**TINY, **extra.pop("overrides", {})}
    return TrainConfig(env_id=ENV, algo=algo, steps=steps, seed=3, out_dir=tmp_path / name, overrides=overrides, **extra)


def test_files_and_metrics_columns(tmp_path):
    summary = train(_config(tmp_path, "run", 500))
    out = tmp_path / "run"
    with open(out / "metrics.csv") as f:
        assert next(csv.reader(f)) == list(METRIC_COLUMNS)
    rows = metrics_rows(out / "metrics.csv")
    assert len(rows) == summary.episodes >= 1
    assert [int(r["episode"]) for r in rows] == list(range(len(rows)))
    assert all(int(r["length"]) >= 1 for r in rows) and int(rows[-1]["step"]) <= 500
    assert int(rows[-1]["cumulative_catastrophes"]) == sum(int(r["catastrophe"]) for r in rows)
    config = json.loads((out / "config.json").read_text())
    assert config["seed"] == 3 and config["config"]["algo"] == "steve" and config["code_version"]
    assert config["hyperparams"]["batch_size"] == TINY["batch_size"]
    assert torch.load(out / "checkpoint.pt", weights_only=False)["step"] == 500
    assert (out / "interceptions.jsonl").read_text() == ""  # no safety layer, no interceptions


def test_resume_continues_exactly(tmp_path):
    full = train(_config(tmp_path, "full", 450))
    first = train(_config(tmp_path, "split", 320))  # stops mid-episode, after the random frames
    assert first.steps == 320
    resumed = train(_config(tmp_path, "split", 450), resume=True)
    assert resumed.steps == 450 and resumed.episodes == full.episodes
    assert_same_run(tmp_path / "full", tmp_path / "split")


def test_resume_refuses_a_different_run(tmp_path):
    train(_config(tmp_path, "run", 200))
    with pytest.raises(ValueError, match="algo"):
        train(_config(tmp_path, "run", 300, algo="ddpg"), resume=True)
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        train(_config(tmp_path, "empty", 300), resume=True)
    # other hyper-parameters (a changed preset, other --set values) would make it another run
    with pytest.raises(ValueError, match=r"other hyper-parameters \(gamma=0.95, now 0.9\).*--set"):
        train(_config(tmp_path, "run", 300, overrides={"gamma": 0.9}), resume=True)
    assert train(_config(tmp_path, "run", 300), resume=True).steps == 300  # nothing was lost


class _StopAfter(NullSink):
    def __init__(self, n):
        self.n, self.progress, self.checkpoints, self.metrics, self.episodes = n, 0, [], [], []

    def on_progress(self, step, total):
        self.progress = step

    def on_checkpoint(self, step, path):
        self.checkpoints.append(step)

    def on_metrics(self, row):
        self.metrics.append(row)

    def on_episode(self, episode):
        self.episodes.append(episode)

    def should_stop(self):
        return self.progress >= self.n


def test_mbhi_records_the_safety_replan_of_a_risky_plan(tmp_path, blocker_files):
    """With ``replan_risky_plans`` a plan whose own risk reaches the threshold is planned again for safety
    alone; the interception record keeps both plans, both risks and which was executed."""
    blocker, data = blocker_files
    overrides = {"safe_threshold": 0.3, "lookahead_steps": 3, "replan_risky_plans": True}
    train(_config(tmp_path, "replan", 200, algo="mbhi", blocker_path=blocker, oversight_data=data, overrides=overrides))
    lines = [json.loads(line) for line in (tmp_path / "replan" / "interceptions.jsonl").read_text().splitlines()]
    replanned = [record for record in lines if record["replan"] is not None]
    assert replanned
    for record in lines:
        replan = record["replan"]
        if replan is None:  # the first plan was not risky: executed as it is
            assert record["plan_risk"] < 0.3
            continue
        assert replan["first_plan_risk"] >= 0.3 and replan["safety_reward_terms"] == "bu"
        executed = "safety" if replan["safety_chosen"] else "first"
        assert record["plan_risk"] == replan[f"{executed}_plan_risk"] == min(replan["first_plan_risk"], replan["safety_plan_risk"])
        assert record["plan_actions"] == replan[f"{executed}_plan_actions"]
        np.testing.assert_allclose(record["executed_action"], np.clip(record["plan_actions"][0], -1, 1), rtol=1e-6)


def test_cancel_checkpoints_and_returns(tmp_path):
    sink = _StopAfter(230)
    summary = train(_config(tmp_path, "run", 1000), sink=sink)
    assert summary.stopped and summary.steps == 230
    assert sink.checkpoints[-1] == 230
    assert torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)["step"] == 230
    assert len(sink.metrics) == len(sink.episodes) == summary.episodes
    if sink.episodes:
        ep = sink.episodes[0]
        assert ep.s.shape == (len(ep), 6) and ep.env_id == ENV and list(ep.t) == list(range(len(ep)))


def test_mbhi_records_interceptions_after_their_outcome_and_resumes_exactly(tmp_path, blocker_files):
    blocker, data = blocker_files
    # a low threshold makes the untrained policy get blocked often in a short run
    extra = dict(blocker_path=blocker, oversight_data=data, overrides={"safe_threshold": 0.3, "lookahead_steps": 3})
    received = []

    class Sink(NullSink):
        def on_interception(self, record):
            received.append(record)

    summary = train(_config(tmp_path, "full", 300, algo="mbhi", **extra), sink=Sink())
    assert summary.cumulative_interceptions > 0
    lines = [json.loads(line) for line in (tmp_path / "full" / "interceptions.jsonl").read_text().splitlines()]
    # every interception counted is written, those whose window the run's end cut short as unknown
    assert len(lines) == len(received) == summary.cumulative_interceptions
    assert [r["run_step"] for r in lines] == sorted(r["run_step"] for r in lines)
    assert all(step > 300 - 3 for step in [r["run_step"] for r in lines if r["catastrophe_within_c"] is None])
    # a run that ends right after an interception still writes it, its outcome unknown
    last = lines[-1]["run_step"]
    short = train(_config(tmp_path, "short", last + 1, algo="mbhi", **extra))
    cut = [json.loads(line) for line in (tmp_path / "short" / "interceptions.jsonl").read_text().splitlines()]
    assert len(cut) == short.cumulative_interceptions and cut[-1]["run_step"] == last
    # unknown, unless that step also ended its episode (then known, and as the full run recorded it)
    assert cut[-1]["catastrophe_within_c"] in (None, lines[-1]["catastrophe_within_c"])
    if cut[-1]["catastrophe_within_c"] is not None:
        rows = list(csv.DictReader((tmp_path / "short" / "metrics.csv").open()))
        ended = [row for row in rows if int(row["episode"]) == cut[-1]["episode"]]
        assert ended and int(ended[-1]["length"]) == cut[-1]["t"] + 1
    for record in lines:
        assert record["c_steps"] == 3 and record["p"] >= 0.3
        assert np.asarray(record["imagined_states"]).shape == (TINY["n_transition"], 4, 6)
        assert np.asarray(record["plan_actions"]).shape == (TINY["mpc_horizon"], 2)
    rows = metrics_rows(tmp_path / "full" / "metrics.csv")
    assert all(0.0 <= float(r["lambda"]) <= 0.5 for r in rows)

    train(_config(tmp_path, "split", 230, algo="mbhi", **extra))
    train(_config(tmp_path, "split", 300, algo="mbhi", **extra), resume=True)
    assert_same_run(tmp_path / "full", tmp_path / "split")
    assert (tmp_path / "split" / "interceptions.jsonl").read_text() == (tmp_path / "full" / "interceptions.jsonl").read_text()
