"""core/learning/agents/: one interface for five algorithms that differ only where the paper says."""

import numpy as np
import pytest
import torch

from core.learning.agents import Decision, PPOAgent, ValueExpansionAgent, build_agent
from core.config import TrainConfig
from core.safety.unsafe_density import UnsafeDensity, UnsafeDensityConfig
from learning_fixtures import EAGER, TINY, shared_oracle_blocker, single_thread  # noqa: F401  (fixture)

pytestmark = pytest.mark.usefixtures("single_thread")
ENV = "mbhi/PuckWorld-L-v0"


@pytest.fixture(scope="module")
def blocker_files():
    return shared_oracle_blocker()


def _agent(tmp_path, algo, blocker_files=None, **overrides):
    extra = {}
    if blocker_files is not None:
        extra = dict(blocker_path=blocker_files[0], oversight_data=blocker_files[1])
    config = TrainConfig(env_id=ENV, algo=algo, out_dir=tmp_path, overrides={**TINY, **EAGER, **overrides}, **extra)
    return build_agent(config, 6, 2, config.agent_hyperparams())


def _fill(agent, n=64, seed=0):
    rng = np.random.default_rng(seed)
    for i in range(n):
        s = rng.random(6).astype(np.float32)
        a = rng.uniform(-1, 1, 2).astype(np.float32)
        agent.observe(s, Decision(a, a), 0.0, s, False, False, {"catastrophe": i % 16 == 0})


def test_the_variants_differ_where_the_paper_says(tmp_path, blocker_files):
    mbhi = _agent(tmp_path, "mbhi", blocker_files)
    hirl = _agent(tmp_path, "hirl", blocker_files)
    steve = _agent(tmp_path, "steve")
    ddpg = _agent(tmp_path, "ddpg")
    assert mbhi.interceptor.config.lookahead_steps == 10  # Table 1, PuckWorld-L
    assert hirl.interceptor.config.lookahead_steps == 1  # HIRL checks the current step only
    assert mbhi.interceptor.blocker is mbhi.blocker  # the shaped reward asks the same Blocker
    for key, value in mbhi.blocker.state_dict().items():  # HIRL: the same Blocker file
        assert torch.equal(value, hirl.interceptor.blocker.state_dict()[key])
    assert mbhi.exploration is not None and hirl.exploration is None and hirl.block_penalty == -100.0
    assert mbhi.replay.split and hirl.replay.split and not steve.replay.split
    assert steve.interceptor is None and steve.learner.horizon == TINY["steve_horizon"]
    assert ddpg.dynamics is None and ddpg.learner.horizon == 0 and ddpg.learner.q.n_members == 1
    assert mbhi.interceptor.config.mpc_reward == "rbu"  # the oversight data's catastrophes give u


@pytest.mark.parametrize("steps", [19_999, 20_000])
def test_the_cpu_preset_s_check_is_compiled_in_runs_long_enough_for_the_compiled_updates(tmp_path, blocker_files, steps):
    config = TrainConfig(env_id=ENV, algo="mbhi", out_dir=tmp_path, steps=steps, overrides=TINY,
                         blocker_path=blocker_files[0], oversight_data=blocker_files[1])
    assert build_agent(config, 6, 2, config.agent_hyperparams()).interceptor.config.compile_check is (steps >= 20_000)  # built at the first check


def test_hirl_stores_the_blocked_action_with_its_penalty(tmp_path, blocker_files):
    hirl = _agent(tmp_path, "hirl", blocker_files, safe_threshold=1e-6)  # every action is blocked
    s = np.array([0.3, 0.5, 0.02, 0.0, 0.9, 0.9], np.float32)
    decision = hirl.act(s)
    assert decision.blocked and decision.lookahead.risk.shape == (1, TINY["n_transition"])
    assert decision.plan.actions.shape == (TINY["mpc_horizon"], 2)
    hirl.observe(s, decision, 0.0, s, False, False, {"catastrophe": False})
    assert hirl.replay.safe.size == 1 and hirl.replay.unsafe.size == 1
    penalty = hirl.replay.unsafe.data
    assert penalty["r"][0] == -100.0 and penalty["d"][0] and not penalty["model"][0]
    np.testing.assert_allclose(penalty["a"][0], decision.proposed)
    np.testing.assert_allclose(hirl.replay.safe.data["a"][0], decision.action)


