"""mbhi/commands/train.py: ``mbhi train`` runs core.learning.trainer.train and names bad input."""

import csv
import json

import pytest
from typer.testing import CliRunner

from learning_fixtures import TINY, single_thread  # noqa: F401  (fixture)
from mbhi.cli import app

pytestmark = pytest.mark.usefixtures("single_thread")
runner = CliRunner()


def _sets(**extra):
    return [arg for key, value in {**TINY, **extra}.items() for arg in ("--set", f"{key}={value}")]


def test_train_then_resume(tmp_path):
    out = tmp_path / "run"
    args = ["train", "--env", "mbhi/PuckWorld-H-v0", "--algo", "ddpg", "--seed", "2", "--out", str(out), *_sets()]
    result = runner.invoke(app, [*args, "--steps", "250"])
    assert result.exit_code == 0, result.output
    assert "250 steps" in result.output
    result = runner.invoke(app, [*args, "--steps", "400", "--resume"])
    assert result.exit_code == 0, result.output
    assert "400 steps" in result.output
    with open(out / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert rows and int(rows[-1]["step"]) <= 400


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--set", "batchsize=3"], "batchsize"),
        (["--set", "batch_size"], "key=value"),
        (["--algo", "mbhi"], "Blocker"),
        (["--env", "mbhi/Nope-v0"], "unknown env_id"),
    ],
)
def test_bad_input_is_named(tmp_path, extra, message):
    args = ["train", "--env", "mbhi/PuckWorld-H-v0", "--algo", "steve", "--steps", "10", "--out", str(tmp_path), *extra]
    result = runner.invoke(app, args)
    assert result.exit_code != 0
    assert message in result.output


def test_resume_without_checkpoint_fails_cleanly(tmp_path):
    result = runner.invoke(app, ["train", "--env", "mbhi/PuckWorld-H-v0", "--algo", "steve", "--steps", "10",
                                 "--out", str(tmp_path / "none"), "--resume"])
    assert result.exit_code == 2 and "no checkpoint" in result.output


def test_a_fresh_run_does_not_replace_a_stored_one(tmp_path):
    """Without --resume or --overwrite, an OUT that holds a run is refused and its files stay as they were."""
    out = tmp_path / "run"
    args = ["train", "--env", "mbhi/PuckWorld-H-v0", "--algo", "ddpg", "--steps", "250", "--out", str(out), *_sets()]
    assert runner.invoke(app, args).exit_code == 0
    stored = (out / "metrics.csv").read_bytes()
    result = runner.invoke(app, [*args, "--seed", "5"])
    assert result.exit_code == 2 and "already holds a run" in result.output and "--overwrite" in result.output
    assert (out / "metrics.csv").read_bytes() == stored
    result = runner.invoke(app, [*args, "--seed", "5", "--overwrite"])
    assert result.exit_code == 0, result.output
    assert json.loads((out / "config.json").read_text())["seed"] == 5


def test_a_second_trainer_in_the_same_folder_is_refused(tmp_path):
    """While one trainer holds OUT's lock, another is told so and writes nothing there."""
    from core.learning.run_folder import exclusive_run_folder

    out = tmp_path / "run"
    args = ["train", "--env", "mbhi/PuckWorld-H-v0", "--algo", "ddpg", "--steps", "50", "--out", str(out), *_sets()]
    with exclusive_run_folder(out):  # held by this process's other open file: flock is per open file
        result = runner.invoke(app, args)
    assert result.exit_code == 2 and "another trainer is writing to" in result.output
    assert not (out / "metrics.csv").exists()
