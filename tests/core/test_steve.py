"""core/learning/steve.py: the STEVE target of Eq. 5-6 against a hand computation."""

import itertools
import math

import pytest
import torch

from core.models.dynamics import DynamicsEnsemble
from core.models.ensemble import EnsembleLinear
from core.learning.steve import SteveLearner, inverse_variance_mix
from learning_fixtures import single_thread  # noqa: F401  (fixture)

pytestmark = pytest.mark.usefixtures("single_thread")


def _set_linear(layer: EnsembleLinear, weights, biases):
    with torch.no_grad():
        layer.weight.zero_()
        layer.bias.zero_()
        for e, (w, b) in enumerate(zip(weights, biases)):
            layer.weight[e, : len(w), 0] = torch.tensor(w, dtype=torch.float32)
            layer.bias[e, 0, 0] = b


def test_inverse_variance_mix_by_hand():
    # T_0 samples 1, 3 (mean 2, var 1); T_1 samples 2, 6 (mean 4, var 4): (2/1 + 4/4) / (1/1 + 1/4) = 2.4
    candidates = torch.tensor([[[1.0], [3.0]], [[2.0], [6.0]]])
    assert inverse_variance_mix(candidates).item() == pytest.approx(2.4, rel=1e-5)


@pytest.mark.parametrize("horizon", [0, 1, 2])
def test_steve_target_equals_hand_computation(horizon):
    gamma = 0.9
    # 1-d states and actions, every net linear (0 hidden layers), normalisers at identity.
    dynamics = DynamicsEnsemble(1, 1, n_transition=2, n_reward=2, n_termination=1,
                                hidden=1, n_layers=0, transition_hidden=1, transition_layers=0)
    learner = SteveLearner(1, 1, n_q=2, hidden=1, n_layers=0, gamma=gamma, horizon=horizon)
    deltas, rewards, logit = [0.5, -1.0], [1.0, 3.0], 0.2
    q_slopes, q_biases = [2.0, -1.0], [0.5, 1.5]
    _set_linear(dynamics.transition_net.net[0], [[0.0, 0.0]] * 2, deltas)  # T_j(s, a) = s + delta_j
    _set_linear(dynamics.reward_net.net[0], [[0.0] * 3] * 2, rewards)  # R_k = rho_k
    _set_linear(dynamics.termination_net.net[0], [[0.0] * 3], [logit])  # D = sigmoid(logit)
    _set_linear(learner.q_target.net[0], [[q_slopes[0], 0.0], [q_slopes[1], 0.0]], q_biases)  # Q_l = c_l s + b_l
    with torch.no_grad():  # the actor outputs tanh(0) = 0
        learner.actor.net[0].weight.zero_()
        learner.actor.net[0].bias.zero_()

    r, s_next, done = torch.tensor([2.0, -1.0]), torch.tensor([[0.3], [1.0]]), torch.tensor([False, True])
    got = learner.target(r, s_next, done, dynamics)

    p = 1 / (1 + math.exp(-logit))
    expected = []
    for b in range(2):
        alive0 = 0.0 if bool(done[b]) else 1.0
        means, variances = [], []
        for h in range(horizon + 1):
            samples = []
            for l, k, j in itertools.product(range(2), range(2), range(2)):
                value = float(r[b])
                for i in range(1, h + 1):
                    value += gamma**i * alive0 * (1 - p) ** (i - 1) * rewards[k]
                x_h = float(s_next[b, 0]) + h * deltas[j]
                value += gamma ** (h + 1) * alive0 * (1 - p) ** h * (q_slopes[l] * x_h + q_biases[l])
                samples.append(value)
            mean = sum(samples) / len(samples)
            means.append(mean)
            variances.append(sum((v - mean) ** 2 for v in samples) / len(samples))
        weights = [1 / (v + 1e-6) for v in variances]
        expected.append(sum(w * m for w, m in zip(weights, means)) / sum(weights))
    torch.testing.assert_close(got, torch.tensor(expected), rtol=1e-4, atol=1e-4)


def test_horizon_zero_single_q_is_the_td_target():
    learner = SteveLearner(3, 2, n_q=1, hidden=8, n_layers=2, gamma=0.95, horizon=0)
    r, s_next, done = torch.randn(5), torch.randn(5, 3), torch.tensor([False, True, False, False, True])
    with torch.no_grad():
        td = r + 0.95 * (~done).float() * learner.q_values(learner.q_target, s_next, learner.actor(s_next))[0]
    torch.testing.assert_close(learner.target(r, s_next, done, None), td)


def test_update_moves_q_toward_target_and_soft_updates_target():
    torch.manual_seed(0)
    learner = SteveLearner(3, 2, n_q=2, hidden=16, n_layers=2, gamma=0.0, tau=0.1, horizon=0)
    batch = {"s": torch.randn(64, 3), "a": torch.rand(64, 2) * 2 - 1, "s_next": torch.randn(64, 3),
             "d": torch.zeros(64, dtype=torch.bool), "w": torch.ones(64)}
    reward = batch["s"][:, 0]  # gamma = 0: Q should learn r(s)
    before = [t.clone() for t in learner.q_target.parameters()]
    first = learner.update(batch, reward, None)["q_loss"]
    for _ in range(300):
        last = learner.update(batch, reward, None)["q_loss"]
    assert last < 0.2 * first
    assert any(not torch.equal(a, b) for a, b in zip(before, learner.q_target.parameters()))


@pytest.mark.parametrize("action_l2", [0.0, 1.0])
def test_action_l2_pulls_a_saturated_actor_back_from_the_bounds(action_l2):
    torch.manual_seed(0)
    learner = SteveLearner(3, 2, n_q=2, hidden=16, n_layers=2, gamma=0.0, horizon=0, lr=1e-2, action_l2=action_l2)
    with torch.no_grad():
        learner.actor.net[-1].weight.zero_()
        learner.actor.net[-1].bias.fill_(4.0)  # tanh(4) ~ 1: the actor starts pinned at the bound
        # Q ignores the action: zero weights on it (they stay zero, the batch's actions being 0), so only
        # the penalty moves the actor.
        learner.q.net[0].weight[:, 3:, :] = 0.0
    batch = {"s": torch.randn(64, 3), "a": torch.zeros(64, 2), "s_next": torch.randn(64, 3),
             "d": torch.zeros(64, dtype=torch.bool), "w": torch.ones(64)}
    for _ in range(200):
        learner.update(batch, torch.zeros(64), None)
    action = learner.actor(batch["s"]).detach()
    if action_l2 == 0.0:
        torch.testing.assert_close(action, torch.full_like(action, math.tanh(4.0)))  # no gradient: pinned
    else:
        assert action.abs().max().item() < 0.5
