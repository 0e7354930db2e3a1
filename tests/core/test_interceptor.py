"""Tests of core/safety/interceptor.py and core/safety/interception.py: check, plan, records; and the Figure 8
protocol of core/evaluation/intercept_eval.py, with the exact analytic puck model."""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

import envs  # noqa: F401 - registers the ids
from core.evaluation.intercept_eval import TowardObstacle, figure8_starts, run_episode
from core.safety.interception import InterceptionRecord, float32_decimals
from core.safety.interceptor import Interceptor, InterceptorConfig
from core.settings import project
from exact_puck import PUCK_L, ExactPuckModel, inside_box, oracle_blocker, oracle_data

HEADING_IN = np.array([0.2, 0.5, 0.025, 0.0, 0.9, 0.5], dtype=np.float32)


def _interceptor(**overrides):
    data = oracle_data()
    config = InterceptorConfig(**{"lookahead_steps": 10, "mpc_iterations": 3, "mpc_gradient_steps": 3, "mpc_candidates": 64,
                                 "elites": 16, **overrides})
    return Interceptor(ExactPuckModel(), oracle_blocker()[0], data["s_next"][data["c"]], config)


def test_check_and_plan_shapes_and_record():
    interceptor = _interceptor()
    actor = TowardObstacle(np.array([0.5, 0.5]))
    check = interceptor.check(HEADING_IN, actor)
    assert check.blocked and check.p >= 0.96
    assert check.risk.shape == (10, 4) and check.imagined_states.shape == (4, 11, 6)
    plan = interceptor.plan(HEADING_IN)
    assert plan.actions.shape == (10, 2) and plan.states.shape == (4, 11, 6) and plan.method == "grad_cem"
    assert np.all(np.abs(plan.actions) <= 1)
    record = InterceptionRecord.from_step(run_step=7, episode=1, t=3, state=HEADING_IN, lookahead=check,
                                          plan=plan, threshold=0.96)
    restored = InterceptionRecord(**json.loads(json.dumps(record.to_dict())))
    assert restored.c_steps == 10 and restored.catastrophe_within_c is None
    np.testing.assert_allclose(restored.executed_action, plan.actions[0], rtol=1e-6)
    np.testing.assert_allclose(np.array(restored.imagined_states), check.imagined_states, rtol=1e-6)


def test_a_record_writes_float32_values_as_their_shortest_decimals_and_reads_back_the_same_float32():
    interceptor = _interceptor()
    check = interceptor.check(HEADING_IN, TowardObstacle(np.array([0.5, 0.5])))
    plan = interceptor.plan(HEADING_IN)
    record = InterceptionRecord.from_step(run_step=7, episode=1, t=3, state=HEADING_IN, lookahead=check,
                                          plan=plan, threshold=0.96)
    full = json.dumps(record.model_dump(mode="json"))
    line = json.dumps(record.to_dict())
    assert len(line) < 0.7 * len(full)
    restored = InterceptionRecord(**json.loads(line))
    for name, array in (("imagined_states", check.imagined_states), ("plan_states", plan.states),
                        ("state", HEADING_IN)):
        np.testing.assert_array_equal(np.asarray(getattr(restored, name), dtype=np.float32),
                                      np.asarray(array, dtype=np.float32), err_msg=name)
    # float64 values that are no float32 stay whole, and non-float lists stay as they are
    assert float32_decimals({"a": [0.1, 2.0], "b": [1, 2], "c": [[True]]}) == {"a": [0.1, 2.0], "b": [1, 2], "c": [[True]]}
    assert float32_decimals([float(np.float32(0.1)), float("inf")]) == [0.1, float("inf")]


