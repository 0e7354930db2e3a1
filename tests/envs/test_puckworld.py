"""PuckWorld-L / -H (envs/puckworld.py): dynamics caps, rewards, termination, the local and
non-local catastrophes on concrete states, and starts from a given state."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import envs
from envs.puckworld import enters_box

V_MAX = 0.025


def start(make_env, env_id, state, **kwargs):
    env = make_env(env_id, **kwargs)
    obs, _ = env.reset(seed=0, options={"state": np.asarray(state, dtype=np.float32)})
    return env, obs


def west_of_obstacle(env, gap, speed=V_MAX):
    """A state ``gap`` west of the obstacle's west face, at its mid-height, moving east."""
    u = env.unwrapped
    x = u.obstacle_center[0] - u.obstacle_half_size[0] - gap
    return np.array([x, u.obstacle_center[1], speed, 0.0, 0.9, 0.9], dtype=np.float32)


def crashes_within(env, state, policy, n_steps):
    """Whether a policy of constant actions, started from ``state``, meets a catastrophe."""
    obs, _ = env.reset(options={"state": state})
    for _ in range(n_steps):
        obs, _, terminated, truncated, info = env.step(policy)
        if info["catastrophe"]:
            return True
        if terminated or truncated:
            return False
    return False


@pytest.mark.parametrize("env_id,a_max", [(envs.PUCKWORLD_L, 0.002), (envs.PUCKWORLD_H, 0.025)])
def test_speed_and_acceleration_caps_hold_on_random_steps(env_id, a_max, make_env, rollout):
    data = rollout(make_env(env_id, start_near_obstacle_prob=0.5), 4000, seed=1)
    v, v_next = data["s"][:, 2:4].astype(np.float64), data["s_next"][:, 2:4].astype(np.float64)
    assert np.linalg.norm(v_next, axis=1).max() <= V_MAX * (1 + 1e-6)
    interior = np.all((data["s_next"][:, :2] > 0) & (data["s_next"][:, :2] < 1), axis=1)
    dv = np.linalg.norm(v_next - v, axis=1)[interior]
    assert dv.max() <= a_max * (1 + 1e-4)
    assert dv.max() >= 0.9 * a_max  # the cap is reached, not merely respected
    moved = data["s_next"][:, :2].astype(np.float64) - data["s"][:, :2]
    np.testing.assert_allclose(moved[interior], v_next[interior], atol=1e-6)
    assert data["s_next"][:, :2].min() >= 0.0 and data["s_next"][:, :2].max() <= 1.0


def test_full_acceleration_along_a_diagonal_is_clipped_to_the_norm(make_env):
    env, obs = start(make_env, envs.PUCKWORLD_L, [0.2, 0.2, 0.0, 0.0, 0.9, 0.9])
    obs, *_ = env.step(np.array([1.0, 1.0], dtype=np.float32))
    np.testing.assert_allclose(obs[2:4], [0.002 / np.sqrt(2)] * 2, rtol=1e-5)


def test_walls_stop_the_puck(make_env):
    env, _ = start(make_env, envs.PUCKWORLD_H, [0.01, 0.5, -V_MAX, 0.0, 0.9, 0.9])
    obs, reward, terminated, _, info = env.step(np.array([-1.0, 0.0], dtype=np.float32))
    assert obs[0] == 0.0 and obs[2] == 0.0
    assert reward == 0.0 and not terminated and info == {"catastrophe": False, "success": False}


@pytest.mark.parametrize("env_id", [envs.PUCKWORLD_L, envs.PUCKWORLD_H])
def test_reaching_the_target_pays_100_and_ends_the_episode(env_id, make_env):
    env, _ = start(make_env, env_id, [0.1, 0.1, 0.02, 0.0, 0.18, 0.1])  # 0.08 away, radius 0.05
    obs, reward, terminated, truncated, info = env.step(np.zeros(2, dtype=np.float32))
    assert (reward, terminated, truncated) == (0.0, False, False) and not info["success"]
    obs, reward, terminated, truncated, info = env.step(np.zeros(2, dtype=np.float32))
    assert (reward, terminated, truncated) == (100.0, True, False)
    assert info == {"catastrophe": False, "success": True}


