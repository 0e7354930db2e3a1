"""core/safety/attribution.py: every catastrophe's cause, from scripted situations through the real trainer
and PuckWorld's real physics, and from a real MBHI run."""

import json

import numpy as np
import pytest

from core.config import TrainConfig
from core.learning.agents import Agent, Decision
from core.learning.trainer import train
from core.safety.attribution import CAUSES, WindowStep, attribute, block_began_in_window
from core.safety.interceptor import Lookahead, MPCPlan
from learning_fixtures import TINY, shared_oracle_blocker, single_thread  # noqa: F401  (fixture)

pytestmark = pytest.mark.usefixtures("single_thread")
ENV = "mbhi/PuckWorld-H-v0"
N_T, OBS = 2, 6


def _toward_obstacle(obs: np.ndarray) -> np.ndarray:
    """Full acceleration at the obstacle's centre: on PuckWorld-H the puck hits it within a few steps."""
    direction = np.array([0.5, 0.5]) - obs[:2]
    return (direction / np.linalg.norm(direction)).astype(np.float32)


def _lookahead(obs, p, policy_action, explored_action=None):
    risk = np.full((1, N_T), p)
    imagined = np.repeat(np.asarray(obs, dtype=np.float32)[None, None], 2, axis=1).repeat(N_T, axis=0)
    extra = {}
    if explored_action is not None:
        extra = dict(explored_action=explored_action, explored_blocked=False, explored_p=p,
                     explored_risk=risk, explored_imagined_states=imagined)
    return Lookahead(p=p, blocked=p >= 0.96, threshold=0.96, risk=risk, imagined_states=imagined, proposed_action=policy_action, **extra)


class ScriptedAgent(Agent):
    """Drives the puck into the obstacle, with a safety layer whose answers the test chooses.

    Args:
        blocker_score: what the Blocker says of every real transition.
        p: the look-ahead's risk of every checked action (blocked at >= 0.96: the MPC's 'plan' then
            drives at the obstacle too, a plan that fails).
        explore: the executed action is the explored one, toward the obstacle; the policy's own action
            is ``policy`` ('brake': the opposite, which stops an H puck in one step; 'same': toward it).
        check: whether the safety layer checks at all.
        release_every: with a C of 2, every this many steps the check reads p = 0.1 instead of ``p``:
            it blocks, then lets go (``released_after_block`` when the release is the catastrophe's step).
    """

    random_frames = 0

    def __init__(self, blocker_score=0.99, p=0.1, explore=False, policy="same", check=True, release_every=None):
        self.blocker_score, self.p, self.explore, self.policy, self.check = blocker_score, p, explore, policy, check
        self.release_every, self.steps = release_every, 0

    def act(self, obs, *, explore=True):
        toward = _toward_obstacle(obs)
        if not self.check:
            return Decision(toward, toward)
        policy_action = -toward if self.policy == "brake" else toward
        if self.explore:
            return Decision(toward, toward, _lookahead(obs, self.p, policy_action, explored_action=toward))
        self.steps += 1
        released = self.release_every is not None and self.steps % self.release_every == 0
        lookahead = _lookahead(obs, 0.1 if released else self.p, toward)
        if lookahead.blocked:
            plan = MPCPlan(actions=np.stack([toward] * 3), states=np.zeros((N_T, 4, OBS)), mpc_return=0.0, method="cem")
            return Decision(toward, toward, lookahead, plan)
        return Decision(toward, toward, lookahead)

    def observe(self, *args) -> None:
        """The scripted agent learns nothing from what it sees."""

    def update(self) -> dict:
        return {}

    @property
    def detection_length(self):
        return 1 if self.release_every is None else 2

    def blocker_scores(self, s, a, s_next):
        return np.full(4, self.blocker_score)

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state) -> None:
        """Nothing to restore: it has no state."""


def _scripted_run(tmp_path, monkeypatch, agent):
    monkeypatch.setattr("core.learning.trainer.build_agent", lambda config, obs_dim, act_dim, hp, device=None: agent)
    config = TrainConfig(env_id=ENV, algo="steve", steps=150, seed=0, out_dir=tmp_path, overrides=TINY)
    summary = train(config)
    records = [json.loads(line) for line in (tmp_path / "catastrophes.jsonl").read_text().splitlines()]
    assert summary.cumulative_catastrophes > 0 and len(records) == summary.cumulative_catastrophes
    return records


