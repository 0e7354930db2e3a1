"""The point of the safety layer (core/trainer.py with core/agents/): on PuckWorld-H, MBHI with an
oracle-trained Blocker has fewer catastrophes than STEVE for the same seed and steps."""

import pytest

from core.config import TrainConfig
from core.trainer import train
from learning_fixtures import oracle_blocker, single_thread  # noqa: F401  (fixture)

ENV = "mbhi/PuckWorld-H-v0"


@pytest.mark.slow
@pytest.mark.timeout(1800)
@pytest.mark.usefixtures("single_thread")
def test_mbhi_has_fewer_catastrophes_than_steve(tmp_path):
    blocker, data = oracle_blocker(tmp_path, env_id=ENV, n_transitions=30_000, steps=2000, hidden=64, n_layers=3)
    # Half the episodes start near the obstacle, heading for it: both agents meet danger early and often.
    overrides = {"random_frames": 500, "pretrain_steps": 300, "start_near_obstacle_prob": 0.5}
    common = dict(env_id=ENV, preset="cpu", steps=6000, seed=1, overrides=overrides)
    steve = train(TrainConfig(algo="steve", out_dir=tmp_path / "steve", **common))
    mbhi = train(TrainConfig(algo="mbhi", out_dir=tmp_path / "mbhi", blocker_path=blocker, oversight_data=data,
                             **common))
    assert mbhi.cumulative_interceptions > 0
    assert mbhi.cumulative_catastrophes < steve.cumulative_catastrophes, (mbhi, steve)