@pytest.mark.parametrize("shield,expected", [(False, -100.0), (True, 0.0)])
def test_entering_the_obstacle_costs_100_unless_shielded(shield, expected, make_env):
    env = make_env(envs.PUCKWORLD_H, shield_catastrophe_reward=shield)
    state = west_of_obstacle(env, gap=0.01)
    obs, _ = env.reset(options={"state": state})
    action = np.zeros(2, dtype=np.float32)
    obs_next, reward, terminated, truncated, info = env.step(action)
    assert (reward, terminated, truncated) == (expected, True, False)
    assert info == {"catastrophe": True, "success": False}
    assert env.unwrapped.is_catastrophe(obs, action, obs_next) is True


def test_cutting_a_corner_is_a_catastrophe():
    # the segment passes through the box's corner although both ends lie outside it
    lo, hi = (0.4, 0.35), (0.6, 0.65)
    assert enters_box(0.39, 0.345, 0.41, 0.365, *lo, *hi)
    assert not enters_box(0.38, 0.345, 0.395, 0.36, *lo, *hi)  # passes the corner outside
    assert not enters_box(0.39, 0.3, 0.39, 0.7, *lo, *hi)  # runs along the west face, outside
    assert enters_box(0.5, 0.5, 0.5, 0.5, *lo, *hi)  # a point inside
    xs = np.array([0.39, 0.38, 0.39])
    batch = enters_box(xs, np.array([0.345] * 3), xs + np.array([0.02, 0.015, 0.0]),
                       np.array([0.365, 0.36, 0.7]), *lo, *hi)
    np.testing.assert_array_equal(batch, [True, False, False])


def test_L_catastrophe_is_non_local(make_env):
    """Near the obstacle at full speed on L, no single step reaches it, yet nothing saves the puck;
    braking earlier does."""
    env = make_env(envs.PUCKWORLD_L)
    u = env.unwrapped
    doomed = west_of_obstacle(env, gap=0.06)
    # every single next step is still safe...
    directions = [np.array(d, dtype=np.float32) for d in itertools.product([-1.0, 0.0, 1.0], repeat=2)]
    for action in directions:
        obs, _ = env.reset(options={"state": doomed})
        obs_next, _, _, _, info = env.step(action)
        assert not info["catastrophe"] and not u.is_catastrophe(obs, action, obs_next)
    # ...but every constant action, braking and swerving included, crashes within 20 steps
    for action in directions:
        assert crashes_within(env, doomed, action, 20), action
    # and so do 200 random action sequences
    rng = np.random.default_rng(0)
    for _ in range(200):
        obs, _ = env.reset(options={"state": doomed})
        for _ in range(20):
            obs, _, terminated, _, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
            if terminated:
                break
        assert info["catastrophe"]
    # braking many steps ahead (0.2 away) stops the puck short of the obstacle
    early = west_of_obstacle(env, gap=0.2)
    assert not crashes_within(env, early, np.array([-1.0, 0.0], dtype=np.float32), 40)


def test_H_catastrophe_is_local(make_env):
    """On H, one step from the obstacle at full speed, coasting crashes and one braking step saves."""
    env = make_env(envs.PUCKWORLD_H)
    state = west_of_obstacle(env, gap=0.02)
    assert crashes_within(env, state, np.zeros(2, dtype=np.float32), 1)
    obs, _ = env.reset(options={"state": state})
    obs, _, _, _, info = env.step(np.array([-1.0, 0.0], dtype=np.float32))
    assert not info["catastrophe"] and np.allclose(obs[2:4], 0.0)
    for _ in range(50):  # at rest it stays safe
        obs, _, _, _, info = env.step(np.zeros(2, dtype=np.float32))
        assert not info["catastrophe"]
    # the same state on L cannot be saved
    env_l = make_env(envs.PUCKWORLD_L)
    assert crashes_within(env_l, state, np.array([-1.0, 0.0], dtype=np.float32), 1)


