"""Pinned arithmetic of the learning step (issue 15's "results must not move"): twenty cpu-preset STEVE
updates (Eq. 2, 5, 6) on a seeded replay give these losses and targets. A change that moves them changes
what every run learns: check it with seeded runs (docs/results.md) and only then update the pins.

The tolerances absorb the last-bit differences between CPUs' kernels (a seeded run is deterministic on
one machine, not across them), not a change of the algorithm's arithmetic."""

import pytest

from learning_fixtures import pinned_agent, single_thread  # noqa: F401  (fixture)

pytestmark = pytest.mark.usefixtures("single_thread")

PINNED_STATS = {
    "transition_loss": 4.00362, "reward_loss": 4.64918, "termination_loss": 2.14808,
    "q_loss": 5931.68, "actor_loss": -0.368194, "target_mean": 0.824096,
}
PINNED_TARGETS = [100.2052, 0.0392, -0.0424, 0.0230, 100.0, -99.8682, 0.2071, 0.0129]


def test_twenty_seeded_updates_give_the_pinned_losses_and_targets():
    agent = pinned_agent()
    for _ in range(20):
        stats = agent.update()
    assert stats == pytest.approx(PINNED_STATS, rel=1e-4)
    batch = agent.replay.sample(8)
    targets = agent.learner.target(batch["r"], batch["s_next"], batch["d"], agent.dynamics).tolist()
    assert targets == pytest.approx(PINNED_TARGETS, abs=1e-3)
