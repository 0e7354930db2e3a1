"""core/learning/run_folder.py: whole lines, the last good checkpoint and a resume after a full disk.

The full disk is real: a size-limited tmpfs mounted by the test (``small_filesystem``), filled while a
run trains so that its next checkpoint does not fit.
"""

import os

import pytest
import torch

from core.config import TrainConfig
from core.learning.run_folder import RunFolderFull, append_line, cut_lines, write_atomic
from core.learning.sink import NullSink
from core.learning.trainer import train
from learning_fixtures import TINY, assert_same_run

ENV = "mbhi/PuckWorld-L-v0"
# random frames only (no update): three episodes in 700 steps, in a fraction of a second
QUICK = {**TINY, "random_frames": 1_000, "checkpoint_every": 250}


def _config(folder, steps=700):
    return TrainConfig(env_id=ENV, algo="steve", steps=steps, seed=3, out_dir=folder, overrides=QUICK)


def test_lines_are_whole_and_a_torn_last_one_is_dropped(tmp_path):
    path = tmp_path / "records.jsonl"
    for k in range(3):
        append_line(path, f'{{"k": {k}}}')
    with open(path, "a") as handle:
        handle.write('{"k": 3, "torn')  # killed in the middle of a line
    cut_lines(path, 3)
    assert path.read_text() == '{"k": 0}\n{"k": 1}\n{"k": 2}\n'
    with pytest.raises(ValueError, match="has 3 whole lines, the checkpoint expects 4"):
        cut_lines(path, 4)


def test_a_failed_write_keeps_the_file_before(tmp_path):
    path = tmp_path / "checkpoint.pt"
    write_atomic(path, lambda handle: torch.save({"step": 1}, handle))

    def dies_midway(handle):
        handle.write(b"half a checkpoint")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_atomic(path, dies_midway)
    assert torch.load(path)["step"] == 1 and sorted(os.listdir(tmp_path)) == ["checkpoint.pt"]


def test_a_torn_metrics_line_is_repaired_on_resume(tmp_path):
    train(_config(tmp_path / "whole"))
    train(_config(tmp_path / "split", steps=500))
    with open(tmp_path / "split" / "metrics.csv", "a") as handle:
        handle.write("684,2,100.0,2")  # a kill in the middle of a row, after the checkpoint
    train(_config(tmp_path / "split"), resume=True)
    assert_same_run(tmp_path / "whole", tmp_path / "split")


class _FillsAfterFirstCheckpoint(NullSink):
    """Fills the run folder's disk once the first checkpoint is written, leaving room for rows only."""

    def __init__(self, folder, filler):
        self.folder, self.filler, self.filled = folder, filler, None
        self.checkpoints: list[int] = []

    def on_checkpoint(self, step, path) -> None:
        self.checkpoints.append(step)
        if self.filled is None:
            self.filled = self.filler(self.folder, leave_bytes=16_384)


def test_a_full_disk_during_a_checkpoint_keeps_the_last_good_one_and_the_run_resumes(
    tmp_path, small_filesystem, filler
):
    train(_config(tmp_path / "whole"))
    disk = small_filesystem(4)
    out = disk / "run"
    sink = _FillsAfterFirstCheckpoint(disk, filler)
    with pytest.raises(RunFolderFull, match=r"the disk of the run folder .*/run is full: writing checkpoint.pt failed"):
        train(_config(out), sink)
    assert sink.checkpoints == [250]
    assert torch.load(out / "checkpoint.pt", weights_only=False)["step"] == 250  # the last good one
    assert not list(out.glob("*.tmp"))
    lines = (out / "metrics.csv").read_bytes().splitlines(keepends=True)
    # the header and episodes 0 and 1 (ended at steps 300 and 429, before the failed checkpoint at 500), whole
    assert len(lines) == 3 and all(line.endswith(b"\n") for line in lines)
    sink.filled.unlink()  # space again
    train(_config(out), resume=True)
    assert_same_run(tmp_path / "whole", out)
