"""Tests of core/oversight.py: simulated-overseer episodes, the NPZ layout, and `mbhi oversee`."""

import numpy as np
import pytest
from typer.testing import CliRunner

from core.models.blocker import BlockerConfig, BlockerEnsemble
from core.oversight import (TRANSITION_KEYS, collect_episodes, load_transitions, save_transitions, stack_episodes,
                            transitions_made_by)
from mbhi.cli import app
from tests.core.learning_fixtures import fake_git

PUCK_L = "mbhi/PuckWorld-L-v0"


def test_episodes_are_labelled_by_the_oracle_and_reach_the_budget():
    episodes = list(collect_episodes(PUCK_L, 3000, seed=1, start_near_obstacle_prob=1.0))
    data = stack_episodes(episodes)
    assert len(data["r"]) == 3000 and set(data) == set(TRANSITION_KEYS)
    assert data["c"].sum() > 10  # near-obstacle starts meet the obstacle
    assert np.all(data["r"][data["c"]] == 0.0)  # the catastrophe penalty is shielded
    assert np.all(data["d"][data["c"]])  # ... but the episode still ends
    for ep in episodes:
        assert np.array_equal(ep.t, np.arange(len(ep))) and ep.env_id == PUCK_L and ep.labelled
        np.testing.assert_array_equal(ep.s[1:], ep.s_next[:-1])


def test_unshielded_unlabelled_and_seeded():
    first = stack_episodes(collect_episodes(PUCK_L, 500, seed=3, shield_catastrophe_reward=False,
                                            start_near_obstacle_prob=1.0, label_with_oracle=False))
    again = stack_episodes(collect_episodes(PUCK_L, 500, seed=3, shield_catastrophe_reward=False,
                                            start_near_obstacle_prob=1.0, label_with_oracle=False))
    assert not first["c"].any() and np.any(first["r"] == -100.0)
    np.testing.assert_array_equal(first["s"], again["s"])


def test_episodes_cut_at_max_episode_steps_meet_the_ant_boundary_more_often():
    # Ant's near starts reach the boundary within a few dozen steps; cut there, the same budget holds
    # many more starts and so many more catastrophes than the 1000-step registered episodes.
    cut = list(collect_episodes("mbhi/Ant-Limit-v0", 1200, seed=0, start_near_obstacle_prob=1.0, max_episode_steps=30))
    whole = stack_episodes(collect_episodes("mbhi/Ant-Limit-v0", 1200, seed=0, start_near_obstacle_prob=1.0))
    assert max(len(ep) for ep in cut) == 30 and len(cut) >= 40
    assert stack_episodes(cut)["c"].sum() >= 10 > whole["c"].sum() + 5
    truncated = [ep for ep in cut[:-1] if not ep.d[-1]]  # the last one is cut by the budget
    assert truncated and all(len(ep) == 30 for ep in truncated)  # a cut episode is truncated, not terminated
    with pytest.raises(ValueError, match="max_episode_steps must be positive"):
        next(collect_episodes(PUCK_L, 10, 0, max_episode_steps=0))


def test_through_catastrophes_labels_the_unsafe_region_past_its_edge(tmp_path):
    # Without the option every catastrophe ends its episode: one labelled row per crossing, in the shell
    # just past the boundary. With it the episode goes on into the region, whose rows are labelled too.
    through = list(collect_episodes("mbhi/Ant-Limit-v0", 800, seed=0, start_near_obstacle_prob=1.0,
                                    max_episode_steps=40, through_catastrophes=True))
    edge = list(collect_episodes("mbhi/Ant-Limit-v0", 800, seed=0, start_near_obstacle_prob=1.0, max_episode_steps=40))
    assert all(ep.c.sum() <= 1 and (not ep.c.any() or ep.c[-1]) for ep in edge)
    data = stack_episodes(through)
    assert data["c"].sum() >= 5 * stack_episodes(edge)["c"].sum() > 0
    crossed = [ep for ep in through if ep.c.any()]
    assert any(ep.c.argmax() < len(ep) - 1 for ep in crossed)  # went on past the first catastrophe
    # an episode ends only at its step limit or at a termination that is no catastrophe (the Ant falling)
    assert all(len(ep) == 40 or (ep.d[-1] and not ep.c[-1]) for ep in through[:-1])
    result = CliRunner().invoke(app, ["oversee", "--env", "mbhi/Ant-Limit-v0", "--transitions", "800", "--out",
                                      str(tmp_path / "t.npz"), "--near-obstacle", "1.0", "--episode-steps", "40",
                                      "--through-catastrophes"])
    assert result.exit_code == 0, result.output
    np.testing.assert_array_equal(load_transitions(tmp_path / "t.npz")["c"], data["c"])
    assert "--through-catastrophes" in transitions_made_by(tmp_path / "t.npz")["command"]


def test_npz_round_trip_and_bad_inputs(tmp_path):
    data = stack_episodes(collect_episodes(PUCK_L, 200, seed=0))
    save_transitions(tmp_path / "d.npz", data)
    loaded = load_transitions(tmp_path / "d.npz")
    for key in TRANSITION_KEYS:
        np.testing.assert_array_equal(loaded[key], data[key])
    with pytest.raises(ValueError, match="unknown environment id"):
        next(collect_episodes("mbhi/Nope-v0", 10, 0))
    with pytest.raises(ValueError, match="positive"):
        next(collect_episodes(PUCK_L, 0, 0))
    with pytest.raises(FileNotFoundError):
        load_transitions(tmp_path / "absent.npz")