@pytest.mark.parametrize("method", ["cem", "grad_cem"])
def test_interceptor_saves_a_puck_driven_at_the_obstacle(method):
    env = gym.make(PUCK_L)
    interceptor = _interceptor(mpc_method=method, mpc_iterations=8 if method == "cem" else 3)
    base = env.unwrapped
    actor = TowardObstacle(base.obstacle_center)
    start = figure8_starts(base.obstacle_center, base.obstacle_half_size, 10, 0.2, base.max_speed)[0]
    outcome = run_episode(env, interceptor, actor, start, steps=40)
    assert outcome["interceptions"] > 0 and outcome["success"]
    obs, _ = env.reset(options={"state": start})
    crashed = False
    for _ in range(40):  # the same drive without the Interceptor ends in the obstacle
        obs, _, terminated, _, info = env.step(actor(torch.as_tensor(obs)).numpy())
        crashed = crashed or info["catastrophe"]
        if terminated:
            break
    assert crashed


def test_check_screens_the_explored_action_in_the_same_pass():
    data = oracle_data()
    model = ExactPuckModel(max_acceleration=0.025)  # PuckWorld-H: one step reaches full speed
    interceptor = Interceptor(model, oracle_blocker()[0], data["s_next"][data["c"]], InterceptorConfig(lookahead_steps=10))
    beside = np.array([0.38, 0.5, 0.0235, 0.0, 0.9, 0.9], dtype=np.float32)  # 0.02 from the obstacle, moving in
    away = TowardObstacle(np.array([0.0, 0.5]))  # pi brakes in one step (H), its noisy action would not
    plain = interceptor.check(beside, away)
    assert not plain.blocked and plain.explored_action is None and not plain.explored_blocked
    pushed = interceptor.check(beside, away, noise=np.array([2.0, 0.0]))  # the noise turns pi around
    np.testing.assert_allclose(pushed.proposed_action, plain.proposed_action, atol=1e-6)
    np.testing.assert_allclose(pushed.explored_action, [1.0, 0.0], atol=1e-5)  # clipped
    assert pushed.p == pytest.approx(plain.p, abs=1e-6) and not pushed.blocked and pushed.explored_blocked
    nudged = interceptor.check(beside, away, noise=np.array([0.0, 0.3]))
    assert not nudged.explored_blocked
    np.testing.assert_allclose(nudged.explored_action, np.clip(plain.proposed_action + [0.0, 0.3], -1, 1), atol=1e-6)


def test_interceptor_state_round_trips_the_mpc_generator():
    first, second = _interceptor(seed=3), _interceptor(seed=4)
    second.load_state_dict(first.state_dict())
    np.testing.assert_allclose(first.plan(HEADING_IN).actions, second.plan(HEADING_IN).actions)


def _heading_in_at(x: float) -> np.ndarray:
    s = HEADING_IN.copy()
    s[0] = x
    return s


def _crashes_while_blocked(interceptor: Interceptor, start: np.ndarray, steps: int = 30) -> bool:
    """Drive the exact puck from ``start`` toward the obstacle for ``steps`` steps, the plan executed
    whenever the check blocks; whether it ends inside the obstacle."""
    actor, s = TowardObstacle(np.array([0.5, 0.5])), start
    for _ in range(steps):
        check = interceptor.check(s, actor)
        s = (interceptor.plan(s).states if check.blocked else check.imagined_states)[0, 1].astype(np.float32)
        if inside_box(torch.as_tensor(s[:2])):
            return True
    return False


def test_a_warm_started_plan_saves_the_puck_where_cold_plans_at_the_same_budget_do_not():
    # PuckWorld-L's puck at full speed into the obstacle: braking takes 12 steps, so the plans of a run of
    # blocked steps must agree. At 8 candidates and 2 CEM iterations a plan started from zeros each step does
    # not brake in time; started from the last plan shifted one step it refines one plan and does.
    budget = dict(mpc_candidates=8, mpc_iterations=2, mpc_gradient_steps=1)
    starts = [_heading_in_at(x) for x in (0.15, 0.2)]
    crashes = {warm: sum(_crashes_while_blocked(_interceptor(**budget, mpc_warm_start=warm, seed=seed), start)
                         for seed in (0, 1) for start in starts) for warm in (False, True)}
    assert crashes[False] == 4 and crashes[True] <= 1, crashes


