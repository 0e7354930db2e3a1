"""core/learning/sweep.py and ``mbhi sweep``: a validated grid, run by worker processes, resumable."""

import sys

import pytest
from typer.testing import CliRunner

from core.config import TrainConfig
from core.learning.sweep import load_spec, run_sweep
from core.learning.trainer import train
from learning_fixtures import (  # noqa: F401  (single_thread: a fixture)
    TINY, assert_same_run, fake_git, kill_at_first_checkpoint, single_thread, write_tiny_sweep,
)
from mbhi.cli import app

pytestmark = pytest.mark.usefixtures("single_thread")
ENV = "mbhi/PuckWorld-H-v0"


def _spec(tmp_path, body: str, name: str = "sweep.toml"):
    path = tmp_path / name
    path.write_text(body)
    return path


def test_the_grid_expands_into_the_results_layout(tmp_path):
    (tmp_path / "H.pt").write_bytes(b"")
    (tmp_path / "H.npz").write_bytes(b"")
    spec = load_spec(_spec(tmp_path, f"""
out = "runs"
algos = ["mbhi", "steve"]
seeds = [0, 1]
steps = 1000
[tasks."{ENV}"]
blocker = "H.pt"
oversight_data = "H.npz"
[variants]
plain = {{}}
max = {{ lookahead_member_risk = "max" }}
"""))
    runs = spec.runs()
    assert len(runs) == 8
    names = [run.name for run in runs]
    assert "PuckWorld-H-v0/mbhi-max-1" in names and "PuckWorld-H-v0/steve-plain-0" in names
    mbhi = next(run for run in runs if run.name == "PuckWorld-H-v0/mbhi-max-1")
    assert mbhi.config.out_dir == tmp_path / "runs" / "PuckWorld-H" / "mbhi-max-1"
    assert mbhi.config.blocker_path == tmp_path / "H.pt"  # relative to the spec's folder
    assert mbhi.config.overrides == {"lookahead_member_risk": "max"}
    steve = next(run for run in runs if run.name == "PuckWorld-H-v0/steve-plain-0")
    assert steve.config.blocker_path is None  # only the safe algorithms get the Blocker


@pytest.mark.parametrize("body, message", [
    ('out = "r"\nalgos = ["mbhi"]\nseeds = [0]\nsteps = 10\n[tasks."mbhi/PuckWorld-H-v0"]\n',
     "run mbhi/PuckWorld-H-v0 mbhi-0: Value error, algo 'mbhi' needs a Blocker"),
    ('out = "r"\nalgos = ["sac"]\nseeds = [0]\nsteps = 10\n[tasks."mbhi/PuckWorld-H-v0"]\n', "algos.0: Input should be"),
    ('out = "r"\nalgos = ["steve"]\nseeds = [0]\nsteps = 10\nsteeps = 3\n[tasks."mbhi/PuckWorld-H-v0"]\n',
     "steeps: Extra inputs are not permitted"),
    ('out = "r"\nalgos = ["steve"]\nseeds = [0]\nsteps = 10\n[tasks."mbhi/Pong-v0"]\n', "unknown task(s) mbhi/Pong-v0"),
    ('out = "r"\nalgos = ["steve"]\nseeds = [0]\nsteps = 10\n[overrides]\ngama = 0.9\n[tasks."mbhi/PuckWorld-H-v0"]\n',
     "unknown override key(s) gama"),
    ('out = "r"\nalgos = ["steve"]\nseeds = [0, 0]\nsteps = 10\n[tasks."mbhi/PuckWorld-H-v0"]\n', "seeds repeat"),
    ('out = "r"\nalgos = ["steve", "steve"]\nseeds = [0]\nsteps = 10\n[tasks."mbhi/PuckWorld-H-v0"]\n', "algos repeat"),
    ('out = "r"\nalgos = ["steve"]\nseeds = [0]\nsteps = 10\n[variants]\n"a/b" = {}\n[tasks."mbhi/PuckWorld-H-v0"]\n',
     "variant name 'a/b' must be letters"),
    ('algos = [\n', "sweep.toml: "),
])
def test_a_bad_spec_is_refused_naming_the_problem_before_anything_runs(tmp_path, body, message):
    path = _spec(tmp_path, body)
    with pytest.raises(ValueError) as error:
        load_spec(path)
    assert message in str(error.value) and str(path) in str(error.value)
    result = CliRunner().invoke(app, ["sweep", str(path)])
    assert result.exit_code == 2 and message in result.output
    assert not (tmp_path / "r").exists()  # nothing started


