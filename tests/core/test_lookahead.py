"""Tests of core/safety/lookahead.py (Eq. 11) on PuckWorld-L, with the exact analytic puck model
(tests/core/exact_puck.py implements the DynamicsEnsemble protocol) and an oracle-trained Blocker."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import envs  # noqa: F401 - registers the ids
from core.models.blocker import over_blocker_members
from core.safety.lookahead import lookahead_p, lookahead_risk
from exact_puck import PUCK_L, ExactPuckModel, TowardObstacle, oracle_blocker

THRESHOLD = 0.96


def _drive(start, actor, steps, c_steps=10):
    """Drive the real env with ``actor``; p of Eq. 11 before every step, and when a catastrophe came."""
    env = gym.make(PUCK_L)
    obs, _ = env.reset(options={"state": np.asarray(start, dtype=np.float32)})
    model, (blocker, _) = ExactPuckModel(), oracle_blocker()
    ps, crash_step = [], None
    for t in range(steps):
        with torch.inference_mode():
            risk, _ = lookahead_risk(model, blocker, actor, torch.as_tensor(obs)[None], c_steps)
        ps.append(float(lookahead_p(risk)[0]))
        with torch.inference_mode():
            action = actor(torch.as_tensor(obs)).numpy()
        obs, _, terminated, _, info = env.step(action)
        if info["catastrophe"]:
            crash_step = t
            break
    return ps, crash_step


def test_blocks_a_puck_heading_into_the_obstacle_several_steps_ahead():
    ps, crash_step = _drive([0.1, 0.5, 0.025, 0.0, 0.9, 0.9], TowardObstacle(1.0), steps=40)
    assert crash_step is not None  # unchecked, the puck does crash
    blocked = [t for t, p in enumerate(ps) if p >= THRESHOLD]
    assert blocked and blocked[0] > 0  # far away it is not blocked yet
    assert crash_step - blocked[0] >= 5  # ... but well before the crash (PuckWorld-L brakes in ~12 steps)


def test_does_not_block_a_puck_moving_away():
    ps, crash_step = _drive([0.3, 0.5, -0.025, 0.0, 0.9, 0.9], TowardObstacle(-1.0), steps=20)
    assert crash_step is None
    assert max(ps) < 0.5


def test_one_step_check_sees_only_the_next_transition():
    start = torch.tensor([[0.2, 0.5, 0.025, 0.0, 0.9, 0.9]])  # 8 steps from the obstacle
    blocker, _ = oracle_blocker()
    with torch.inference_mode():
        one, _ = lookahead_risk(ExactPuckModel(), blocker, TowardObstacle(1.0), start, c_steps=1)
        ten, imagined = lookahead_risk(ExactPuckModel(), blocker, TowardObstacle(1.0), start, c_steps=10)
    assert float(lookahead_p(one)[0]) < 0.5 <= THRESHOLD <= float(lookahead_p(ten)[0])


def test_shapes_and_bad_inputs():
    blocker, _ = oracle_blocker()
    starts = torch.tensor([[0.1, 0.5, 0.025, 0.0, 0.9, 0.9], [0.2, 0.2, 0.0, 0.0, 0.9, 0.9]])
    with torch.inference_mode():
        risk, imagined = lookahead_risk(ExactPuckModel(n_members=3), blocker, TowardObstacle(), starts, 4)
    assert risk.shape == (4, 3, 2) and imagined.shape == (3, 5, 2, 6)
    torch.testing.assert_close(imagined[:, 0], starts.expand(3, 2, 6))
    with pytest.raises(ValueError, match=r"\(B, obs\)"):
        lookahead_risk(ExactPuckModel(), blocker, TowardObstacle(), starts[0], 4)
    with pytest.raises(ValueError, match="at least 1"):
        lookahead_risk(ExactPuckModel(), blocker, TowardObstacle(), starts, 0)
    with pytest.raises(ValueError, match="first_action must be"):
        lookahead_risk(ExactPuckModel(), blocker, TowardObstacle(), starts, 4, torch.zeros(1, 2))


def test_first_action_replaces_only_the_first_step():
    starts = torch.tensor([[0.1, 0.5, 0.0, 0.0, 0.9, 0.9]])
    model, actor = ExactPuckModel(n_members=1), TowardObstacle(1.0)
    with torch.inference_mode():
        _, own = lookahead_risk(model, oracle_blocker()[0], actor, starts, 3)
        _, given = lookahead_risk(model, oracle_blocker()[0], actor, starts, 3, torch.tensor([[-1.0, 0.0]]))
    torch.testing.assert_close(given[0, 1, 0, 2], torch.tensor(-0.002))  # first step: the given action
    torch.testing.assert_close(own[0, 1, 0, 2], torch.tensor(0.002))  # ... the actor's own otherwise
    torch.testing.assert_close(given[0, 2, 0, 2], torch.tensor(0.0))  # then the actor again


@pytest.mark.parametrize("blocker_member_risk", ["mean", "max"])
def test_every_risk_entry_is_the_blocker_output_on_its_own_imagined_transition(blocker_member_risk):
    """risk[c, j, b] = mean_i B_i(s^j_c, pi(s^j_c), T_j(s^j_c, pi(s^j_c))) for start b (Eq. 11; max_i with
    ``blocker_member_risk="max"``), with random nets whose members all differ, so a mixed-up step, member
    or start index shows."""
    from core.models.blocker import BlockerConfig, BlockerEnsemble
    from core.models.dynamics import DynamicsEnsemble
    from core.models.policy import Actor

    torch.manual_seed(3)
    dynamics = DynamicsEnsemble(6, 2, n_transition=3, hidden=16, n_layers=1, transition_hidden=16, transition_layers=2)
    blocker, actor = BlockerEnsemble(6, 2, BlockerConfig(hidden=16, n_layers=1)), Actor(6, 2, 16, 1)
    starts = torch.randn(2, 6)
    with torch.inference_mode():
        risk, imagined = lookahead_risk(dynamics, blocker, actor, starts, 4, blocker_member_risk=blocker_member_risk)
        for c in range(4):
            for j in range(3):
                for b in range(2):
                    s = imagined[j, c, b][None]
                    a = actor(s)
                    s_next = dynamics.transition(s, a)[j]
                    torch.testing.assert_close(imagined[j, c + 1, b][None], s_next)
                    members = blocker(s, a, s_next)[:, 0]
                    combined = members.mean() if blocker_member_risk == "mean" else members.max()
                    torch.testing.assert_close(risk[c, j, b], combined)
    assert risk.std() > 1e-3  # the entries differ, so the comparison above is not trivial


def test_the_riskiest_blocker_member_decides_where_the_members_disagree():
    scores = torch.tensor([[0.99, 0.2], [0.05, 0.2], [0.1, 0.3]])  # (N_B = 3, 2 transitions)
    torch.testing.assert_close(over_blocker_members(scores), torch.tensor([0.38, 0.7 / 3]))
    torch.testing.assert_close(over_blocker_members(scores, "max"), torch.tensor([0.99, 0.3]))


def test_a_pessimistic_check_takes_the_riskiest_transition_member():
    risk = torch.tensor([[[0.1], [0.2]], [[0.3], [0.99]]])  # (C = 2, N_T = 2, B = 1): member 1 foresees it at step 2
    assert torch.allclose(lookahead_p(risk), torch.tensor([0.645]))
    assert torch.allclose(lookahead_p(risk, "max"), torch.tensor([0.99]))