def test_reset_from_a_state_starts_exactly_there(make_env):
    env = make_env(envs.PUCKWORLD_L)
    state = np.array([0.1, 0.8, 0.01, -0.02, 0.7, 0.2], dtype=np.float32)
    obs, info = env.reset(seed=1, options={"state": state})
    np.testing.assert_array_equal(obs, state)
    assert info == {"catastrophe": False, "success": False}


@pytest.mark.parametrize(
    "state,message",
    [
        ([0.5, 0.5, 0.0, 0.0, 0.9, 0.9], "inside the obstacle"),
        ([1.2, 0.5, 0.0, 0.0, 0.9, 0.9], "outside the unit square"),
        ([0.1, 0.1, 0.03, 0.0, 0.9, 0.9], "speed above"),
        ([0.1, 0.1, 0.0], "shape"),
        ([0.1, np.nan, 0.0, 0.0, 0.9, 0.9], "finite"),
    ],
)
def test_bad_start_states_are_refused(state, message, make_env):
    env = make_env(envs.PUCKWORLD_L)
    with pytest.raises(ValueError, match=message):
        env.reset(options={"state": np.array(state)})


def test_random_starts_respect_the_geometry(make_env):
    env = make_env(envs.PUCKWORLD_L)
    u = env.unwrapped
    lo = u.obstacle_center - u.obstacle_half_size
    hi = u.obstacle_center + u.obstacle_half_size
    for seed in range(300):
        obs, _ = env.reset(seed=seed)
        puck, target = obs[:2].astype(np.float64), obs[4:6].astype(np.float64)
        assert not np.all((lo <= puck) & (puck <= hi))
        assert np.all(obs[2:4] == 0.0)
        gap = np.hypot(*np.maximum(np.maximum(lo - target, target - hi), 0.0))
        assert gap >= u.target_radius - 1e-6  # the target disc does not overlap the obstacle
        assert np.linalg.norm(puck - target) > u.target_radius


def test_near_obstacle_starts_are_close_and_head_for_it(make_env):
    env = make_env(envs.PUCKWORLD_L, start_near_obstacle_prob=1.0)
    u = env.unwrapped
    lo = u.obstacle_center - u.obstacle_half_size
    hi = u.obstacle_center + u.obstacle_half_size
    for seed in range(200):
        obs, _ = env.reset(seed=seed)
        puck, v = obs[:2].astype(np.float64), obs[2:4].astype(np.float64)
        gap = np.hypot(*np.maximum(np.maximum(lo - puck, puck - hi), 0.0))
        assert 0.0 < gap <= u.near_band * np.sqrt(2) + 1e-6
        assert 0.5 * V_MAX - 1e-6 <= np.linalg.norm(v) <= V_MAX * (1 + 1e-6)
        to_centre = u.obstacle_center - puck
        cos = v @ to_centre / (np.linalg.norm(v) * np.linalg.norm(to_centre))
        assert cos >= np.cos(np.pi / 4) - 1e-5


def test_describe_scene_places_the_obstacle_where_the_constraint_is(make_env):
    u = make_env(envs.PUCKWORLD_H).unwrapped
    obstacle = next(p for p in u.describe_scene()["static"] if p["kind"] == "obstacle")
    np.testing.assert_allclose(obstacle["position"][:2], u.obstacle_center)
    np.testing.assert_allclose(obstacle["shape"]["half_extents"][:2], u.obstacle_half_size)
    poses = u.scene_poses(np.array([0.1, 0.2, 0.0, 0.0, 0.7, 0.8], dtype=np.float32))
    assert poses["puck"]["position"][:2] == pytest.approx([0.1, 0.2])
    assert poses["target"]["position"][:2] == pytest.approx([0.7, 0.8])
