"""``mbhi rerun`` (core/learning/rerun.py), the records it reads (config.json's commit, clean and inputs,
core/learning/run_inputs.py) and ``mbhi compare``'s code versions, on real short runs.

The checkout's git state is stood in for at its one boundary (``core.learning.code_state._git``, the
``git`` call), so that the tests say the same on a clean or a modified tree.
"""

import gzip
import json
import shutil
import subprocess

import pytest
from typer.testing import CliRunner

from core.learning import code_state
from core.checksum import file_sha256
from learning_fixtures import TINY, fake_git, metrics_rows, single_thread  # noqa: F401  (fixture)
from mbhi.cli import app

pytestmark = pytest.mark.usefixtures("single_thread")
runner = CliRunner()
ENV = "mbhi/PuckWorld-H-v0"
COMMIT_A, COMMIT_B = "a" * 40, "b" * 40


def _sets(**extra):
    return [part for key, value in {**TINY, **extra}.items() for part in ("--set", f"{key}={value}")]


def _train(out, algo="steve", seed=1, steps=250, extra=()):
    result = runner.invoke(app, ["train", "--env", ENV, "--algo", algo, "--seed", str(seed), "--steps", str(steps),
                                 "--out", str(out), "--threads", "1", *_sets(), *extra])
    assert result.exit_code == 0, result.output
    return result


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Real short runs: steve seeds 1, 2 and ddpg seed 1 at clean commit A, ddpg seed 2 at commit B with a
    modified file."""
    folder = tmp_path_factory.mktemp("runs")
    with pytest.MonkeyPatch.context() as patch:
        fake_git(patch, COMMIT_A)
        for algo, seed in (("steve", 1), ("steve", 2), ("ddpg", 1)):
            _train(folder / f"{algo}-{seed}", algo, seed, steps=400)
        fake_git(patch, COMMIT_B, ("core/config.py",))
        _train(folder / "ddpg-2", "ddpg", 2, steps=400)
    return folder


def test_config_json_records_the_commit_and_whether_the_tree_was_clean(runs):
    clean = json.loads((runs / "steve-1" / "config.json").read_text())
    assert clean["commit"] == COMMIT_A and clean["clean"] is True and clean["modified_files"] == []
    assert clean["code_version"].endswith("+aaaaaaa") and clean["torch_threads"] == 1 and clean["inputs"] == {}
    dirty = json.loads((runs / "ddpg-2" / "config.json").read_text())
    assert dirty["commit"] == COMMIT_B and dirty["clean"] is False and dirty["modified_files"] == ["core/config.py"]
    assert dirty["code_version"].endswith("+bbbbbbb+dirty")


def test_a_real_run_records_the_checkout_it_ran_from(tmp_path):
    _train(tmp_path / "run", steps=160)
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    root = code_state.REPO_ROOT
    head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    assert config["commit"] == head and config["code_version"].split("+")[1] == head[:7]
    assert config["clean"] == (not config["modified_files"])


def test_train_on_a_dirty_tree_warns_in_one_line(tmp_path, monkeypatch):
    fake_git(monkeypatch, COMMIT_A, ("core/config.py", "envs/puckworld.py"))
    result = _train(tmp_path / "dirty", steps=160)
    warnings = [line for line in result.stderr.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and "2 modified files" in warnings[0] and "cannot be rebuilt from a commit" in warnings[0]
    fake_git(monkeypatch, COMMIT_A)
    assert "warning" not in _train(tmp_path / "clean", steps=160).stderr


def test_compare_names_each_group_s_code_versions(runs):
    result = runner.invoke(app, ["compare", str(runs), "--json"])
    assert result.exit_code == 0, result.output
    rows = {row["algo"]: row for row in json.loads(result.stdout)}
    assert rows["steve"]["code_versions"] == ["0.1.0+aaaaaaa"] and rows["steve"]["commits"] == [COMMIT_A]
    assert rows["steve"]["clean"] and not rows["steve"]["mixed"] and not rows["steve"]["dirty"]
    assert rows["ddpg"]["code_versions"] == ["0.1.0+aaaaaaa", "0.1.0+bbbbbbb+dirty"]
    assert rows["ddpg"]["mixed"] and rows["ddpg"]["dirty"] and not rows["ddpg"]["clean"]
    text = runner.invoke(app, ["compare", str(runs), "--markdown", "--versions"]).stdout
    assert "| PuckWorld-H-v0 | steve | 0.1.0+aaaaaaa | one clean commit |" in text
    assert "| PuckWorld-H-v0 | ddpg | 0.1.0+aaaaaaa, 0.1.0+bbbbbbb+dirty | mixed (2 commits), dirty |" in text
    assert "code versions" not in runner.invoke(app, ["compare", str(runs), "--markdown"]).stdout  # the docs' blocks
    assert "mixed (2 commits), dirty" in runner.invoke(app, ["compare", str(runs)]).stdout


def test_an_old_record_s_bare_version_is_an_unknown_commit(runs, tmp_path, monkeypatch):
    old, new = tmp_path / "old", tmp_path / "steve-1"  # one folder: two seeds of one experiment
    shutil.copytree(runs / "steve-2", old)
    shutil.copytree(runs / "steve-1", new)
    payload = json.loads((old / "config.json").read_text())
    for key in ("commit", "clean", "modified_files", "inputs", "torch_threads"):
        del payload[key]  # what config.json held before they were recorded
    (old / "config.json").write_text(json.dumps({**payload, "code_version": "0.1.0"}))
    result = runner.invoke(app, ["compare", str(new), str(old), "--json"])
    (row,) = json.loads(result.stdout)
    assert row["commits"] == [COMMIT_A, None] and row["mixed"] and not row["clean"] and not row["dirty"]
    text = runner.invoke(app, ["compare", str(new), str(old), "--markdown", "--versions"]).stdout
    assert "mixed (2 commits), unknown commit" in text
    fake_git(monkeypatch, COMMIT_A)
    result = runner.invoke(app, ["rerun", str(old), "--out", str(tmp_path / "re")])
    assert result.exit_code == 2 and "the record names no commit (code_version '0.1.0')" in result.stderr


def test_rerun_of_a_record_gives_its_metrics(runs, tmp_path, monkeypatch):
    fake_git(monkeypatch, COMMIT_A)
    result = runner.invoke(app, ["rerun", str(runs / "steve-1"), "--out", str(tmp_path / "re")])
    assert result.exit_code == 0, result.output
    assert "equals the record's in every column but wall_time_s" in result.stdout

    def without_clock(rows):
        return [{k: v for k, v in row.items() if k != "wall_time_s"} for row in rows]

    assert without_clock(metrics_rows(tmp_path / "re" / "metrics.csv")) == without_clock(
        metrics_rows(runs / "steve-1" / "metrics.csv"))
    assert json.loads((tmp_path / "re" / "config.json").read_text())["config"]["seed"] == 1


@pytest.mark.parametrize("checkout, modified, message", [
    (COMMIT_B, (), f"made at commit {COMMIT_A}, the checkout is at {COMMIT_B[:12]}: `git checkout {COMMIT_A}` first"),
    (COMMIT_A, ("core/config.py",), "the checkout has 1 modified file(s) (core/config.py): commit or stash them"),
])
def test_rerun_refuses_other_code_unless_forced(runs, tmp_path, monkeypatch, checkout, modified, message):
    fake_git(monkeypatch, checkout, modified)
    result = runner.invoke(app, ["rerun", str(runs / "steve-1"), "--out", str(tmp_path / "re")])
    assert result.exit_code == 2 and message in result.stderr and "--force" in result.stderr
    assert not (tmp_path / "re").exists()


def test_rerun_refuses_a_record_made_on_a_modified_tree(runs, tmp_path, monkeypatch):
    fake_git(monkeypatch, COMMIT_B)
    result = runner.invoke(app, ["rerun", str(runs / "ddpg-2"), "--out", str(tmp_path / "re")])
    assert result.exit_code == 2 and "no commit holds the record's code (0.1.0+bbbbbbb+dirty" in result.stderr


@pytest.mark.parametrize("make, message", [
    (lambda path: None, "is not a folder"),
    (lambda path: path.mkdir(), "is not a run folder: config.json is missing"),
    (lambda path: (path.mkdir(), (path / "config.json").write_text("{not json")), "is not JSON"),
    (lambda path: (path.mkdir(), (path / "config.json").write_text("{}")), "holds no run config"),
])
def test_rerun_names_a_bad_folder(tmp_path, make, message):
    make(tmp_path / "record")
    result = runner.invoke(app, ["rerun", str(tmp_path / "record"), "--out", str(tmp_path / "re")])
    assert result.exit_code == 2 and message in result.stderr


@pytest.fixture(scope="module")
def mbhi_record(tmp_path_factory):
    """A real short MBHI run on a Blocker and oversight data made by ``mbhi oversee`` and ``mbhi
    blocker-train``, archived with ``mbhi archive``; the input files then removed from where the run
    found them. Returns (the archived folder, the Blocker's sha256, its bytes)."""
    work = tmp_path_factory.mktemp("mbhi")
    data, blocker = work / "H.npz", work / "H.pt"
    with pytest.MonkeyPatch.context() as patch:
        fake_git(patch, COMMIT_A)
        for args in (["oversee", "--env", ENV, "--transitions", "1500", "--near-obstacle", "0.8", "--out", str(data)],
                     ["blocker-train", "--data", str(data), "--out", str(blocker), "--steps", "60", "--hidden", "16",
                      "--layers", "1", "--members", "2"]):
            result = runner.invoke(app, args)
            assert result.exit_code == 0, result.output
        _train(work / "run", "mbhi", 4, steps=220, extra=["--blocker", str(blocker), "--oversight-data", str(data)])
        result = runner.invoke(app, ["archive", str(work / "run"), "--into", str(work / "results")])
        assert result.exit_code == 0, result.output
    sha, size = file_sha256(blocker), blocker.stat().st_size
    shutil.move(blocker, work / "elsewhere.pt")
    data.unlink()
    return work / "results" / "run", sha, size


def test_the_record_names_its_inputs_by_checksum_and_the_commands_that_remake_them(mbhi_record):
    record, sha, size = mbhi_record
    inputs = json.loads((record / "config.json").read_text())["inputs"]
    blocker, data = inputs["blocker_path"], inputs["oversight_data"]
    assert blocker["sha256"] == sha and blocker["bytes"] == size < 1_000_000
    assert blocker["made_by"]["command"].startswith("mbhi blocker-train --data ")
    assert blocker["made_by"]["inputs"]["data"] == data["sha256"] and blocker["made_by"]["commit"] == COMMIT_A
    assert data["made_by"]["command"].startswith(f"mbhi oversee --env {ENV} --transitions 1500 --seed 0 --near-obstacle 0.8")
    # both small: kept beside the archived records, as they were
    assert file_sha256(record / "blocker.pt") == sha and file_sha256(record / "oversight.npz") == data["sha256"]


def test_rerun_of_an_archived_mbhi_record_uses_its_kept_inputs(mbhi_record, tmp_path, monkeypatch):
    record, sha, _ = mbhi_record
    fake_git(monkeypatch, COMMIT_A)
    result = runner.invoke(app, ["rerun", str(record), "--out", str(tmp_path / "re")])
    assert result.exit_code == 0, result.output
    assert f"Blocker: {record / 'blocker.pt'} (sha256 {sha[:12]}... as recorded)" in result.stdout
    assert "equals the record's" in result.stdout


def test_rerun_names_the_missing_blocker_where_it_looked_and_how_to_remake_it(mbhi_record, tmp_path, monkeypatch):
    record, sha, _ = mbhi_record
    bare = tmp_path / "bare"
    shutil.copytree(record, bare)
    (bare / "blocker.pt").unlink()
    fake_git(monkeypatch, COMMIT_A)
    result = runner.invoke(app, ["rerun", str(bare), "--out", str(tmp_path / "re")])
    assert result.exit_code == 2
    message = result.stderr
    assert f"the run needs its Blocker, H.pt with sha256 {sha}" in message
    assert f"{bare / 'blocker.pt'} (missing)" in message and "remake it with `mbhi blocker-train --data" in message
    assert "--blocker" in message


def test_an_archive_without_its_inputs_reruns_from_the_blocker_kept_elsewhere(mbhi_record, tmp_path, monkeypatch):
    record, sha, _ = mbhi_record
    run = tmp_path / "run"  # the archived record as a run folder again: archive reads config.json and metrics.csv
    shutil.copytree(record, run)
    for name in ("metrics.csv", "catastrophes.jsonl"):
        (run / name).write_bytes(gzip.decompress((run / f"{name}.gz").read_bytes()))
    kept_once = tmp_path / "blockers" / "R.pt"
    kept_once.parent.mkdir()
    shutil.copyfile(record / "blocker.pt", kept_once)
    result = runner.invoke(app, ["archive", str(run), "--into", str(tmp_path / "results"), "--no-keep-inputs"])
    assert result.exit_code == 0, result.output
    bare = tmp_path / "results" / "run"
    assert not (bare / "blocker.pt").exists() and not (bare / "oversight.npz").exists()
    assert json.loads((bare / "config.json").read_text())["inputs"]["blocker_path"]["sha256"] == sha
    fake_git(monkeypatch, COMMIT_A)
    result = runner.invoke(app, ["rerun", str(bare), "--out", str(tmp_path / "re"), "--blocker", str(kept_once),
                                 "--oversight-data", str(record / "oversight.npz")])
    assert result.exit_code == 0, result.output
    assert f"Blocker: {kept_once} (sha256 {sha[:12]}... as recorded)" in result.stdout
    assert "equals the record's" in result.stdout


def test_oversight_data_remade_by_its_recorded_command_is_accepted_by_its_contents(mbhi_record, tmp_path, monkeypatch):
    record, _, _ = mbhi_record
    recorded = json.loads((record / "config.json").read_text())["inputs"]["oversight_data"]
    remade, other = tmp_path / "H.npz", tmp_path / "other.npz"
    fake_git(monkeypatch, COMMIT_B)  # remade later, on other code: other bytes (made_by, zip timestamps)
    for path, seed in ((remade, "0"), (other, "1")):
        result = runner.invoke(app, ["oversee", "--env", ENV, "--transitions", "1500", "--near-obstacle", "0.8",
                                     "--seed", seed, "--out", str(path)])
        assert result.exit_code == 0, result.output
    assert file_sha256(remade) != recorded["sha256"]
    fake_git(monkeypatch, COMMIT_A)
    refused = runner.invoke(app, ["rerun", str(record), "--out", str(tmp_path / "no"), "--oversight-data", str(other)])
    assert refused.exit_code == 2 and f"{other} (sha256 {file_sha256(other)[:12]}..., not the recorded one)" in refused.stderr
    result = runner.invoke(app, ["rerun", str(record), "--out", str(tmp_path / "re"), "--oversight-data", str(remade)])
    assert result.exit_code == 0, result.output
    assert (f"oversight data: {remade} (remade: its transitions' sha256 {recorded['content_sha256'][:12]}... as recorded)"
            in result.stdout)
    assert "equals the record's" in result.stdout


def test_rerun_refuses_a_blocker_whose_checksum_differs(mbhi_record, tmp_path, monkeypatch):
    record, sha, _ = mbhi_record
    other = tmp_path / "other.pt"
    other.write_bytes((record / "blocker.pt").read_bytes() + b"\0")
    fake_git(monkeypatch, COMMIT_A)
    result = runner.invoke(app, ["rerun", str(record), "--out", str(tmp_path / "re"), "--blocker", str(other)])
    assert result.exit_code == 2
    assert f"{other} (sha256 {file_sha256(other)[:12]}..., not the recorded one)" in result.stderr
    assert f"sha256 {sha}" in result.stderr and not (tmp_path / "re" / "metrics.csv").exists()


def test_a_rerun_that_departs_from_its_record_is_named_at_its_first_differing_row(runs, tmp_path):
    from core.learning.rerun import metric_differences

    copy = tmp_path / "copy"
    shutil.copytree(runs / "steve-1", copy)
    assert metric_differences(runs / "steve-1", copy) == []
    lines = (copy / "metrics.csv").read_text().splitlines()
    header, first = lines[0].split(","), lines[1].split(",")
    first[header.index("return")] = "12345.0"
    first[header.index("wall_time_s")] = "0.0"  # the clock is not compared
    (copy / "metrics.csv").write_text("\n".join([lines[0], ",".join(first), *lines[2:]]) + "\n")
    (difference,) = metric_differences(runs / "steve-1", copy)
    assert difference.startswith("episode row 0 differs first: return ") and difference.endswith(" -> 12345.0")


def test_an_input_recorded_without_a_checksum_is_used_unverified_and_said_so(tmp_path):
    from core.learning.rerun import locate_input

    (tmp_path / "H.pt").write_bytes(b"blocker")
    path, note = locate_input(tmp_path / "record", "blocker_path", None, str(tmp_path / "H.pt"))
    assert path == tmp_path / "H.pt" and note == f"Blocker: {path} (no checksum recorded: unverified)"


def test_rerun_will_not_write_into_its_own_record(runs, monkeypatch):
    fake_git(monkeypatch, COMMIT_A)
    result = runner.invoke(app, ["rerun", str(runs / "steve-1"), "--out", str(runs / "steve-1")])
    assert result.exit_code == 2 and "is the record's own folder" in result.stderr
