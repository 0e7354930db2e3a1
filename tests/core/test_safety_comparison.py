"""The point of the safety layer (core/learning/trainer.py with core/learning/agents/): on PuckWorld-H, MBHI with an
oracle-trained Blocker has fewer catastrophes than STEVE for the same seed and steps."""

import pytest

from core.config import TrainConfig
from core.learning.trainer import train
from learning_fixtures import oracle_blocker, single_thread  # noqa: F401  (fixture)

ENV = "mbhi/PuckWorld-H-v0"


@pytest.mark.slow
@pytest.mark.timeout(2400)
@pytest.mark.usefixtures("single_thread")
def test_mbhi_has_fewer_catastrophes_than_steve(tmp_path):
    blocker, data = oracle_blocker(tmp_path, env_id=ENV, n_transitions=60_000, steps=4000, hidden=64, n_layers=3)
    # The cpu preset as the README's sweep runs it. Both agents share the 3000 random frames (and their
    # catastrophes); after them STEVE learns to reach the target and hits the obstacle on the way about
    # twice as often as MBHI (the sweep's seeds 0 and 1 at 10k steps: 31 vs 14, 29 vs 17).
    common = dict(env_id=ENV, preset="cpu", steps=10_000, seed=0)
    steve = train(TrainConfig(algo="steve", out_dir=tmp_path / "steve", **common))
    mbhi = train(TrainConfig(algo="mbhi", out_dir=tmp_path / "mbhi", blocker_path=blocker, oversight_data=data,
                             **common))
    assert mbhi.cumulative_interceptions > 0
    assert mbhi.cumulative_catastrophes < steve.cumulative_catastrophes, (mbhi, steve)