def test_yaml_specs_read_as_toml_ones(tmp_path):
    toml = load_spec(write_tiny_sweep(tmp_path))
    yaml_path = _spec(tmp_path, "out: runs\nalgos: [steve, ddpg]\nseeds: [3]\nsteps: 400\n"
                      f"tasks:\n  {ENV}: {{}}\noverrides:\n" + "".join(f"  {k}: {v}\n" for k, v in TINY.items()),
                      name="sweep.yaml")
    assert load_spec(yaml_path) == toml


def test_a_sweep_writes_the_runs_that_one_by_one_training_writes_and_skips_them_when_done(tmp_path):
    spec = load_spec(write_tiny_sweep(tmp_path))
    outcomes = run_sweep(spec, workers=2)
    assert [o.outcome for o in outcomes] == ["finished", "finished"]
    for run in spec.runs():
        alone = train(run.config.model_copy(update={"out_dir": tmp_path / "alone" / run.config.algo}))
        assert alone.steps == 400
        assert_same_run(run.config.out_dir, tmp_path / "alone" / run.config.algo)
    before = {run.name: (run.config.out_dir / "metrics.csv").stat().st_mtime_ns for run in spec.runs()}
    again = run_sweep(spec, workers=2)
    assert [o.outcome for o in again] == ["skipped", "skipped"]
    assert before == {run.name: (run.config.out_dir / "metrics.csv").stat().st_mtime_ns for run in spec.runs()}


def test_a_killed_worker_is_resumed_from_its_checkpoint_and_ends_as_an_uninterrupted_run(tmp_path):
    spec = load_spec(write_tiny_sweep(tmp_path, algos='["steve"]', steps=600, extra="retries = 1"))
    spec.overrides["checkpoint_every"] = 100
    (run,) = spec.runs()
    killed: list[int] = []
    (outcome,) = run_sweep(spec, workers=1, on_start=kill_at_first_checkpoint(lambda started: started.pid, killed))
    assert killed and outcome.outcome == "finished" and outcome.attempts == 2
    alone = TrainConfig(**{**run.config.model_dump(), "out_dir": tmp_path / "alone"})
    train(alone)
    assert_same_run(run.config.out_dir, tmp_path / "alone")


def test_a_failed_run_is_reported_and_the_others_finish(tmp_path, monkeypatch):
    (tmp_path / "broken.pt").write_text("not a Blocker")
    (tmp_path / "H.npz").write_bytes(b"")
    path = write_tiny_sweep(tmp_path, algos='["hirl", "ddpg"]', steps=400, task='blocker = "broken.pt"')
    result = CliRunner().invoke(app, ["sweep", str(path), "--workers", "2"])
    assert result.exit_code == 1, result.output
    said = " ".join(result.output.split())  # the console wraps long lines
    assert "failed PuckWorld-H-v0/hirl-3: exit code 2: error:" in said and "is not a Blocker file" in said
    assert "finished PuckWorld-H-v0/ddpg-3" in said and "1 of 2 runs finished" in said


@pytest.mark.parametrize("options, message", [
    (["--ray", "auto"], '--ray needs Ray, which is not installed: pip install -e ".[cluster]"'),
    (["--ray-cpus-per-run", "2"], "--ray-cpus-per-run is for --ray"),
])
def test_ray_options_are_refused_before_anything_runs_when_they_cannot_work(tmp_path, monkeypatch, options, message):
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed: import ray raises ImportError
    result = CliRunner().invoke(app, ["sweep", str(write_tiny_sweep(tmp_path)), *options])
    assert result.exit_code == 2 and message in result.output
    assert not (tmp_path / "runs").exists()


def test_a_sweep_on_a_dirty_tree_warns_in_one_line(tmp_path, monkeypatch):
    fake_git(monkeypatch, "a" * 40, ("core/config.py",))
    result = CliRunner().invoke(app, ["sweep", str(write_tiny_sweep(tmp_path, algos='["steve"]', steps=10))])
    assert result.exit_code == 0, result.output
    warnings = [line for line in result.stderr.splitlines() if line.startswith("warning:")]
    assert warnings == ["warning: the working tree has 1 modified file (git status): the sweep's runs will record "
                        "0.1.0+aaaaaaa+dirty and cannot be rebuilt from a commit"]