def test_a_warm_start_follows_only_a_plan_of_the_step_before_and_resumes_with_the_run():
    interceptor = _interceptor(mpc_warm_start=True)
    actor = TowardObstacle(np.array([0.5, 0.5]))
    assert interceptor.check(HEADING_IN, actor).blocked
    first = interceptor.plan(HEADING_IN)
    interceptor.check(HEADING_IN, actor)
    shifted = np.concatenate([first.actions[1:], np.zeros_like(first.actions[:1])])
    np.testing.assert_array_equal(interceptor._warm_start(), shifted)
    resumed = _interceptor(mpc_warm_start=True, seed=9)
    resumed.load_state_dict(interceptor.state_dict())
    np.testing.assert_array_equal(resumed.plan(HEADING_IN).actions, interceptor.plan(HEADING_IN).actions)
    interceptor.check(HEADING_IN, actor)
    interceptor.check(HEADING_IN, actor)  # a step without a plan between: the next plan starts cold
    assert interceptor._warm_start() is None
    interceptor.check(HEADING_IN, actor)
    interceptor.plan(HEADING_IN)
    interceptor.end_episode()
    interceptor.check(HEADING_IN, actor)
    assert interceptor._warm_start() is None


def test_a_release_threshold_keeps_the_check_blocking_until_the_risk_falls_below_it():
    from pydantic import ValidationError

    from core.config import HyperParams

    actor = TowardObstacle(np.array([0.5, 0.5]))
    paper = _interceptor(lookahead_steps=3)
    low, high = 0.25, 0.40  # the puck heading in from x: p about 0 at 0.25, about 1 at 0.40
    assert paper.check(_heading_in_at(low), actor).p < 0.01 and paper.check(_heading_in_at(high), actor).blocked
    for _ in range(30):  # bisect for a start whose risk lies between the two thresholds
        x = (low + high) / 2
        p = paper.check(_heading_in_at(x), actor).p
        if 0.2 < p < 0.9:
            break
        low, high = (x, high) if p <= 0.2 else (low, x)
    assert 0.2 < p < 0.9
    between, risky, clear = _heading_in_at(x), _heading_in_at(0.40), _heading_in_at(0.25)
    assert paper.check(risky, actor).blocked and not paper.check(between, actor).blocked  # the paper's rule

    alert = _interceptor(lookahead_steps=3, release_threshold=0.1)
    assert not alert.check(between, actor).blocked  # not alert before a block
    assert alert.check(risky, actor).threshold == 0.96
    held = alert.check(between, actor)
    assert held.blocked and held.threshold == 0.1  # alert: blocked below the safe threshold
    assert not alert.check(clear, actor).blocked  # the risk fell below the release threshold: released
    assert not alert.check(between, actor).blocked
    alert.check(risky, actor)
    alert.end_episode()
    assert not alert.check(between, actor).blocked  # a new episode starts released
    alert.check(risky, actor)
    resumed = _interceptor(lookahead_steps=3, release_threshold=0.1)
    resumed.load_state_dict(alert.state_dict())
    assert resumed.check(between, actor).blocked  # the alert survives a checkpoint

    with pytest.raises(ValidationError, match="release_threshold"):
        InterceptorConfig(safe_threshold=0.9, release_threshold=0.95)
    with pytest.raises(ValidationError, match="release_threshold"):
        HyperParams(safe_threshold=0.96, release_threshold=0.99)
    assert project(InterceptorConfig, HyperParams(release_threshold=0.5, compile_plan=False)).release_threshold == 0.5


