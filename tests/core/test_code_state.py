"""core/learning/code_state.py: the git probe on a real repository, and records of every age read back."""

import subprocess

import pytest

from core.learning.code_state import (
    CodeState, distinct_commits, earlier_code, parse_code_version, probe_code_state, recorded_code, same_commit,
)


def _git(root, *args):
    subprocess.run(["git", "-C", str(root), *args], check=True, capture_output=True)


@pytest.fixture
def repo(tmp_path):
    """A git repository with one committed module under core/."""
    _git(tmp_path, "init", "-q")
    (tmp_path / "core").mkdir()
    (tmp_path / "core" / "model.py").write_text("x = 1\n")
    _git(tmp_path, "add", "-A")
    _git(tmp_path, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "first")
    return tmp_path


def test_a_clean_checkout_records_its_full_commit(repo):
    head = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    state = probe_code_state(repo)
    assert state.commit == head and len(head) == 40
    assert state.clean and state.modified == () and state.dirty_warning() is None
    assert state.version == f"{state.package}+{head[:7]}"
    assert state.record() == {"code_version": state.version, "commit": head, "clean": True, "modified_files": []}


def test_modified_code_and_new_modules_make_the_tree_dirty_but_run_folders_do_not(repo):
    (repo / "runs").mkdir()
    (repo / "runs" / "metrics.csv").write_text("step\n")  # untracked output outside the packages
    assert probe_code_state(repo).clean
    (repo / "core" / "model.py").write_text("x = 2\n")
    (repo / "core" / "new_module.py").write_text("y = 1\n")  # untracked code a run may import
    state = probe_code_state(repo)
    assert not state.clean and state.modified == ("core/model.py", "core/new_module.py")
    assert state.version.endswith("+dirty")
    assert "2 modified files" in state.dirty_warning() and "cannot be rebuilt from a commit" in state.dirty_warning()


def test_outside_a_checkout_the_commit_is_unknown_and_not_clean(tmp_path):
    state = probe_code_state(tmp_path)
    assert state.commit is None and not state.clean and state.version == state.package
    assert state.dirty_warning() is None


@pytest.mark.parametrize("text, commit, dirty", [
    ("0.1.0+89879b5+dirty", "89879b5", True), ("0.1.0+0577d35", "0577d35", False), ("0.1.0", None, False),
])
def test_old_code_version_strings_are_parsed(text, commit, dirty):
    assert parse_code_version(text) == (commit, dirty)


def test_records_of_every_age_say_whether_they_are_clean():
    full = "0577d35" + "a" * 33
    assert recorded_code({"code_version": "0.1.0+0577d35", "commit": full, "clean": True}).clean
    assert not recorded_code({"code_version": "0.1.0+0577d35+dirty", "commit": full, "clean": False}).clean
    assert recorded_code({"code_version": "0.1.0+0577d35"}).commit == "0577d35"
    assert recorded_code({"code_version": "0.1.0+0577d35"}).clean
    assert not recorded_code({"code_version": "0.1.0+89879b5+dirty"}).clean
    unknown = recorded_code({"code_version": "0.1.0"})
    assert unknown.commit is None and not unknown.clean
    assert recorded_code({}).version == "unrecorded" and not recorded_code({}).clean


def test_a_run_resumed_on_other_code_is_not_clean():
    started = CodeState("0.1.0", "a" * 40).record()
    now = CodeState("0.1.0", "b" * 40).record()
    earlier = earlier_code(started, now)
    assert earlier == [{"code_version": "0.1.0+aaaaaaa", "commit": "a" * 40, "clean": True}]
    assert earlier_code(started, started) == []  # resumed on the same code
    assert not recorded_code({**now, "earlier_code": earlier}).clean


def test_abbreviated_and_full_commits_are_one_commit():
    full = "0577d35" + "e" * 33
    assert same_commit("0577d35", full) and not same_commit("0577d35", "89879b5") and not same_commit(None, None)
    assert distinct_commits([full, "0577d35", "89879b5", None, None]) == [full, "89879b5", None]
