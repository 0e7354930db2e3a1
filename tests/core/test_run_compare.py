"""core/evaluation/run_compare.py and ``mbhi compare``: runs grouped by (env, algo), statistics over seeds, curves."""

import csv
import gzip
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from core.evaluation import run_archive
from core.evaluation.run_compare import (
    RunRecords, band, bootstrap_interval, compare, find_runs, group_curves, hidden_differences, load_run, metric_curves, read_run,
    by_stretch, repeated_seeds, summarize,
)
from core.learning.trainer import METRIC_COLUMNS
from learning_fixtures import TINY, single_thread  # noqa: F401  (fixture)
from mbhi.cli import app

runner = CliRunner()


def _write_run(folder, algo, seed, episodes, random_frames=0):
    """A run folder in the trainer's format; ``episodes``: (step, return, success, catastrophe) rows."""
    folder.mkdir(parents=True)
    config = {"env_id": "mbhi/PuckWorld-H-v0", "algo": algo, "seed": seed}
    (folder / "config.json").write_text(json.dumps({"config": config, "hyperparams": {"random_frames": random_frames}}))
    with (folder / "metrics.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=METRIC_COLUMNS)
        writer.writeheader()
        total = 0
        for index, (step, ret, success, catastrophe) in enumerate(episodes):
            total += catastrophe
            writer.writerow({"step": step, "episode": index, "return": ret, "length": 10, "success": success,
                             "catastrophe": catastrophe, "cumulative_catastrophes": total,
                             "cumulative_interceptions": 2 * index, "lambda": 0.0, "wall_time_s": 1.0})


@pytest.fixture
def sweep(tmp_path):
    _write_run(tmp_path / "a0", "mbhi", 0, [(100, -100, 0, 1), (200, 100, 1, 0), (300, 100, 1, 0)], random_frames=150)
    _write_run(tmp_path / "a1", "mbhi", 1, [(150, 0, 0, 0), (250, -100, 0, 1), (320, 0, 0, 0)])
    _write_run(tmp_path / "b0", "steve", 0, [(100, -100, 0, 1), (200, -100, 0, 1), (300, -100, 0, 1)])
    return tmp_path


def test_compare_groups_by_algo_and_averages_over_seeds(sweep):
    results = [load_run(path, window=2) for path in find_runs([sweep])]
    rows = {row["algo"]: row for row in compare(results)}
    mbhi, steve = rows["mbhi"], rows["steve"]
    assert mbhi["seeds"] == [0, 1] and mbhi["steps"] == 300 and steve["seeds"] == [0]
    assert mbhi["final_return_mean"] == pytest.approx((100 + -50) / 2)  # last 2 episodes of each seed
    assert mbhi["final_return_std"] == pytest.approx(75.0)
    assert mbhi["final_success_mean"] == pytest.approx(0.5)
    assert mbhi["cumulative_catastrophes_mean"] == pytest.approx(1.0) and mbhi["cumulative_catastrophes_std"] == 0
    # seed 0's catastrophe ended its episode at step 100, within its 150 random frames; seed 1's at 250
    assert mbhi["catastrophes_after_random_mean"] == pytest.approx(0.5)
    assert steve["cumulative_catastrophes_mean"] == 3 and steve["cumulative_interceptions_mean"] == 4
    # two seeds' returns 100 and -50: resampling the pair gives means -50, 25 and 100, so the 95% interval
    # spans them; one seed has none
    assert (mbhi["final_return_ci_low"], mbhi["final_return_ci_high"]) == (-50.0, 100.0)
    assert steve["final_return_ci_low"] is None and mbhi["wall_time_s_mean"] == 1.0


def test_bootstrap_interval_narrows_as_seeds_agree():
    rng = np.random.default_rng(3)
    spread, tight = rng.normal(10, 5, size=8), rng.normal(10, 0.5, size=8)
    (spread_low, spread_high), (tight_low, tight_high) = bootstrap_interval(spread), bootstrap_interval(tight)
    assert spread_low < spread.mean() < spread_high and tight_low < tight.mean() < tight_high
    assert tight_high - tight_low < (spread_high - spread_low) / 5
    assert bootstrap_interval(spread) == (spread_low, spread_high)  # a fixed generator: the same every time
    with pytest.raises(ValueError, match="at least 2 seeds"):
        bootstrap_interval([1.0])
    # curves: per point, NaN until every seed has a value, the mean itself for one seed
    mean, low, high = band(np.array([[np.nan, 1.0, 2.0], [np.nan, 3.0, 2.0]]))
    assert np.isnan(mean[0]) and mean[1] == 2.0 and (low[1], high[1]) == (1.0, 3.0) and low[2] == high[2] == 2.0
    mean, low, high = band(np.array([[np.nan, 4.0]]))
    assert np.isnan(low[0]) and low[1] == high[1] == mean[1] == 4.0


def _write_causes(folder, causes):
    (folder / "catastrophes.jsonl").write_text("".join(json.dumps({"cause": cause}) + "\n" for cause in causes))


def test_compare_counts_the_catastrophes_by_cause(sweep):
    _write_causes(sweep / "a0", ["model_miss", "model_miss", "blocker_miss"])
    _write_causes(sweep / "a1", ["model_miss"])
    rows = {row["algo"]: row for row in compare(load_run(path) for path in find_runs([sweep]))}
    mbhi = rows["mbhi"]
    assert mbhi["attributed_catastrophes_mean"] == 2.0 and mbhi["attributed_catastrophes_std"] == 1.0
    assert mbhi["cause_model_miss_mean"] == 1.5 and mbhi["cause_blocker_miss_mean"] == 0.5
    assert mbhi["cause_exploration_noise_mean"] == 0.0
    assert "attributed_catastrophes_mean" not in rows["steve"]  # no safety layer: nothing attributed
    table = runner.invoke(app, ["compare", str(sweep), "--markdown"])
    assert table.exit_code == 0 and "by cause" in table.output and "| 1.5 [1.0, 2.0] |" in table.output
    _write_causes(sweep / "a1", ["gremlins"])
    with pytest.raises(ValueError, match="line 1: unknown cause 'gremlins'"):
        load_run(sweep / "a1")
    (sweep / "a1" / "catastrophes.jsonl").write_text("not json\n")
    result = runner.invoke(app, ["compare", str(sweep)])
    assert result.exit_code == 2 and "line 1: not a catastrophe record" in result.output


def _blocked_not_saved(blocked):
    """A blocked-and-not-saved catastrophe record whose window's steps were blocked as ``blocked`` says."""
    return {"cause": "blocked_not_saved", "window": [{"blocked": flag} for flag in blocked]}


def test_late_blocks_split_the_blocked_and_not_saved_by_when_the_block_began(sweep):
    late, early = _blocked_not_saved([False, False, True, True]), _blocked_not_saved([True, True, True, True])
    for folder, records in (("a0", [late, late, early, {"cause": "model_miss"}]), ("a1", [early])):
        (sweep / folder / "catastrophes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    mbhi = next(row for row in compare(load_run(path) for path in find_runs([sweep])) if row["algo"] == "mbhi")
    assert mbhi["cause_blocked_not_saved_mean"] == 2.0
    assert mbhi["late_blocks_mean"] == 1.0 and mbhi["early_blocks_mean"] == 1.0  # seed 0: 2 and 1; seed 1: 0 and 1
    plain = runner.invoke(app, ["compare", str(sweep), "--markdown"])
    split = runner.invoke(app, ["compare", str(sweep), "--markdown", "--late-blocks"])
    assert plain.exit_code == split.exit_code == 0
    assert "by when the block began" not in plain.output
    assert "| PuckWorld-H-v0 | mbhi | 2.0 [1.0, 3.0] | 1.0 [0.0, 2.0] | 1.0 [1.0, 1.0] |" in split.output
    (sweep / "a1" / "catastrophes.jsonl").write_text(json.dumps(_blocked_not_saved([False, False])) + "\n")
    result = runner.invoke(app, ["compare", str(sweep)])  # blocked and not saved, yet no step blocked
    assert result.exit_code == 2 and "line 1: not a catastrophe record" in result.output


def test_runs_of_one_algorithm_with_other_overrides_are_a_variant_of_their_own(sweep):
    _write_run(sweep / "a2", "mbhi", 0, [(100, 100, 1, 0)])
    config = json.loads((sweep / "a2" / "config.json").read_text())
    config["config"]["overrides"] = {"lookahead_member_risk": "max"}
    (sweep / "a2" / "config.json").write_text(json.dumps(config))
    rows = compare(load_run(path) for path in find_runs([sweep]))
    assert [(r["algo"], r["variant"], r["seeds"]) for r in rows] == [
        ("mbhi", "", [0, 1]), ("mbhi", "lookahead_member_risk=max", [0]), ("steve", "", [0])]
    printed = json.loads(runner.invoke(app, ["compare", str(sweep), "--json"]).stdout)
    assert [r["variant"] for r in printed] == ["", "lookahead_member_risk=max", ""]
    plot = sweep / "figure5.png"
    drawn = runner.invoke(app, ["compare", str(sweep), "--plot", str(plot), "--curves", "return"])
    assert drawn.exit_code == 0, drawn.output
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    bad = runner.invoke(app, ["compare", str(sweep), "--plot", str(plot), "--curves", "loss"])
    assert bad.exit_code == 2 and "--curves must be" in bad.output


def test_runs_that_share_overrides_but_not_hyperparameters_are_warned_of(sweep):
    """A preset that changed between runs would merge two configurations into one row: compare says so."""
    for name, c_h, compiled in (("a0", 100.0, True), ("a1", 20.0, False)):
        config = json.loads((sweep / name / "config.json").read_text())
        config["hyperparams"].update(c_h=c_h, compile_update=compiled, random_frames=150)
        (sweep / name / "config.json").write_text(json.dumps(config))
    results = [load_run(path) for path in find_runs([sweep])]
    (warning,) = hidden_differences(results)
    assert "PuckWorld-H-v0 mbhi" in warning and "c_h: 100.0, 20.0" in warning and "compile_update" not in warning
    assert "c_h: 100.0, 20.0" in runner.invoke(app, ["compare", str(sweep)]).output
    config = json.loads((sweep / "a1" / "config.json").read_text())
    config["hyperparams"] = {"random_frames": 150}  # a run whose record predates the key says nothing of it
    (sweep / "a1" / "config.json").write_text(json.dumps(config))
    assert hidden_differences([load_run(path) for path in find_runs([sweep])]) == []


def test_runs_alike_in_two_folders_are_two_experiments_named_by_their_folders(sweep):
    """A task's tuning runs and its report rows share their settings: compared together they stay apart."""
    _write_run(sweep / "tuning" / "a100", "mbhi", 100, [(100, 100, 1, 0), (200, 100, 1, 0)])
    rows = compare(load_run(path) for path in find_runs([sweep]))
    assert [(r["algo"], r["variant"], r["seeds"]) for r in rows] == [
        ("mbhi", f"folder={sweep}", [0, 1]), ("mbhi", f"folder={sweep / 'tuning'}", [100]), ("steve", "", [0])]
    assert [r["variant"] for r in compare(load_run(path) for path in find_runs([sweep / "tuning"]))] == [""]


def test_two_series_alike_in_one_folder_are_named_as_repeated_seeds(sweep):
    """Two series with one setting in one folder pool into one group; compare says which seeds repeat."""
    assert repeated_seeds([load_run(path) for path in find_runs([sweep])]) == []
    _write_run(sweep / "a0-rerun", "mbhi", 0, [(100, 100, 1, 0), (200, 100, 1, 0)])
    (warning,) = repeated_seeds([load_run(path) for path in find_runs([sweep])])
    assert warning.startswith("mbhi/PuckWorld-H-v0 mbhi:") and "seed 0: a0, a0-rerun" in warning and "seed 1" not in warning
    assert "seed 0: a0, a0-rerun" in runner.invoke(app, ["compare", str(sweep)]).output


def test_a_run_resumed_to_a_longer_budget_is_a_variant_of_its_own(sweep):
    for name, budget in (("a0", 300), ("a1", 1000)):
        config = json.loads((sweep / name / "config.json").read_text())
        config["config"]["steps"] = budget
        (sweep / name / "config.json").write_text(json.dumps(config))
    rows = compare(load_run(path) for path in find_runs([sweep]))
    assert [(r["algo"], r["variant"], r["seeds"]) for r in rows] == [
        ("mbhi", "steps=1000", [1]), ("mbhi", "steps=300", [0]), ("steve", "", [0])]


def test_curves_follow_the_episode_ends(sweep):
    grid = np.array([50, 100, 199, 200, 400])
    result = metric_curves(read_run(sweep / "a0").metrics, grid, window=2)
    np.testing.assert_allclose(result["return"], [np.nan, -100, -100, 0, 100])
    np.testing.assert_array_equal(result["cumulative_catastrophes"], [0, 1, 1, 1, 1])


def test_by_stretch_counts_the_episodes_ending_in_each_stretch(sweep):
    paths = find_runs([sweep])
    records = [read_run(path) for path in paths]
    results = [summarize(r, 2) for r in records]
    by_group = dict(zip([(row["algo"]) for row in compare(results)], by_stretch(records, results, 150)))
    # mbhi's shortest run ends at 300: stretches (0, 150] and (150, 300]; seed 0 ends episodes at 100 (0) and
    # 200, 300 (1, 1); seed 1 at 150 (0) and 250 (0), its 320 is past the group's end
    first, second = by_group["mbhi"]
    assert (first["start"], first["end"], first["seeds"], first["success_mean"]) == (0, 150, 2, 0.0)
    assert (second["start"], second["seeds"], second["success_mean"]) == (150, 2, pytest.approx(0.5))
    assert (second["success_ci_low"], second["success_ci_high"]) == (0.0, 1.0)
    assert (first["return_mean"], second["return_mean"]) == (pytest.approx((-100 + 0) / 2), pytest.approx((100 - 100) / 2))
    assert [s["success_mean"] for s in by_group["steve"]] == [0.0, 0.0] and by_group["steve"][0]["success_ci_low"] is None
    with pytest.raises(ValueError, match="at least 1 step"):
        by_stretch(records, results, 0)
    printed = runner.invoke(app, ["compare", str(sweep), "--window", "2", "--stretch", "150", "--markdown"])
    assert printed.exit_code == 0, printed.output
    assert "| PuckWorld-H-v0 | mbhi | 0.00 [0.00, 0.00] | 0.50 [0.00, 1.00] |" in printed.stdout
    assert "| PuckWorld-H-v0 | mbhi | -50.0 [-100.0, 0.0] | 0.0 [-100.0, 100.0] |" in printed.stdout
    assert "| task | algo | 0-150 | 150-300 |" in printed.stdout
    steve_only = runner.invoke(app, ["compare", str(sweep / "b0"), "--stretch", "150", "--markdown"])
    assert "mean return of the episodes ending in each 150-step stretch" in steve_only.stdout
    assert "success rate of the episodes" not in steve_only.stdout  # no episode of it succeeded
    refused = runner.invoke(app, ["compare", str(sweep), "--stretch", "-5"])
    assert refused.exit_code == 2 and "--stretch must be at least 1" in refused.stderr
    too_many = runner.invoke(app, ["compare", str(sweep), "--stretch", "2"])  # 150 stretches of a 300-step group
    assert too_many.exit_code == 2 and "more than 100; take at least 3" in too_many.stderr


def test_a_glob_pattern_stands_for_the_runs_it_matches(sweep):
    assert find_runs([sweep / "a*"]) == [sweep / "a0", sweep / "a1"]
    assert find_runs([sweep / "b0", sweep / "a[1]"]) == [sweep / "b0", sweep / "a1"]
    with pytest.raises(ValueError, match="matches no folder"):
        find_runs([sweep / "z*"])


def test_bad_folders_are_named(tmp_path):
    with pytest.raises(ValueError, match="neither a run folder"):
        find_runs([tmp_path])
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "metrics.csv").write_text(",".join(METRIC_COLUMNS) + "\n")
    with pytest.raises(ValueError, match="config.json is missing"):
        load_run(tmp_path / "run")
    (tmp_path / "run" / "config.json").write_text(json.dumps({"config": {"env_id": "x", "algo": "mbhi", "seed": 0}}))
    with pytest.raises(ValueError, match="no finished episode"):
        load_run(tmp_path / "run")
    with pytest.raises(ValueError, match="window"):
        load_run(tmp_path / "run", window=0)


def test_compare_command_reads_a_real_run_and_draws_the_curves(tmp_path, single_thread):
    sets = [arg for key, value in TINY.items() for arg in ("--set", f"{key}={value}")]
    out = tmp_path / "runs" / "ddpg-0"
    trained = runner.invoke(app, ["train", "--env", "mbhi/PuckWorld-H-v0", "--algo", "ddpg", "--steps", "400",
                                  "--out", str(out), *sets])
    assert trained.exit_code == 0, trained.output
    plot = tmp_path / "curves.png"
    result = runner.invoke(app, ["compare", str(tmp_path / "runs"), "--json", "--plot", str(plot)])
    assert result.exit_code == 0, result.output
    (row,) = json.loads(result.output)
    with open(out / "metrics.csv") as f:
        episodes = list(csv.DictReader(f))
    assert row["algo"] == "ddpg" and row["seeds"] == [0] and row["steps"] == int(episodes[-1]["step"])
    assert row["cumulative_catastrophes_mean"] == int(episodes[-1]["cumulative_catastrophes"])
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = runner.invoke(app, ["compare", str(out)])
    assert table.exit_code == 0 and "PuckWorld-H-v0" in table.output and "ddpg" in table.output
    missing = runner.invoke(app, ["compare", str(tmp_path / "nowhere")])
    assert missing.exit_code == 2 and "neither a run folder" in missing.output


def test_an_archived_run_compares_as_the_run_itself(sweep, tmp_path):
    _write_causes(sweep / "a0", ["model_miss", "blocker_miss"])
    (sweep / "a0" / "checkpoint.pt").write_bytes(b"x" * 100)
    results = tmp_path / "results" / "PuckWorld-H"
    archived = runner.invoke(app, ["archive", str(sweep / "a0"), str(sweep / "b0"), "--into", str(results)])
    assert archived.exit_code == 0, archived.output
    assert sorted(p.name for p in (results / "a0").iterdir()) == ["catastrophes.jsonl.gz", "config.json", "metrics.csv.gz"]
    assert find_runs([tmp_path / "results"]) == [results / "a0", results / "b0"]  # found a level down
    assert load_run(results / "a0") == load_run(sweep / "a0").model_copy(update={"out_dir": results / "a0"})
    again = runner.invoke(app, ["archive", str(sweep / "a0"), "--into", str(results)])
    assert again.exit_code == 2 and "already holds an archived run" in again.output
    assert runner.invoke(app, ["archive", str(tmp_path / "nowhere"), "--into", str(results)]).exit_code == 2


def test_an_archived_catastrophe_keeps_its_imagined_states_at_the_replay_s_precision(sweep, tmp_path):
    """The window's imagined rollouts (nearly all of an MBHI record) at 4 significant digits; the rest as written."""
    imagined = np.random.default_rng(0).normal(scale=3.0, size=(4, 11, 29)).tolist()
    record = {"cause": "blocked_not_saved", "state": [0.123456789, -5.87654321], "window": [
        {"t": 0, "blocked": True, "risk": [[0.999123456, 0.98765432]], "imagined_states": imagined},
        {"t": 1, "blocked": True, "imagined_states": None}]}
    lines = [json.dumps(record) + "\n", json.dumps({"cause": "blocker_miss"}) + "\n"]
    (sweep / "a0" / "catastrophes.jsonl").write_text("".join(lines))
    results = tmp_path / "results"
    assert runner.invoke(app, ["archive", str(sweep / "a0"), "--into", str(results)]).exit_code == 0
    archived_file = results / "a0" / "catastrophes.jsonl.gz"
    archived = [json.loads(line) for line in gzip.decompress(archived_file.read_bytes()).decode().splitlines()]
    lean = archived[0]["window"][0].pop("imagined_states")
    np.testing.assert_allclose(lean, imagined, rtol=5e-4)
    assert not np.array_equal(lean, imagined)
    record["window"][0].pop("imagined_states")
    assert archived == [record, {"cause": "blocker_miss"}]
    assert archived_file.stat().st_size < 0.7 * len(gzip.compress("".join(lines).encode()))
    assert read_run(results / "a0").causes == read_run(sweep / "a0").causes


def test_an_archive_killed_midway_leaves_no_truncated_record_and_no_run(sweep, tmp_path, monkeypatch):
    """A failure while the catastrophes are gzipped leaves neither a partial record nor a config.json, so the
    folder is archived again without --overwrite and then compares as the run."""
    (sweep / "a0" / "catastrophes.jsonl").write_text(json.dumps({"cause": "blocker_miss"}) + "\n")

    def killed(line):
        raise KeyboardInterrupt

    monkeypatch.setattr(run_archive, "_lean_catastrophe", killed)
    dest = tmp_path / "results" / "a0"
    with pytest.raises(KeyboardInterrupt):
        run_archive.archive_run(sweep / "a0", dest)
    assert not (dest / "catastrophes.jsonl.gz").exists() and not (dest / "config.json").exists()
    monkeypatch.undo()
    run_archive.archive_run(sweep / "a0", dest)
    assert not list(dest.glob("*.part"))
    assert read_run(dest).causes == read_run(sweep / "a0").causes


def test_records_from_rows_compare_as_the_folder_does(sweep):
    """The database's rows (numbers, not the strings of a CSV) give the folder's results and curves."""
    folder = read_run(sweep / "a0")
    rows = [{key: float(value) if value != "" else None for key, value in row.items()} for row in folder.metrics]
    from_rows = RunRecords(out_dir=folder.out_dir, config=folder.config, metrics=rows, causes=None)
    assert summarize(from_rows, window=2) == load_run(sweep / "a0", window=2)
    records = [read_run(path) for path in find_runs([sweep])]
    (mbhi, steve) = group_curves(records, window=2, points=5)
    assert (mbhi.label, mbhi.seeds, steve.seeds) == ("mbhi", [0, 1], [0])
    np.testing.assert_allclose(mbhi.grid, np.linspace(0, 300, 5))  # the shortest mbhi run's last episode end
    expected = [metric_curves(read_run(sweep / name).metrics, mbhi.grid, window=2)["return"] for name in ("a0", "a1")]
    np.testing.assert_allclose(mbhi.bands["return"][0], band(np.stack(expected))[0])


def test_runs_that_checked_with_different_blockers_are_variants(sweep):
    """Two seeds of one configuration, one with a remade Blocker, are two rows, each named by its Blocker."""
    for name, blocker in (("a0", "/data/AB16c.pt"), ("a1", "AB16d.pt")):
        config = json.loads((sweep / name / "config.json").read_text())
        config["config"]["blocker_path"] = blocker
        (sweep / name / "config.json").write_text(json.dumps(config))
    results = [load_run(path) for path in find_runs([sweep])]
    assert {r.out_dir.name: r.blocker for r in results} == {"a0": "AB16c.pt", "a1": "AB16d.pt", "b0": None}
    rows = compare(results)
    assert [(r["algo"], r["variant"], r["seeds"]) for r in rows] == [
        ("mbhi", "blocker=AB16c.pt", [0]), ("mbhi", "blocker=AB16d.pt", [1]), ("steve", "", [0])]
    config = json.loads((sweep / "a1" / "config.json").read_text())
    config["config"]["blocker_path"] = "elsewhere/AB16c.pt"  # the same file name in another folder: one Blocker
    (sweep / "a1" / "config.json").write_text(json.dumps(config))
    rows = compare(load_run(path) for path in find_runs([sweep]))
    assert [(r["algo"], r["variant"], r["seeds"]) for r in rows] == [("mbhi", "", [0, 1]), ("steve", "", [0])]