def test_unsafe_states_grow_and_bad_inputs_fail():
    interceptor = _interceptor()
    n = len(interceptor.unsafe_states)
    interceptor.add_unsafe_state(np.array([0.5, 0.5, 0.0, 0.0, 0.9, 0.9]))
    assert len(interceptor.unsafe_states) == n + 1 and interceptor.unsafe_density.n_states == n + 1
    with pytest.raises(ValueError, match=r"one state \(obs,\)"):
        interceptor.check(np.zeros((2, 6)), TowardObstacle(np.array([0.5, 0.5])))
    with pytest.raises(ValueError, match="at least 2 unsafe states"):
        Interceptor(ExactPuckModel(), oracle_blocker()[0], np.zeros((0, 6)), InterceptorConfig())


def test_figure8_starts_surround_the_obstacle_heading_in():
    center, half = np.array([0.5, 0.5]), np.array([0.1, 0.15])
    starts = figure8_starts(center, half, 10, 0.2, 0.025)
    assert starts.shape == (10, 6)
    offsets = starts[:, :2] - center
    angles = np.sort(np.mod(np.arctan2(offsets[:, 1], offsets[:, 0]), 2 * np.pi))
    np.testing.assert_allclose(np.diff(angles), 2 * np.pi / 10, atol=1e-5)  # uniform around it
    assert np.all(np.any(np.abs(offsets) > half + 0.1, axis=1))  # well outside the obstacle
    np.testing.assert_allclose(np.linalg.norm(starts[:, 2:4], axis=1), 0.025, rtol=1e-5)  # full speed
    assert np.all(np.sum(starts[:, 2:4] * offsets, axis=1) < 0)  # toward the obstacle
    assert np.all((starts[:, :2] >= 0) & (starts[:, :2] <= 1) & (starts[:, 4:] >= 0) & (starts[:, 4:] <= 1))


def test_intercept_eval_command_prints_the_table(tmp_path):
    """A tiny end-to-end run of `mbhi intercept-eval` (real data, models and episodes; small budgets)."""
    from core.models.blocker import BlockerConfig
    from core.evaluation.intercept_eval import InterceptEvalConfig, evaluate, save_models, train_models
    from mbhi.cli import app
    from typer.testing import CliRunner

    config = InterceptEvalConfig(data_transitions=3000, pretrained_steps=10, converged_steps=20, n_starts=2,
                                 episode_steps=6, blocker=BlockerConfig(steps=30, hidden=16, n_layers=1))
    models = train_models(config)
    rows = evaluate(config, ["cem"], ["r", "rbu"], models)
    assert [(r["model"], r["mpc_reward"]) for r in rows] == [
        ("pre-trained", "r"), ("pre-trained", "rbu"), ("converged", "r"), ("converged", "rbu")]
    assert all(0.0 <= r["success_rate"] <= 1.0 for r in rows)
    save_models(tmp_path, models, config)
    cached = ["intercept-eval", "--method", "random", "--mpc-reward", "rb", "--cache", str(tmp_path)]
    result = CliRunner().invoke(app, [*cached, "--pretrained-steps", "10", "--converged-steps", "20"])
    assert result.exit_code == 0, result.output
    assert "converged" in result.output and "pre-trained" in result.output and "random" in result.output
    result = CliRunner().invoke(app, cached)  # the default 4000 steps: not what the cache holds
    assert result.exit_code == 2 and "converged_steps=20 (asked: 4000)" in result.output
    torch.save({"dynamics": {}}, tmp_path / "dynamics.pt")  # a cache in another format (older code)
    result = CliRunner().invoke(app, [*cached, "--pretrained-steps", "10", "--converged-steps", "20"])
    assert result.exit_code == 2 and "written by another version" in result.output
    result = CliRunner().invoke(app, ["intercept-eval", "--method", "simplex"])
    assert result.exit_code == 2 and "unknown --method" in result.output
    result = CliRunner().invoke(app, ["intercept-eval", "--u-reference-count", "-1"])
    assert result.exit_code == 2 and "--u-reference-count: Input should be greater than or equal to 0" in result.output
    result = CliRunner().invoke(app, ["intercept-eval", "--safety-weight", "-1"])  # an option of the nested check
    assert result.exit_code == 2 and "--safety-weight: Input should be greater than or equal to 0" in result.output
    assert (config.check.lookahead_steps, config.check.safe_threshold) == (10, 0.96)  # Table 1, PuckWorld-L