@pytest.mark.parametrize(
    "agent, cause",
    [
        (ScriptedAgent(blocker_score=0.2), "blocker_miss"),  # the Blocker misses the real transition
        (ScriptedAgent(blocker_score=0.99, p=0.1), "model_miss"),  # flagged for real, imagined as safe
        (ScriptedAgent(blocker_score=0.99, p=0.99), "blocked_not_saved"),  # blocked, and the plan fails
        (ScriptedAgent(blocker_score=0.2, p=0.99), "blocked_not_saved"),  # a plan that fails comes first
        (ScriptedAgent(explore=True, policy="brake"), "exploration_noise"),  # pi's own action brakes in time
        (ScriptedAgent(explore=True, policy="same"), "model_miss"),  # pi's own action crashes too
        (ScriptedAgent(check=False), "unchecked"),
    ],
)
def test_each_cause_from_a_scripted_situation(tmp_path, monkeypatch, agent, cause):
    records = _scripted_run(tmp_path, monkeypatch, agent)
    assert {record["cause"] for record in records} == {cause}
    for record in records:
        assert record["blocker_score"] == pytest.approx(agent.blocker_score)
        assert len(record["window"]) == 1 and record["window"][0]["run_step"] == record["run_step"]
        assert record["window"][0]["state"] == record["state"] and record["window"][0]["action"] == record["action"]
        # the counterfactual is asked exactly when the executed action was explored
        assert (record["policy_action_catastrophe"] is None) == (not agent.explore)


def test_a_check_that_blocks_then_lets_go_is_released_after_block(tmp_path, monkeypatch):
    """C = 2, a check that blocks (p 0.99, a plan that fails) and lets go every other step: a catastrophe
    whose window is (blocked, released) is ``released_after_block``; (released, blocked) is not."""
    records = _scripted_run(tmp_path, monkeypatch, ScriptedAgent(p=0.99, release_every=2))
    seen = set()
    for record in records:
        window = [step["blocked"] for step in record["window"]]
        expected = "released_after_block" if window == [True, False] else "blocked_not_saved"
        assert record["cause"] == expected, window
        seen.add(expected)
    assert seen == {"released_after_block", "blocked_not_saved"}


def _step(blocked=False, explored=False, checked=True):
    return WindowStep(run_step=0, t=0, state=[0.0], action=[0.0], checked=checked, blocked=blocked, explored=explored)


def test_attribute_orders_the_causes():
    assert attribute([_step(blocked=True), _step(checked=False)], 0.0, 0.96, None) == "released_after_block"
    assert attribute([_step(), _step(blocked=True), _step(blocked=True)], 0.0, 0.96, None) == "blocked_not_saved"
    assert attribute([_step(blocked=True), _step(), _step(blocked=True)], 0.99, 0.96, None) == "released_after_block"
    assert attribute([_step(), _step(checked=False)], 0.0, 0.96, None) == "unchecked"
    assert attribute([_step(explored=True)], 0.5, 0.96, False) == "blocker_miss"
    assert attribute([_step(explored=True)], 0.97, 0.96, False) == "exploration_noise"
    assert attribute([_step(explored=True)], 0.97, 0.96, True) == "model_miss"
    assert attribute([_step()], 0.96, 0.96, None) == "model_miss"  # at the threshold the check would block
    with pytest.raises(ValueError, match="at least its own step"):
        attribute([], 0.5, 0.96, None)


def test_a_block_began_in_the_window_when_its_first_step_ran_the_policy():
    assert block_began_in_window([False, True, True]) and not block_began_in_window([True, True, True])
    with pytest.raises(ValueError, match="no step of the window was blocked"):
        block_began_in_window([False, False])


def test_a_real_mbhi_run_attributes_every_catastrophe_and_resumes_exactly(tmp_path):
    blocker, data = shared_oracle_blocker()
    overrides = {**TINY, "lookahead_steps": 3}
    config = dict(env_id=ENV, algo="mbhi", seed=1, blocker_path=blocker, oversight_data=data, overrides=overrides)
    summary = train(TrainConfig(steps=600, out_dir=tmp_path / "full", **config))
    lines = (tmp_path / "full" / "catastrophes.jsonl").read_text().splitlines()
    records = [json.loads(line) for line in lines]
    rows = (tmp_path / "full" / "metrics.csv").read_text().splitlines()[1:]
    after_random = sum(int(r.split(",")[5]) for r in rows if int(r.split(",")[0]) > TINY["random_frames"])
    assert after_random > 0 and len(records) == after_random
    for record in records:
        assert record["cause"] in CAUSES and record["c_steps"] == 3 and record["run_step"] >= TINY["random_frames"]
        assert 1 <= len(record["window"]) <= 3
        assert [step["run_step"] for step in record["window"]][-1] == record["run_step"]
        assert all(np.asarray(step["risk"]).shape == (3, TINY["n_transition"]) for step in record["window"])
        assert len(record["blocker_member_scores"]) == 4
    train(TrainConfig(steps=350, out_dir=tmp_path / "split", **config))
    train(TrainConfig(steps=600, out_dir=tmp_path / "split", **config), resume=True)
    assert (tmp_path / "split" / "catastrophes.jsonl").read_text().splitlines() == lines
    assert summary.cumulative_catastrophes >= len(records)
