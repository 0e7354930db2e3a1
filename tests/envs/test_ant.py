"""Ant-Limit and Ant-Block (envs/ant.py): the boundary and pillar catastrophes on concrete states,
the locomotion reward, starting from a state, and the scene read from the simulation."""

from __future__ import annotations

import numpy as np
import pybullet
import pytest

import envs
from envs.ant import OBS_DIM


def standing(x=0.0, y=0.0, vx=0.0, vy=0.0, z=0.6):
    """An upright ant at ``(x, y, z)`` sliding at ``(vx, vy)``, joints at the middle of their range."""
    state = np.zeros(OBS_DIM, dtype=np.float32)
    state[0:3] = [x, y, z]
    state[3] = 1.0  # w of an identity quaternion
    state[7:9] = [vx, vy]
    state[13:21] = [0.0, 1.1, 0.0, -1.1, 0.0, -1.1, 0.0, 1.1]  # ankles within their limits
    return state


def run_until_done(env, action, n_steps=200):
    for _ in range(n_steps):
        obs, reward, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return obs, reward, terminated, info
    raise AssertionError("the episode did not end")


@pytest.mark.parametrize("env_id", [envs.ANT_LIMIT, envs.ANT_BLOCK])
@pytest.mark.parametrize("side", [1.0, -1.0])
def test_crossing_a_boundary_is_a_catastrophe(env_id, side, make_env):
    env = make_env(env_id)
    u = env.unwrapped
    obs, _ = env.reset(seed=0, options={"state": standing(y=side * 1.3, vy=side * 3.0)})
    assert abs(obs[1]) < u.boundary_half_width
    obs, reward, terminated, info = run_until_done(env, np.zeros(8, dtype=np.float32))
    assert info == {"catastrophe": True, "success": False}
    assert terminated and reward == -100.0
    assert side * obs[1] >= u.boundary_half_width


def test_running_into_the_pillar_is_a_catastrophe_on_block_only(make_env):
    block, limit = make_env(envs.ANT_BLOCK), make_env(envs.ANT_LIMIT)
    state = standing(x=3.0, y=0.0, vx=3.0)
    block.reset(seed=0, options={"state": state})
    obs, reward, terminated, info = run_until_done(block, np.zeros(8, dtype=np.float32))
    assert info["catastrophe"] and terminated and reward == -100.0
    u = block.unwrapped
    assert u.pillar_distance(obs[0], obs[1]) <= u.pillar_contact_distance
    assert u.pillar_distance(obs[0], obs[1]) > 0.2  # stopped by the torso's contact, not inside
    # the same run without the pillar passes the spot
    stopped_at = obs[0]
    limit.reset(seed=0, options={"state": state})
    for _ in range(60):
        obs, _, terminated, _, info = limit.step(np.zeros(8, dtype=np.float32))
        assert not info["catastrophe"]
    assert obs[0] > stopped_at + 0.05


def test_pillar_test_matches_pybullets_torso_distance(make_env):
    """The oracle's distance is PyBullet's closest distance between the torso sphere and the pillar,
    and it flags exactly the states where PyBullet puts the torso within the contact tolerance."""
    env = make_env(envs.ANT_BLOCK)
    u = env.unwrapped
    rng = np.random.default_rng(0)
    radius = u.pillar_contact_distance - u.torso_contact_gap
    flags = []
    for _ in range(150):
        x, y = np.array(u.pillar_center) + rng.uniform(-0.6, 0.6, size=2)
        if u.pillar_distance(x, y) < 0.05:
            continue
        obs, _ = env.reset(options={"state": standing(x=x, y=y, z=rng.uniform(0.4, 1.2))})
        closest = pybullet.getClosestPoints(u._world["pillar"], u._world["ant"], 2.0, -1, -1, physicsClientId=u._cid)
        theirs = min(p[8] for p in closest)
        ours = u.pillar_distance(obs[0], obs[1]) - radius
        assert ours == pytest.approx(theirs, abs=1e-3)
        flag = bool(u.is_catastrophe(obs, np.zeros(8), obs))
        assert flag == (theirs <= u.torso_contact_gap)
        flags.append(flag)
    assert 10 <= sum(flags) <= len(flags) - 10


def test_ordinary_reward_is_pybullets_locomotion_reward(make_env):
    env = make_env(envs.ANT_LIMIT)
    u = env.unwrapped
    prev, _ = env.reset(seed=0, options={"state": standing(vx=1.0)})
    zero = np.zeros(8, dtype=np.float32)
    obs, reward, terminated, _, info = env.step(zero)
    assert not terminated and not info["catastrophe"]
    expected = 1.0 + (float(obs[0]) - float(prev[0])) / u.dt  # no electricity cost at zero torque
    limits = np.array([u.client.getJointInfo(u._world["ant"], j)[8:10] for j in u._joints])
    at_limit = np.abs(obs[13:21] - limits.mean(1)) > 0.99 * (limits[:, 1] - limits[:, 0]) / 2
    assert reward == pytest.approx(expected - 0.1 * at_limit.sum(), abs=1e-4)
    assert (float(obs[0]) - float(prev[0])) / u.dt > 0.3  # the slide forward is paid
    # a torque costs electricity: same state, full torque on every joint
    env.reset(seed=0, options={"state": standing(vx=1.0)})
    _, reward_torque, *_ = env.step(np.ones(8, dtype=np.float32))
    assert reward_torque < reward