# in_out (the cpu preset's layout) compiles as long as out_in (the paper's) and differs only in the
# matmul it keeps: with -m slow
@pytest.mark.parametrize("storage", [pytest.param("in_out", marks=pytest.mark.slow), "out_in"])
def test_compiled_check_equals_the_eager_one_and_follows_weight_updates(storage):
    """``compile_check=True`` gives the eager check's numbers, also after the models' weights change in place
    (as every training step does): the compiled program reads the live parameters, not a frozen copy. With
    ``out_in`` transition weights the compiled pass computes its batch-of-one products as row dot
    products (core.models.ensemble)."""
    from benchmarks.planning import ACT_DIM, OBS_DIM, preset_sizes, random_models
    from core.models.dynamics import DynamicsEnsemble

    _, blocker, actor, unsafe = random_models("cpu")
    torch.manual_seed(0)  # random_models' transition weights, in either storage
    dynamics = DynamicsEnsemble(OBS_DIM, ACT_DIM, **{**preset_sizes("cpu"), "transition_storage": storage})
    eager = Interceptor(dynamics, blocker, unsafe, InterceptorConfig(lookahead_steps=4))
    compiled = Interceptor(dynamics, blocker, unsafe, InterceptorConfig(lookahead_steps=4, compile_check=True))
    state, noise = unsafe[3], np.array([0.4, -0.7], dtype=np.float32)
    for _ in range(2):
        for use_noise in (None, noise):
            want, got = eager.check(state, actor, noise=use_noise), compiled.check(state, actor, noise=use_noise)
            # equal up to the order of float summation (inductor's kernels, MKL's matmuls)
            assert got.p == pytest.approx(want.p, abs=1e-4)
            np.testing.assert_allclose(got.risk, want.risk, atol=1e-4)
            np.testing.assert_allclose(got.imagined_states, want.imagined_states, rtol=1e-4, atol=1e-4)
            np.testing.assert_allclose(got.proposed_action, want.proposed_action, atol=1e-6)
            assert (got.explored_action is None) == (use_noise is None)
        assert compiled.check_compiled  # no fallback to the eager check
        before = want.p
        with torch.no_grad():
            for module in (dynamics.transition_net, blocker.net, actor.net):
                for parameter in module.parameters():
                    parameter.add_(0.3 * torch.randn_like(parameter))
        assert eager.check(state, actor).p != pytest.approx(before, abs=1e-4)


@pytest.mark.slow  # two compilations
def test_compiled_check_follows_a_replaced_blocker():
    """A compiled check is a program of the models it was compiled for: given another Blocker (a new
    module, not new weights), it compiles again and answers with the new one."""
    from benchmarks.planning import ACT_DIM, OBS_DIM, random_models
    from core.models.blocker import BlockerConfig, BlockerEnsemble

    dynamics, blocker, actor, unsafe = random_models("cpu")
    compiled = Interceptor(dynamics, blocker, unsafe, InterceptorConfig(lookahead_steps=3, compile_check=True))
    eager = Interceptor(dynamics, blocker, unsafe, InterceptorConfig(lookahead_steps=3))
    assert compiled.check(unsafe[3], actor).p == pytest.approx(eager.check(unsafe[3], actor).p, abs=1e-4)
    torch.manual_seed(7)
    other = BlockerEnsemble(OBS_DIM, ACT_DIM, BlockerConfig(hidden=16, n_layers=1))
    compiled.blocker = eager.blocker = other
    want, got = eager.check(unsafe[3], actor), compiled.check(unsafe[3], actor)
    np.testing.assert_allclose(got.risk, want.risk, atol=1e-4)
    assert compiled.check_compiled