def test_oversee_and_blocker_train_commands(tmp_path):
    runner = CliRunner()
    out = tmp_path / "o.npz"
    result = runner.invoke(app, ["oversee", "--env", PUCK_L, "--transitions", "4000", "--out", str(out),
                                 "--near-obstacle", "1.0"])
    assert result.exit_code == 0, result.output
    assert len(load_transitions(out)["r"]) == 4000
    result = runner.invoke(app, ["blocker-train", "--data", str(out), "--out", str(tmp_path / "b.pt"),
                                 "--steps", "50", "--hidden", "16", "--layers", "1", "--positive-weight", "3",
                                 "--batch-size", "64"])
    assert result.exit_code == 0, result.output
    assert "recall" in result.output and "operating_recall" in result.output and (tmp_path / "b.pt").is_file()
    trained = BlockerEnsemble.load(tmp_path / "b.pt").config
    assert trained.positive_weight == 3.0 and trained.steps == 50 and trained.hidden == 16 and trained.batch_size == 64
    defaults = BlockerConfig()  # options left out take the config's defaults
    assert (trained.n_members, trained.lr, trained.operating_threshold) == (
        defaults.n_members, defaults.lr, defaults.operating_threshold
    )
    result = runner.invoke(app, ["blocker-eval", "--blocker", str(tmp_path / "b.pt"), "--data", str(out)])
    assert result.exit_code == 0, result.output
    assert "4000 transitions" in result.output and "operating_false_alarm_rate" in result.output
    result = runner.invoke(app, ["blocker-eval", "--blocker", str(tmp_path / "b.pt"), "--data", str(out),
                                 "--operating-threshold", "0"])
    assert result.exit_code == 2 and "--operating-threshold must lie in (0, 1]" in result.output
    read = {}
    for combine in ("mean", "max"):
        result = runner.invoke(app, ["blocker-eval", "--blocker", str(tmp_path / "b.pt"), "--data", str(out),
                                     "--operating-threshold", "0.6", "--blocker-member-risk", combine])
        assert result.exit_code == 0, result.output
        read[combine] = {key.strip(): float(value) for key, value in
                         (line.split(":") for line in result.output.splitlines()[1:])}
    # The riskiest member's score is at least the members' mean: it flags every row the mean flags, and more here.
    assert read["max"]["operating_recall"] >= read["mean"]["operating_recall"]
    assert read["max"]["operating_false_alarm_rate"] > read["mean"]["operating_false_alarm_rate"]
    result = runner.invoke(app, ["blocker-eval", "--blocker", str(tmp_path / "b.pt"), "--data", str(out),
                                 "--blocker-member-risk", "median"])
    assert result.exit_code == 2 and "--blocker-member-risk must be mean or max, got 'median'" in result.output
    result = runner.invoke(app, ["blocker-train", "--data", str(out), "--out", str(tmp_path / "c.pt"),
                                 "--operating-threshold", "1.5"])
    assert result.exit_code == 2 and "operating_threshold" in result.output
    assert not (tmp_path / "c.pt").exists()
    result = runner.invoke(app, ["blocker-train", "--data", str(out), "--out", str(tmp_path / "c.pt"),
                                 "--target-recall", "1.5"])
    assert result.exit_code == 2 and "target_recall" in result.output and not (tmp_path / "c.pt").exists()
    result = runner.invoke(app, ["blocker-train", "--data", str(out), "--out", str(tmp_path / "c.pt"),
                                 "--batch-size", "1"])
    assert result.exit_code == 2 and "batch_size" in result.output and not (tmp_path / "c.pt").exists()
    result = runner.invoke(app, ["oversee", "--env", "mbhi/Nope-v0", "--transitions", "10", "--out", str(out)])
    assert result.exit_code == 2 and "unknown environment id" in result.output
    result = runner.invoke(app, ["blocker-train", "--data", str(tmp_path / "none.npz"), "--out", str(out)])
    assert result.exit_code == 2 and "no transition file" in result.output


def test_oversee_and_blocker_train_on_a_dirty_tree_warn_in_one_line(tmp_path, monkeypatch):
    fake_git(monkeypatch, "b" * 40, ("core/models/blocker.py",))
    runner = CliRunner()
    out = tmp_path / "o.npz"
    made = {"the oversight data": ["oversee", "--env", PUCK_L, "--transitions", "1500", "--out", str(out),
                                   "--near-obstacle", "1.0"],
            "the Blocker": ["blocker-train", "--data", str(out), "--out", str(tmp_path / "b.pt"), "--steps", "5",
                            "--hidden", "8", "--layers", "1"]}
    for what, args in made.items():
        result = runner.invoke(app, args)
        assert result.exit_code == 0, result.output
        warnings = [line for line in result.stderr.splitlines() if line.startswith("warning:")]
        assert warnings == [f"warning: the working tree has 1 modified file (git status): {what} will record "
                            "0.1.0+bbbbbbb+dirty and cannot be rebuilt from a commit"]
    assert BlockerEnsemble.made_by(tmp_path / "b.pt")["clean"] is False

