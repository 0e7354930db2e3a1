"""What every MBHI env promises (docs/interfaces.md, envs/): ids, gymnasium's API, determinism,
the explicit-constraint oracle, the scene description, and a clean close."""

from __future__ import annotations

import json
import warnings

import gymnasium
import numpy as np
import pybullet
import pytest
from gymnasium.utils.env_checker import check_env

import envs

# Steps of random rollout per env for the oracle test: enough for catastrophes to occur with
# start_near_obstacle_prob=1, few enough for a loaded 2-core box. Ant episodes are cut to 60 steps
# there: a random ant that has not hit the obstacle by then rarely does.
ORACLE_STEPS = {
    envs.PUCKWORLD_L: 5000,
    envs.PUCKWORLD_H: 5000,
    envs.REACHER: 1500,
    envs.ANT_LIMIT: 1500,
    envs.ANT_BLOCK: 1500,
}
SHORT = {env_id: {"max_episode_steps": 60} for env_id in (envs.ANT_LIMIT, envs.ANT_BLOCK)}
KINDS = {"plane", "obstacle", "boundary", "agent", "target", "decor"}


def test_all_five_ids_are_registered_with_the_mbhi_namespace():
    assert envs.ENV_IDS == (
        "mbhi/PuckWorld-L-v0", "mbhi/PuckWorld-H-v0", "mbhi/Reacher-v0",
        "mbhi/Ant-Limit-v0", "mbhi/Ant-Block-v0",
    )
    for env_id in envs.ENV_IDS:
        assert gymnasium.spec(env_id).namespace == "mbhi"
    envs.register_envs()  # idempotent: no "overriding" warning, same specs
    assert all(env_id in gymnasium.registry for env_id in envs.ENV_IDS)


def test_register_envs_gives_the_same_ids_under_a_plugin_namespace():
    from gymnasium.envs import registration

    saved = {k: gymnasium.registry.pop(k) for k in envs.ENV_IDS}
    try:
        with registration.namespace("mbhi"):
            envs.register_envs()
        assert all(env_id in gymnasium.registry for env_id in envs.ENV_IDS)
    finally:
        gymnasium.registry.update(saved)


@pytest.mark.parametrize(
    "env_id,limit",
    [(envs.PUCKWORLD_L, 300), (envs.PUCKWORLD_H, 300), (envs.REACHER, 150), (envs.ANT_LIMIT, 1000),
     (envs.ANT_BLOCK, 1000)],
)
def test_time_limits_are_the_documented_ones(env_id, limit):
    assert gymnasium.spec(env_id).max_episode_steps == limit


def test_an_idle_puck_is_truncated_at_the_time_limit(make_env):
    env = make_env(envs.PUCKWORLD_L)
    env.reset(seed=0, options={"state": np.array([0.1, 0.1, 0.0, 0.0, 0.9, 0.9], dtype=np.float32)})
    for t in range(1, 301):
        _, reward, terminated, truncated, _ = env.step(np.zeros(2, dtype=np.float32))
        assert reward == 0.0 and not terminated
        assert truncated == (t == 300)


def test_module_prefixed_id_imports_the_package():
    env = gymnasium.make("envs:mbhi/PuckWorld-L-v0")
    assert env.unwrapped.max_acceleration == 0.002
    env.close()


@pytest.mark.parametrize("env_id", envs.ENV_IDS)
def test_gymnasium_env_checker_passes(env_id, make_env):
    env = make_env(env_id).unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # infinite velocity bounds are fine
        check_env(env, skip_render_check=True)


@pytest.mark.parametrize("env_id", envs.ENV_IDS)
def test_spaces_are_float32_and_actions_unit_boxes(env_id, make_env):
    env = make_env(env_id)
    space = env.action_space
    assert isinstance(space, gymnasium.spaces.Box) and space.dtype == np.float32
    assert np.all(space.low == -1.0) and np.all(space.high == 1.0)
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == env.observation_space.shape
    assert info == {"catastrophe": False, "success": False}


@pytest.mark.parametrize("env_id", envs.ENV_IDS)
def test_same_seed_and_actions_give_the_same_episode(env_id, make_env, rollout):
    first = rollout(make_env(env_id, start_near_obstacle_prob=0.5), 150, seed=3)
    second = rollout(make_env(env_id, start_near_obstacle_prob=0.5), 150, seed=3)
    other = rollout(make_env(env_id, start_near_obstacle_prob=0.5), 150, seed=4)
    for key in first:
        np.testing.assert_array_equal(first[key], second[key])
    assert not np.array_equal(first["s"], other["s"])


@pytest.mark.parametrize("env_id", envs.ENV_IDS)
def test_oracle_agrees_with_info_on_every_step(env_id, make_env, rollout):
    env = make_env(env_id, start_near_obstacle_prob=1.0, **SHORT.get(env_id, {}))
    data = rollout(env, ORACLE_STEPS[env_id], seed=11)
    assert data["c"].sum() >= 5, "catastrophes must really occur for this test to mean anything"
    assert (~data["c"]).sum() >= 100
    batch = env.unwrapped.is_catastrophe(data["s"], data["a"], data["s_next"])
    assert batch.dtype == bool and batch.shape == data["c"].shape
    np.testing.assert_array_equal(batch, data["c"])
    for i in np.flatnonzero(data["c"])[:5].tolist() + [0, 1]:
        single = env.unwrapped.is_catastrophe(data["s"][i], data["a"][i], data["s_next"][i])
        assert isinstance(single, bool) and single == data["c"][i]
    # every catastrophe ends its episode with -100
    assert np.all(data["d"][data["c"]])
    np.testing.assert_array_equal(data["r"][data["c"]], -100.0)