@pytest.mark.parametrize("penalise, terminal", [(True, True), (True, False), (False, True)])
def test_mbhi_prices_a_blocked_proposal_with_eq_14_at_its_lookahead_risk(tmp_path, blocker_files, penalise, terminal):
    mbhi = _agent(
        tmp_path, "mbhi", blocker_files, safe_threshold=1e-6, release_threshold=None,
        penalise_blocked_proposals=penalise, blocked_proposal_terminal=terminal,
    )
    s = np.array([0.3, 0.5, 0.02, 0.0, 0.9, 0.9], np.float32)
    decision = mbhi.act(s)
    assert decision.blocked
    mbhi.observe(s, decision, 0.0, s, False, False, {"catastrophe": False})
    assert mbhi.replay.safe.size == 1 and mbhi.replay.unsafe.size == int(penalise)
    if penalise:
        row = {key: torch.as_tensor(array[:1]) for key, array in mbhi.replay.unsafe.data.items()}
        assert bool(row["d"][0]) == terminal and not row["model"][0]
        assert float(row["b"][0]) == pytest.approx(decision.lookahead.p)
        np.testing.assert_allclose(row["a"][0], decision.proposed)
        shaped = mbhi.exploration.shaped_reward(row, torch.zeros(1), row["b"])  # lambda is 0 before any episode
        c = mbhi.exploration.config
        expected = -(c.c_h if decision.lookahead.p >= c.intrinsic_bound else c.c_l) * decision.lookahead.p
        assert float(shaped[0]) == pytest.approx(expected)


def test_u_reference_count_reaches_the_density(tmp_path, blocker_files):
    assert _agent(tmp_path, "mbhi", blocker_files).interceptor.unsafe_density.config.u_reference_count == 10
    interceptor = _agent(tmp_path, "mbhi", blocker_files, u_reference_count=0).interceptor
    expected = UnsafeDensity(interceptor.unsafe_states, UnsafeDensityConfig(u_reference_count=0))
    far = torch.tensor([0.05, 0.95, 0.0, 0.0, 0.5, 0.5])
    assert float(interceptor.unsafe_density(far)) == pytest.approx(float(expected(far)))


def test_mbhi_catastrophes_join_the_unsafe_set_and_lambda_moves(tmp_path, blocker_files):
    mbhi = _agent(tmp_path, "mbhi", blocker_files)
    n_before = mbhi.interceptor.unsafe_density.n_states
    _fill(mbhi)
    assert mbhi.interceptor.unsafe_density.n_states == n_before + 4 and mbhi.replay.unsafe.size == 4
    stats = mbhi.update()
    assert {"transition_loss", "q_loss", "actor_loss"} <= stats.keys()
    mbhi.end_episode(mbhi.replay.safe.data["s"][:20], mbhi.replay.safe.data["a"][:20])
    assert mbhi.lam == pytest.approx(0.5)  # the first episode is its own maximum


@pytest.mark.parametrize("algo", ["steve", "ddpg", "ppo"])
def test_update_learns_and_save_load_round_trips(tmp_path, algo):
    agent = _agent(tmp_path, algo, ppo_rollout=64, ppo_minibatch=32, ppo_epochs=2)
    _fill(agent)
    before = {k: v.clone() for k, v in _weights(agent).items()}
    assert agent.update()  # a learning step happened (PPO: the rollout is full)
    assert any(not torch.equal(before[k], v) for k, v in _weights(agent).items())
    agent.save(tmp_path / "agent.pt")
    twin = _agent(tmp_path, algo, ppo_rollout=64, ppo_minibatch=32, ppo_epochs=2)
    twin.load(tmp_path / "agent.pt")
    obs = np.full(6, 0.4, np.float32)
    np.testing.assert_array_equal(agent.act(obs).action, twin.act(obs).action)


def _weights(agent):
    if isinstance(agent, PPOAgent):
        return dict(agent.policy.state_dict())
    assert isinstance(agent, ValueExpansionAgent)
    return dict(agent.learner.state_dict())


def test_actions_are_in_range(tmp_path):
    for algo in ("steve", "ppo"):
        agent = _agent(tmp_path, algo)
        actions = np.stack([agent.act(np.random.default_rng(i).random(6).astype(np.float32)).action for i in range(50)])
        assert actions.dtype == np.float32 and actions.shape == (50, 2) and np.abs(actions).max() <= 1.0