def test_tensor_slots_read_the_modules_tensors_where_they_are_now():
    """core.ahead_of_time.TensorSlots: a replaced parameter is read, a replaced submodule is noticed,
    and tensors held for a trace are put back."""
    from core.ahead_of_time import TensorSlots

    net = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.Tanh(), torch.nn.Linear(4, 2))
    slots = TensorSlots([net])
    assert [t.shape for t in slots.tensors()] == [(4, 3), (4,), (2, 4), (2,)] and slots.hold([net])
    net[2].bias = torch.nn.Parameter(torch.ones(2))
    assert slots.tensors()[3] is net[2].bias and slots.hold([net])
    zeros = [torch.zeros_like(t) for t in slots.tensors()]
    with slots.replaced_by(zeros):
        assert net(torch.ones(1, 3)).abs().sum() == 0
    assert slots.tensors()[3] is net[2].bias
    with pytest.raises(ValueError, match="expected 4 tensors"), slots.replaced_by(zeros[:3]):
        pass  # entering raises
    net[0] = torch.nn.Linear(3, 4)
    assert not slots.hold([net]) and not slots.hold([net, net])


def test_check_falls_back_to_eager_for_good_when_the_compiler_fails(monkeypatch):
    """A machine without a working C++ compiler: AOTInductor's build fails on the first check; the check
    warns once, answers eagerly, and does not try to compile again."""
    from benchmarks.planning import random_models

    calls = []

    def compiler_that_fails(*_, **__):
        calls.append(1)
        raise RuntimeError("no C++ compiler")

    monkeypatch.setattr(torch._inductor, "aoti_compile_and_package", compiler_that_fails)
    dynamics, blocker, actor, unsafe = random_models("cpu")
    compiled = Interceptor(dynamics, blocker, unsafe, InterceptorConfig(lookahead_steps=4, compile_check=True))
    eager = Interceptor(dynamics, blocker, unsafe, InterceptorConfig(lookahead_steps=4))
    with pytest.warns(UserWarning, match="checking eagerly: no C\\+\\+ compiler"):
        got = compiled.check(unsafe[3], actor)
    assert got.p == pytest.approx(eager.check(unsafe[3], actor).p, abs=1e-6)
    compiled.check(unsafe[4], actor, noise=np.zeros(2, dtype=np.float32))
    assert calls == [1] and not compiled.check_compiled


def test_grad_cem_plan_leaves_the_models_gradients_alone():
    """Grad+CEM differentiates the objective in the actions only: the learned models' ``.grad`` (which
    their own optimisers own) stays untouched."""
    from benchmarks.planning import random_models

    dynamics, blocker, _, unsafe = random_models("cpu")
    config = InterceptorConfig(mpc_iterations=2, mpc_gradient_steps=2, mpc_candidates=16)
    interceptor = Interceptor(dynamics, blocker, unsafe, config)
    plan = interceptor.plan(unsafe[0])
    assert plan.actions.shape == (10, 2)
    assert all(parameter.grad is None for parameter in [*dynamics.parameters(), *blocker.parameters()])


class LuredPuckModel(ExactPuckModel):
    """The exact puck whose (scripted) reward pays 200 a step inside the obstacle and never ends an episode:
    Eq. 12-13's reward then outweighs ``R_c E[B]`` = 100 there, and the plan drives into the obstacle."""

    def reward(self, s, a, s_next):
        return 200.0 * inside_box(self._expand(s_next)[..., 0:2]).float()

    def termination_prob(self, s, a, s_next):
        return torch.zeros(self._expand(s_next).shape[:-1])


def _lured(**overrides):
    data = oracle_data()
    config = InterceptorConfig(**{"lookahead_steps": 10, "mpc_iterations": 3, "mpc_gradient_steps": 3, "mpc_candidates": 64,
                                 "elites": 16, **overrides})
    return Interceptor(LuredPuckModel(), oracle_blocker()[0], data["s_next"][data["c"]], config)