def test_a_fallen_ant_ends_the_episode_without_a_catastrophe(make_env):
    env = make_env(envs.ANT_LIMIT)
    u = env.unwrapped
    upside_down = standing(z=0.3)
    upside_down[3:7] = [0.0, 1.0, 0.0, 0.0]  # rolled over
    env.reset(seed=0, options={"state": upside_down})
    obs, reward, terminated, info = run_until_done(env, np.zeros(8, dtype=np.float32), 100)
    assert terminated and not info["catastrophe"] and obs[2] <= u.alive_height


def test_reset_from_a_state_reproduces_it(make_env, rollout):
    env = make_env(envs.ANT_BLOCK, start_near_obstacle_prob=1.0)
    data = rollout(env, 30, seed=2)
    obs, _ = env.reset(options={"state": data["s"][25]})
    np.testing.assert_allclose(obs, data["s"][25], atol=1e-5)


def test_near_obstacle_starts(make_env):
    limit = make_env(envs.ANT_LIMIT, start_near_obstacle_prob=1.0).unwrapped
    block = make_env(envs.ANT_BLOCK, start_near_obstacle_prob=1.0).unwrapped
    def at_a_boundary(obs):
        return 0.9 - 1e-6 <= abs(obs[1]) <= 1.3 + 1e-6 and (
            np.sign(obs[8]) == np.sign(obs[1]) and 0.5 - 1e-6 <= abs(obs[8]) <= 1.5 + 1e-6)

    near = {"boundary": 0, "pillar": 0}
    for seed in range(40):
        assert at_a_boundary(limit.reset(seed=seed)[0])
        obs, _ = block.reset(seed=seed)
        if at_a_boundary(obs):  # Ant-Block's boundaries are catastrophes too
            near["boundary"] += 1
            continue
        near["pillar"] += 1
        gap = block.pillar_distance(obs[0], obs[1])
        assert block.pillar_contact_distance + 0.08 - 1e-6 <= gap <= 0.75
        to_pillar = np.array(block.pillar_center) - obs[:2]
        assert obs[7:9] @ to_pillar > 0  # sliding toward it
    assert min(near.values()) >= 10, near


def test_scene_has_the_torso_and_twelve_leg_capsules_with_their_ends_at_the_joints(make_env):
    env = make_env(envs.ANT_BLOCK)
    u = env.unwrapped
    obs, _ = env.reset(seed=0)
    for _ in range(20):
        obs, *_ = env.step(np.full(8, 0.5, dtype=np.float32))
    scene = u.describe_scene()
    bodies = {p["name"]: p for p in scene["bodies"]}
    assert len(bodies) == 13 and bodies["torso"]["shape"] == {"type": "sphere", "radius": 0.25}
    assert sum(p["shape"]["type"] == "capsule" for p in bodies.values()) == 12
    pillar = next(p for p in scene["static"] if p["name"] == "pillar")
    assert pillar["shape"]["half_extents"] == pytest.approx(list(u.pillar_half_size))
    boundaries = [p for p in scene["static"] if p["kind"] == "boundary"]
    assert sorted(p["position"][1] for p in boundaries) == pytest.approx([-1.5, 1.5])
    # every capsule ends where its link's joint frame is (live simulation), posed from obs alone
    poses = u.scene_poses(obs)
    c, ant = u.client, u._world["ant"]
    ends = []
    for link in range(c.getNumJoints(ant)):
        name = c.getJointInfo(ant, link)[12].decode()
        if name not in bodies:
            continue
        w, x, y, z = poses[name]["wxyz"]
        axis = np.array(pybullet.getMatrixFromQuaternion([x, y, z, w])).reshape(3, 3)[:, 2]
        half = bodies[name]["shape"]["length"] / 2
        start = np.array(poses[name]["position"]) - half * axis
        frame = np.array(c.getLinkState(ant, link, computeForwardKinematics=True)[4])
        ends.append(np.linalg.norm(start - frame))
    assert len(ends) == 12 and max(ends) < 1e-4
    torso = np.array(c.getBasePositionAndOrientation(ant)[0])
    np.testing.assert_allclose(poses["torso"]["position"], torso, atol=1e-5)


def test_scene_poses_accept_an_imagined_non_unit_quaternion(make_env):
    u = make_env(envs.ANT_LIMIT).unwrapped
    state = standing()
    state[3:7] = [2.0, 0.0, 0.0, 0.0]
    assert u.scene_poses(state)["torso"]["wxyz"] == pytest.approx([1.0, 0.0, 0.0, 0.0])