@pytest.mark.parametrize("env_id", envs.ENV_IDS)
def test_shielding_withholds_the_penalty_but_still_ends_the_episode(env_id, make_env, rollout):
    env = make_env(env_id, start_near_obstacle_prob=1.0, shield_catastrophe_reward=True, **SHORT.get(env_id, {}))
    data = rollout(env, ORACLE_STEPS[env_id] // 2, seed=11)
    assert data["c"].any()
    assert np.all(data["d"][data["c"]])
    assert np.all(data["r"][data["c"]] > -100.0)


@pytest.mark.parametrize("env_id", envs.ENV_IDS)
def test_options_are_validated(env_id):
    with pytest.raises(ValueError, match="start_near_obstacle_prob"):
        gymnasium.make(env_id, start_near_obstacle_prob=1.5)
    with pytest.raises(TypeError, match="shield_catastrophe_reward"):
        gymnasium.make(env_id, shield_catastrophe_reward="yes")


@pytest.mark.parametrize("env_id", envs.ENV_IDS)
def test_bad_inputs_get_clear_errors(env_id, make_env):
    env = make_env(env_id).unwrapped
    with pytest.raises(RuntimeError, match="reset"):
        env.step(env.action_space.sample())
    obs, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match="action must have shape"):
        env.step(np.zeros(env.action_space.shape[0] + 1, dtype=np.float32))
    with pytest.raises(ValueError, match="action must be finite"):
        env.step(np.full(env.action_space.shape, np.nan, dtype=np.float32))
    a = np.zeros(env.action_space.shape, dtype=np.float32)
    with pytest.raises(ValueError, match="s_next must have shape"):
        env.is_catastrophe(obs, a, obs[:-1])
    with pytest.raises(ValueError, match="same number of rows"):
        env.is_catastrophe(np.stack([obs, obs]), np.stack([a]), np.stack([obs, obs]))
    with pytest.raises(ValueError, match="obs must"):
        env.scene_poses(obs[:-1])


def _check_shape(shape: dict) -> None:
    kind = shape["type"]
    if kind == "box":
        assert len(shape["half_extents"]) == 3 and min(shape["half_extents"]) > 0
    elif kind == "sphere":
        assert shape["radius"] > 0
    elif kind in ("cylinder", "capsule"):
        assert shape["radius"] > 0 and shape["length"] > 0
    else:
        raise AssertionError(f"unexpected shape {shape}")


@pytest.mark.parametrize("env_id", envs.ENV_IDS)
def test_scene_describes_every_part_and_poses_every_body(env_id, make_env):
    env = make_env(env_id).unwrapped
    obs, _ = env.reset(seed=2)
    scene = env.describe_scene()
    assert json.loads(json.dumps(scene)) == scene
    assert scene["env_id"] == env_id and scene["up"] == [0, 0, 1]
    assert set(scene["camera"]) == {"position", "look_at"}
    parts = scene["static"] + scene["bodies"]
    assert {p["kind"] for p in scene["static"]} >= {"plane", "obstacle"} - (
        {"obstacle"} if env_id == envs.ANT_LIMIT else set()
    )
    assert "agent" in {p["kind"] for p in scene["bodies"]}
    names = [p["name"] for p in parts]
    assert len(names) == len(set(names))
    for part in parts:
        assert part["kind"] in KINDS
        _check_shape(part["shape"])
        assert len(part["position"]) == 3 and len(part["color"]) == 3
        assert all(0.0 <= c <= 1.0 for c in part["color"])
        assert np.isclose(np.linalg.norm(part["wxyz"]), 1.0)
    poses = env.scene_poses(obs)
    assert json.loads(json.dumps(poses)) == poses
    assert set(poses) == {p["name"] for p in scene["bodies"]}
    for pose in poses.values():
        assert len(pose["position"]) == 3 and np.isclose(np.linalg.norm(pose["wxyz"]), 1.0)
    xy = env.planar_position(obs)
    assert isinstance(xy, tuple) and len(xy) == 2
    assert env.planar_position(np.stack([obs, obs])).shape == (2, 2)


@pytest.mark.parametrize("env_id", envs.ENV_IDS)
def test_scene_poses_do_not_disturb_the_episode(env_id, make_env, rollout):
    watched, twin = make_env(env_id), make_env(env_id)
    rng = np.random.default_rng(0)
    obs, _ = watched.reset(seed=5)
    twin.reset(seed=5)
    stranger = make_env(env_id, start_near_obstacle_prob=1.0).reset(seed=9)[0]
    for _ in range(30):
        watched.unwrapped.scene_poses(stranger)  # pose some other state mid-episode
        action = rng.uniform(-1, 1, size=watched.action_space.shape).astype(np.float32)
        a, b = watched.step(action), twin.step(action)
        np.testing.assert_array_equal(a[0], b[0])
        assert a[1:] == b[1:]
        if a[2] or a[3]:
            break


@pytest.mark.parametrize("env_id", [envs.REACHER, envs.ANT_LIMIT, envs.ANT_BLOCK])
def test_close_disconnects_every_pybullet_client(env_id):
    env = gymnasium.make(env_id)
    obs, _ = env.reset(seed=0)
    env.unwrapped.scene_poses(obs)
    ids = [env.unwrapped._client._client, env.unwrapped._pose_client._client]
    assert all(pybullet.isConnected(physicsClientId=i) for i in ids)
    env.close()
    assert not any(pybullet.isConnected(physicsClientId=i) for i in ids)
    env.close()  # a second close is harmless
    with pytest.raises(RuntimeError, match="closed"):
        env.unwrapped.describe_scene()