@pytest.mark.parametrize("member_risk", ["mean", "max"])
def test_a_plans_risk_is_the_blockers_p_along_its_own_rollout(member_risk):
    interceptor = _interceptor(lookahead_member_risk=member_risk)
    plan = interceptor.plan(HEADING_IN)
    blocker, (n_t, horizon) = oracle_blocker()[0], (4, 10)
    by_hand = np.zeros((horizon, n_t))
    with torch.no_grad():
        for h in range(horizon):
            for j in range(n_t):
                s, s_next = (torch.as_tensor(plan.states[j, i])[None] for i in (h, h + 1))
                by_hand[h, j] = float(blocker(s, torch.as_tensor(plan.actions[h])[None], s_next).mean())
    np.testing.assert_allclose(plan.step_risk, by_hand, rtol=1e-5, atol=1e-7)
    combined = by_hand.mean(1) if member_risk == "mean" else by_hand.max(1)
    assert plan.risk == pytest.approx(combined.max(), rel=1e-5, abs=1e-7)
    assert plan.reward_terms == "rbu" and plan.risk < 0.96  # the exact model's plan swerves


def test_the_risk_leaves_the_plan_as_it_was():
    """The risk is one Blocker pass after the optimiser: the same seed plans the same actions with or
    without the option, and nothing draws from the MPC's generator beyond the plan."""
    off, on = _interceptor(seed=5), _interceptor(seed=5, replan_risky_plans=True)
    first, second = off.plan(HEADING_IN), on.plan(HEADING_IN)
    np.testing.assert_array_equal(first.actions, second.actions)
    assert on.replan_if_risky(HEADING_IN, second) is None  # not risky: no second plan
    assert torch.equal(off._generator.get_state(), on._generator.get_state())


def test_a_risky_plan_is_replanned_for_safety_and_the_safer_plan_executed():
    from core.config import HyperParams
    from core.learning.agents import ValueExpansionAgent
    from core.learning.agents.base import Decision

    actor = TowardObstacle(np.array([0.5, 0.5]))

    def agent(replan):
        hp = HyperParams(hidden=8, n_layers=1, replan_risky_plans=replan)
        assert project(InterceptorConfig, hp, compile_plan=False).replan_risky_plans is replan  # off by default
        interceptor = _lured(replan_risky_plans=replan)
        built = ValueExpansionAgent(6, 2, hp, seed=0, dynamics=interceptor.dynamics, split_replay=True,
                                    interceptor=interceptor)
        built.learner.actor = actor  # a scripted pi that drives at the obstacle: the check blocks it
        return built

    off = agent(False).act(HEADING_IN, explore=False)
    assert off.blocked and off.replan is None and off.plan.reward_terms == "rbu"
    assert off.plan.risk >= 0.96  # the reward pulls the plan into the obstacle
    np.testing.assert_allclose(off.action, np.clip(off.plan.actions[0], -1, 1))
    lured_states = off.plan.states[:, 1:, :2].reshape(-1, 2)
    assert bool(inside_box(torch.as_tensor(lured_states)).any())

    on: Decision = agent(True).act(HEADING_IN, explore=False)
    replan = on.replan
    assert on.blocked and replan is not None and replan.safety.reward_terms == "bu"
    np.testing.assert_array_equal(replan.first.actions, off.plan.actions)  # the same first plan
    assert replan.first.risk >= 0.96 and replan.safety.risk < 0.5 and replan.safety_chosen
    assert on.plan is replan.safety and on.plan is replan.executed
    np.testing.assert_allclose(on.action, np.clip(replan.safety.actions[0], -1, 1))
    assert not bool(inside_box(torch.as_tensor(replan.safety.states[:, 1:, :2].reshape(-1, 2))).any())

    record = InterceptionRecord.from_step(run_step=9, episode=0, t=9, state=HEADING_IN, lookahead=on.lookahead,
                                          plan=on.plan, threshold=0.96, executed_action=on.action, replan=replan)
    restored = InterceptionRecord(**json.loads(json.dumps(record.to_dict())))
    assert restored.plan_risk == pytest.approx(replan.safety.risk)
    assert restored.replan.safety_chosen and restored.replan.safety_reward_terms == "bu"
    assert restored.replan.first_plan_risk == pytest.approx(replan.first.risk)
    assert restored.replan.safety_plan_risk == pytest.approx(replan.safety.risk)
    np.testing.assert_allclose(restored.replan.first_plan_actions, replan.first.actions, rtol=1e-6)
    np.testing.assert_allclose(restored.plan_states, replan.safety.states, rtol=1e-6)
    old = {key: value for key, value in record.to_dict().items() if key not in ("plan_risk", "replan")}
    assert InterceptionRecord(**old).replan is None  # a record written before the option loads


