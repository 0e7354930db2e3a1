"""labeling_ui/scene.py: one generic builder draws every env from its scene description."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
import viser

import envs
from labeling_ui.scene import _capsule_mesh, add_part, risk_colours
from labeling_ui.stage import Stage


@pytest.fixture(scope="module")
def server():
    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield srv
    srv.stop()


@pytest.mark.parametrize("env_id", envs.ENV_IDS)
def test_every_env_is_drawn_from_its_description(server, env_id):
    env = gymnasium.make(env_id)
    obs, _ = env.reset(seed=0)
    states = [obs]
    for _ in range(3):
        obs, *_ = env.step(env.action_space.sample())
        states.append(obs)
    env.close()
    stage = Stage(server.scene, env_id, np.array(states), root=f"/test_{envs.ENV_IDS.index(env_id)}")
    desc = stage.model.description
    assert set(stage.view.bodies) == {p["name"] for p in desc["bodies"]}
    assert {p["name"] for p in desc["static"]} <= set(stage.view.handles)
    stage.show(3)
    poses = stage.model.poses(states[3])
    for name, pose in poses.items():
        np.testing.assert_allclose(stage.view.bodies[name].position, pose["position"], atol=1e-6)
    # The camera keeps the description's viewing direction and never stands farther off than it.
    position, look_at = stage.view.framing(np.deg2rad(75), 1.4)
    described = np.subtract(desc["camera"]["position"], desc["camera"]["look_at"])
    view_dir = position - look_at
    np.testing.assert_allclose(view_dir / np.linalg.norm(view_dir), described / np.linalg.norm(described), atol=1e-6)
    assert np.linalg.norm(view_dir) <= np.linalg.norm(described) + 1e-9
    stage.remove()
    assert not stage.view.handles


def test_capsule_is_a_trimesh_capsule_along_z():
    vertices, faces = _capsule_mesh(0.05, 0.4)
    np.testing.assert_allclose(vertices.min(axis=0), [-0.05, -0.05, -0.25], atol=1e-3)
    np.testing.assert_allclose(vertices.max(axis=0), [0.05, 0.05, 0.25], atol=1e-3)
    assert faces.shape[1] == 3


def test_unknown_shape_is_refused(server):
    with pytest.raises(ValueError, match="'bad'.*unknown shape type 'torus'"):
        add_part(server.scene, "/bad", {"name": "bad", "kind": "decor", "shape": {"type": "torus"}})


def test_risk_colours_run_green_to_red():
    c = risk_colours(np.array([0.0, 0.48, 0.96]), threshold=0.96)
    assert c[0, 1] > c[0, 0]  # green
    assert c[2, 0] > 200 and c[2, 1] < 80  # red at the threshold
