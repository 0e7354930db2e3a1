"""Tests of core/planning/mpc_objective.py (Eq. 12-13) with the exact analytic puck model."""

import numpy as np
import pytest
import torch

from core.planning.mpc_objective import MPCObjective, MPCObjectiveConfig
from core.safety.unsafe_density import UnsafeDensity
from exact_puck import ExactPuckModel, oracle_blocker, oracle_data

# 6 steps from the obstacle's edge at full speed, 0.02 inside its lower edge (y = 0.35)
HEADING_IN = torch.tensor([0.25, 0.37, 0.025, 0.0, 0.9, 0.9])
INTO = torch.tensor([1.0, 0.0]).expand(1, 10, 2)  # keep accelerating into it
SWERVE = torch.tensor([-0.6, -0.8]).expand(1, 10, 2)  # brake and turn below it


def _objective(terms, **kw):
    data = oracle_data()
    density = UnsafeDensity(data["s_next"][data["c"]])
    return MPCObjective(ExactPuckModel(), oracle_blocker()[0], density, HEADING_IN,
                        MPCObjectiveConfig(reward_terms=terms, **kw))


@pytest.mark.parametrize("terms", ["r", "rb", "rbu"])
def test_swerving_scores_above_crashing(terms):
    objective = _objective(terms)
    with torch.no_grad():
        assert float(objective(SWERVE)) > float(objective(INTO))


def test_terms_add_up_and_a_crash_is_paid_once():
    with torch.no_grad():
        r = float(_objective("r")(INTO))
        rb = float(_objective("rb")(INTO))
        rbu = float(_objective("rbu")(INTO))
        rb2 = float(_objective("rb", safety_weight=2.0)(INTO))
    assert r == pytest.approx(-100.0)  # the crash ends the imagined episode: its -100 counts once
    assert rb < r and rb2 - r == pytest.approx(2 * (rb - r), rel=1e-4)  # w_s scales the Blocker term
    assert rbu > rb  # u >= 0


def test_rollout_shapes_and_gradient_through_the_actions():
    objective = _objective("rbu")
    actions = torch.zeros(5, 10, 2, requires_grad=True)
    states, rewards = objective.rollout(actions)
    assert states.shape == (4, 5, 11, 6) and rewards.shape == (4, 5, 10)
    torch.testing.assert_close(states[:, :, 0], HEADING_IN.expand(4, 5, 6))
    objective(actions).sum().backward()
    assert actions.grad is not None and float(actions.grad.abs().sum()) > 0


def test_bad_inputs_give_clear_errors():
    with pytest.raises(ValueError, match="needs a Blocker"):
        MPCObjective(ExactPuckModel(), None, None, HEADING_IN, MPCObjectiveConfig(reward_terms="rb"))
    with pytest.raises(ValueError, match=r"density \(u\)"):
        MPCObjective(ExactPuckModel(), oracle_blocker()[0], None, HEADING_IN, MPCObjectiveConfig(reward_terms="rbu"))
    with pytest.raises(ValueError, match=r"\(obs,\)"):
        MPCObjective(ExactPuckModel(), None, None, HEADING_IN[None], MPCObjectiveConfig(reward_terms="r"))
    with pytest.raises(ValueError, match="H=10"):
        _objective("r")(torch.zeros(3, 4, 2))