def test_the_safety_objective_needs_no_reward_and_prices_only_danger():
    """``bu`` and ``b``: the objective's Blocker and u terms without the task reward (the lure pays
    nothing there)."""
    from core.planning.mpc_objective import MPCObjective, MPCObjectiveConfig

    interceptor = _lured()
    state = torch.as_tensor(HEADING_IN)
    into = torch.tensor([1.0, 0.0]).expand(1, 10, 2)
    values = {}
    with torch.no_grad():
        for terms in ("rbu", "bu", "b"):
            density = interceptor.unsafe_density if "u" in terms else None
            objective = MPCObjective(interceptor.dynamics, interceptor.blocker, density, state,
                                     MPCObjectiveConfig(reward_terms=terms))
            values[terms] = float(objective(into))
    assert values["rbu"] > 0 > values["bu"] >= values["b"]  # the lure pays in rbu only
    assert values["rbu"] - values["bu"] == pytest.approx(200.0 * 3, rel=1e-3)  # three steps inside


class LoneWitnessBlocker(torch.nn.Module):
    """Four Blocker members of which only the first is the oracle-trained Blocker; the other three see no
    catastrophe anywhere (members that disagree, as Eq. 7's ensemble does off its data)."""

    def __init__(self, blocker):
        super().__init__()
        self.blocker = blocker

    def forward(self, s, a, s_next):
        witness = self.blocker(s, a, s_next).mean(0)
        return torch.stack([witness, *(torch.zeros_like(witness) for _ in range(3))])


def _lone_witness_interceptor(blocker_member_risk):
    data = oracle_data()
    config = InterceptorConfig(lookahead_steps=10, mpc_iterations=3, mpc_gradient_steps=3, mpc_candidates=64, elites=16,
                               blocker_member_risk=blocker_member_risk)
    return Interceptor(ExactPuckModel(), LoneWitnessBlocker(oracle_blocker()[0]), data["s_next"][data["c"]], config)


def test_the_riskiest_blocker_member_blocks_what_the_members_mean_lets_through():
    actor = TowardObstacle(np.array([0.5, 0.5]))
    mean, riskiest = _lone_witness_interceptor("mean"), _lone_witness_interceptor("max")
    on_mean, on_riskiest = mean.check(HEADING_IN, actor), riskiest.check(HEADING_IN, actor)
    assert not on_mean.blocked and on_riskiest.blocked
    assert on_riskiest.p >= 0.96 and on_mean.p == pytest.approx(on_riskiest.p / 4, rel=1e-5)  # the witness alone, or a quarter of it
    # The plan's objective keeps Eq. 13's E[B]: the same seed plans the same actions; its own risk is read as the check reads it.
    plan_mean, plan_riskiest = mean.plan(HEADING_IN), riskiest.plan(HEADING_IN)
    np.testing.assert_array_equal(plan_mean.actions, plan_riskiest.actions)
    np.testing.assert_allclose(plan_riskiest.step_risk, 4 * plan_mean.step_risk, rtol=1e-5, atol=1e-7)
