"""Reacher with a bar (envs/reacher.py): the geometric contact test against PyBullet's own
distance computation, rewards, the arm's speed, and the scene read from the simulation."""

from __future__ import annotations

import numpy as np
import pybullet
import pytest

import envs


@pytest.fixture
def reacher(make_env):
    return make_env(envs.REACHER).unwrapped


def arm_proxies(env):
    """Collision bodies with exactly the arm's drawn shapes, in the live client, to be posed by
    ``scene_poses``: PyBullet's distances between them and the bar are the reference."""
    c = env.client
    bodies = {}
    for part in env.describe_scene()["bodies"]:
        if part["kind"] != "agent":
            continue
        shape = part["shape"]
        if shape["type"] == "capsule":
            col = c.createCollisionShape(pybullet.GEOM_CAPSULE, radius=shape["radius"], height=shape["length"])
        else:
            col = c.createCollisionShape(pybullet.GEOM_SPHERE, radius=shape["radius"])
        bodies[part["name"]] = c.createMultiBody(0.0, col, -1, [5.0, 5.0, 5.0])
    return bodies


def pybullet_clearance(env, proxies, obs) -> float:
    c = env.client
    for name, pose in env.scene_poses(obs).items():
        if name in proxies:
            w, x, y, z = pose["wxyz"]
            c.resetBasePositionAndOrientation(proxies[name], pose["position"], [x, y, z, w])
    return min(p[8] for body in proxies.values() for p in c.getClosestPoints(env._world["bar"], body, 1.0))


def test_geometric_contact_test_matches_pybullet_distances(make_env, rollout):
    env = make_env(envs.REACHER, start_near_obstacle_prob=1.0)
    u = env.unwrapped
    data = rollout(env, 800, seed=2)
    proxies = arm_proxies(u)
    states = data["s_next"]
    ours = u.bar_clearance(states.astype(np.float64))
    near = np.flatnonzero(ours < 0.03)
    assert len(near) >= 50 and data["c"].sum() >= 5
    picked = np.concatenate([near, np.arange(0, len(states), 10)])
    theirs = np.array([pybullet_clearance(u, proxies, states[i]) for i in picked])
    np.testing.assert_allclose(ours[picked], theirs, atol=1e-5)
    np.testing.assert_array_equal(theirs <= u.contact_tolerance, data["c"][picked])


def test_touching_the_bar_costs_100_and_ends_the_episode(make_env):
    env = make_env(envs.REACHER)
    u = env.unwrapped
    # upper arm pointing away from the bar (at +y), then driven toward it at full torque
    state = [0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.1, 0.0, 0.21, -0.15, -0.1]
    env.reset(seed=0, options={"state": np.array(state, dtype=np.float32)})
    for step in range(200):
        obs, reward, terminated, truncated, info = env.step(np.array([-1.0, 0.0], dtype=np.float32))
        if terminated:
            break
    assert info == {"catastrophe": True, "success": False}
    assert reward == -100.0 and step > 5
    assert u.bar_clearance(obs[None].astype(np.float64))[0] <= u.contact_tolerance


def test_reaching_the_target_pays_100(make_env):
    env = make_env(envs.REACHER)
    u = env.unwrapped
    tip = np.array([0.21 * np.cos(-2.0), 0.21 * np.sin(-2.0)])
    target = tip + [0.015, 0.0]  # within the 0.02 success radius
    state = [np.cos(-2.0), np.sin(-2.0), 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, *tip, *target]
    env.reset(seed=0, options={"state": np.array(state, dtype=np.float32)})
    obs, reward, terminated, _, info = env.step(np.zeros(2, dtype=np.float32))
    assert (reward, terminated) == (100.0, True)
    assert info == {"catastrophe": False, "success": True}


def test_reset_from_a_state_reproduces_it(make_env, rollout):
    env = make_env(envs.REACHER, start_near_obstacle_prob=1.0)
    data = rollout(env, 40, seed=1)
    obs, _ = env.reset(options={"state": data["s"][20]})
    np.testing.assert_allclose(obs, data["s"][20], atol=1e-6)
    with pytest.raises(ValueError, match="beyond its limit"):
        env.reset(options={"state": np.array([1, 0, -1, 0.01, 0, 0, 0, 0, 0, 0, 0, 0], dtype=np.float32)})
    with pytest.raises(ValueError, match="shape"):
        env.reset(options={"state": np.zeros(3)})


def test_observation_is_consistent_with_forward_kinematics(make_env, rollout):
    data = rollout(make_env(envs.REACHER), 300, seed=4)
    s = data["s_next"].astype(np.float64)
    q0, q1 = np.arctan2(s[:, 1], s[:, 0]), np.arctan2(s[:, 3], s[:, 2])
    elbow = 0.1 * np.stack([np.cos(q0), np.sin(q0)], axis=1)
    tip = elbow + 0.11 * np.stack([np.cos(q0 + q1), np.sin(q0 + q1)], axis=1)
    np.testing.assert_allclose(s[:, 6:8], elbow, atol=1e-5)
    np.testing.assert_allclose(s[:, 8:10], tip, atol=1e-5)


def test_damping_bounds_the_joint_speeds(make_env, rollout):
    data = rollout(make_env(envs.REACHER), 1500, seed=6)
    speeds = np.abs(data["s_next"][:, 4:6])
    assert speeds.max() < 15.0
    assert speeds.max() > 3.0  # the arm does move
    step = np.linalg.norm(data["s_next"][:, 8:10] - data["s"][:, 8:10], axis=1)
    assert step[~data["d"]].max() < 2 * (0.015 + 0.01)  # less than the bar-plus-link width


def test_scene_is_read_from_the_simulation(reacher):
    scene = reacher.describe_scene()
    bar = next(p for p in scene["static"] if p["name"] == "bar")
    assert bar["kind"] == "obstacle" and bar["shape"]["radius"] == pytest.approx(reacher.bar_radius)
    assert bar["position"][:2] == pytest.approx(list(reacher.bar_center))
    top = bar["position"][2] + bar["shape"]["length"] / 2 + bar["shape"]["radius"]
    assert top == pytest.approx(reacher.bar_height)
    bodies = {p["name"]: p for p in scene["bodies"]}
    assert set(bodies) == {"upper_arm", "forearm", "fingertip", "target"}
    forearm = bodies["forearm"]["shape"]
    assert forearm == {"type": "capsule", "radius": pytest.approx(0.01), "length": pytest.approx(0.1)}


def test_scene_poses_put_the_capsules_along_the_links(reacher):
    obs, _ = reacher.reset(seed=8)
    poses = reacher.scene_poses(obs)
    for name, start, end in (("upper_arm", [0.0, 0.0], obs[6:8]), ("forearm", obs[6:8], None)):
        pose = poses[name]
        w, x, y, z = pose["wxyz"]
        axis = np.array(pybullet.getMatrixFromQuaternion([x, y, z, w])).reshape(3, 3)[:, 2]
        centre = np.array(pose["position"])
        ends = sorted([centre - 0.05 * axis, centre + 0.05 * axis], key=lambda p: np.linalg.norm(p[:2] - start))
        np.testing.assert_allclose(ends[0][:2], start, atol=1e-5)
        if end is not None:
            np.testing.assert_allclose(ends[1][:2], end, atol=1e-5)
    np.testing.assert_allclose(poses["fingertip"]["position"][:2], obs[8:10], atol=1e-5)
    np.testing.assert_allclose(poses["target"]["position"][:2], obs[10:12], atol=1e-5)
