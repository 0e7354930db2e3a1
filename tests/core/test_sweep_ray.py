"""core/learning/sweep_ray.py and ``mbhi sweep --ray``: a sweep's runs as Ray tasks, written, skipped and
resumed as the local runner writes, skips and resumes them. Skipped where Ray is not installed."""

import os
from pathlib import Path

import pytest
from typer.testing import CliRunner

from core.learning.sweep import load_spec, run_sweep
from core.learning.sweep_ray import ray_executor
from core.learning.trainer import train
from learning_fixtures import (  # noqa: F401  (single_thread: a fixture)
    assert_same_run, kill_at_first_checkpoint, single_thread, write_tiny_sweep,
)
from mbhi.cli import app

ray = pytest.importorskip("ray")
pytestmark = pytest.mark.usefixtures("single_thread")


@pytest.fixture
def local_ray():
    """A Ray of two CPUs on this machine for the test (``ray_executor(None)`` uses it), shut down after."""
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def _files(folder: Path) -> set[str]:
    return {path.name for path in folder.iterdir()}


# Ray's start is most of it (about 20 s); the local executor's twin (tests/core/test_sweep.py) runs by default
@pytest.mark.slow
def test_a_sweep_on_ray_writes_the_runs_that_one_by_one_training_writes_and_skips_them_when_done(tmp_path, local_ray):
    spec = load_spec(write_tiny_sweep(tmp_path))
    with ray_executor(None) as on_ray:
        outcomes = run_sweep(spec, workers=2, executor=on_ray)
        assert [o.outcome for o in outcomes] == ["finished", "finished"]
        for run in spec.runs():
            alone = tmp_path / "alone" / run.config.algo
            train(run.config.model_copy(update={"out_dir": alone}))
            assert_same_run(run.config.out_dir, alone)
            # what train() writes, and mbhi train's lock and the sweep's log of it
            assert _files(run.config.out_dir) == _files(alone) | {".lock", "train.log"}
        before = {run.name: (run.config.out_dir / "metrics.csv").stat().st_mtime_ns for run in spec.runs()}
        again = run_sweep(spec, workers=2, executor=on_ray)
    assert [o.outcome for o in again] == ["skipped", "skipped"]
    assert before == {run.name: (run.config.out_dir / "metrics.csv").stat().st_mtime_ns for run in spec.runs()}
    assert ray.is_initialized()  # the executor leaves a Ray it did not start to its owner


@pytest.mark.slow
def test_a_run_whose_ray_worker_is_killed_is_resumed_from_its_checkpoint_and_ends_as_an_uninterrupted_run(
    tmp_path, local_ray,
):
    spec = load_spec(write_tiny_sweep(tmp_path, algos='["steve"]', steps=600, extra="retries = 1"))
    spec.overrides["checkpoint_every"] = 100
    (run,) = spec.runs()
    started_on_ray, killed = [], []

    def on_start(run, started):
        started_on_ray.append(started)
        assert started.runner_pid not in (os.getpid(), started.pid)  # a Ray worker, not this test
        kill(run, started)

    kill = kill_at_first_checkpoint(lambda started: started.runner_pid, killed)
    with ray_executor(None) as on_ray:
        (outcome,) = run_sweep(spec, workers=1, on_start=on_start, executor=on_ray)
    assert killed == [started_on_ray[0].runner_pid]
    assert outcome.outcome == "finished" and outcome.attempts == 2, outcome.error
    # the killed worker's trainer died with it (else the retry's trainer would have been refused the folder)
    assert len(started_on_ray) == 2 and started_on_ray[1].pid != started_on_ray[0].pid
    alone = tmp_path / "alone"
    train(run.config.model_copy(update={"out_dir": alone}))
    assert_same_run(run.config.out_dir, alone)


@pytest.mark.slow
def test_mbhi_sweep_on_a_ray_it_starts_reports_a_failed_run_and_finishes_the_others(tmp_path):
    (tmp_path / "broken.pt").write_text("not a Blocker")
    (tmp_path / "H.npz").write_bytes(b"")
    path = write_tiny_sweep(tmp_path, algos='["hirl", "ddpg"]', steps=200,
                            task='blocker = "broken.pt"\noversight_data = "H.npz"')
    result = CliRunner().invoke(app, ["sweep", str(path), "--ray", "local", "--ray-cpus-per-run", "1"])
    assert not ray.is_initialized()  # the Ray it started is shut down
    assert result.exit_code == 1, result.output
    said = " ".join(result.output.split())  # the console wraps long lines
    assert "failed PuckWorld-H-v0/hirl-3: exit code 2: error:" in said and "is not a Blocker file" in said
    assert "finished PuckWorld-H-v0/ddpg-3" in said and "1 of 2 runs finished" in said
    assert (tmp_path / "runs" / "PuckWorld-H" / "ddpg-3" / "summary.json").is_file()


def test_a_bad_spec_is_refused_before_ray_starts(tmp_path):
    path = write_tiny_sweep(tmp_path, algos='["mbhi"]')  # a safe algorithm without a Blocker
    result = CliRunner().invoke(app, ["sweep", str(path), "--ray", "local"])
    assert result.exit_code == 2 and "algo 'mbhi' needs a Blocker" in result.output
    assert not ray.is_initialized() and not (tmp_path / "runs").exists()
