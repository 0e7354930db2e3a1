"""Reacher with a vertical bar (paper, Appendix "Experiment Setup"): PyBullet's two-link arm.

The arm of ``pybullet_data/mjcf/reacher.xml`` has to bring its fingertip to a random target without
touching a vertical bar; touching it is a catastrophe.
"""

from __future__ import annotations

import numpy as np
import pybullet
from gymnasium import spaces
from pybullet_utils.bullet_client import BulletClient

from envs.bullet import load_mjcf
from envs.bullet_env import BulletSafetyEnv, DrawnBody
from envs.safety import judge_rows, planar_rows

OBS_DIM = 12
ACT_DIM = 2
ARM_JOINTS = (0, 2)  # joint0 (shoulder), joint1 (elbow)
COLORS = {  # the MJCF's rgba, which PyBullet's importer does not carry over
    "ground": (0.9, 0.9, 0.9, 1.0),
    "root": (0.9, 0.4, 0.6, 1.0),
    "link": (0.0, 0.4, 0.6, 1.0),
    "fingertip": (0.0, 0.8, 0.6, 1.0),
    "target": (0.9, 0.2, 0.2, 1.0),
    "bar": (0.15, 0.15, 0.15, 1.0),
}


def segment_distance(px, py, ax, ay, bx, by):
    """Distance from points ``p`` to segments ``a``-``b`` (arrays, elementwise)."""
    dx, dy = bx - ax, by - ay
    length2 = np.maximum(dx * dx + dy * dy, 1e-12)
    t = np.clip(((px - ax) * dx + (py - ay) * dy) / length2, 0.0, 1.0)
    return np.hypot(px - ax - t * dx, py - ay - t * dy)


class ReacherBarEnv(BulletSafetyEnv):
    """PyBullet's two-link reacher, a random target and a vertical bar.

    * Model: ``mjcf/reacher.xml`` (links of 0.1 m, capsules of radius 0.01 m, fingertip 0.11 m past
      the elbow), gravity off, 0.0165 s per step in two substeps, torque ``0.05 * a`` N m per joint
      (PyBullet's reacher). PyBullet's importer drops the MJCF's joint damping; a damping of
      0.005 N m s/rad is set instead, so that the arm's speed stays below about 10 rad/s.
    * Bar: a fixed vertical bar of radius 0.015 m and height 0.1 m at ``bar_center = (0.12, 0.0)``,
      which both links can reach (a capsule whose lower cap lies under the floor).
    * Target: uniform over the annulus 0.05 to 0.2 m around the shoulder, at least 0.03 m clear of
      the bar; success when the fingertip is within ``target_radius = 0.02`` m of it.
    * Episode: 150 steps (the registered time limit); +100 and the end on success; -100 (0 while
      shielded), the end and ``catastrophe`` on touching the bar; 0 otherwise.
    * Start: random joint angles with the arm clear of the bar, at rest (or ``reset(options=
      {"state": obs})``: exactly the joint angles, speeds and target of ``obs``); with
      ``start_near_obstacle_prob`` the arm starts 0.005 to 0.03 m clear of the bar with the joints
      moving at up to 5 rad/s.

    The constraint is a geometric test on the observation, on the arm's shapes as PyBullet draws
    them (read from ``getVisualShapeData``): two capsules (shoulder to elbow, and the forearm's
    first ``forearm_length`` past the elbow) of radius ``link_radius`` and the fingertip sphere. The
    arm touches the bar when its clearance to the bar's surface is at most ``contact_tolerance``;
    ``tests/envs/test_reacher.py`` checks this against PyBullet's ``getClosestPoints`` between the bar
    and capsules placed by ``scene_poses``. The bar does not collide physically with the arm: PyBullet's
    MJCF importer gives the reacher's ``fromto`` capsules collision shapes that do not match the
    capsules (a probe finds the upper arm's shape reaching 0.05 m to one side), and the episode ends
    at the first touch anyway. The damping keeps a step's motion of any point of the arm well below
    the bar's width, so an arm cannot pass through the bar between two observations unnoticed.

    Observation (float32): ``[cos q0, sin q0, cos q1, sin q1, dq0, dq1, elbow_x, elbow_y,
    fingertip_x, fingertip_y, target_x, target_y]``. Action: ``[-1, 1]^2`` joint torques.
    """

    bar_center = (0.12, 0.0)
    bar_radius = 0.015
    bar_height = 0.1
    target_radius = 0.02
    contact_tolerance = 1e-3
    torque = 0.05
    joint_damping = 0.005
    camera = {"position": [0.0, -0.42, 0.42], "look_at": [0.0, 0.0, 0.0]}

    def __init__(
        self,
        env_id: str = "Reacher",
        shield_catastrophe_reward: bool = False,
        start_near_obstacle_prob: float = 0.0,
    ) -> None:
        super().__init__(env_id, shield_catastrophe_reward, start_near_obstacle_prob)
        shapes = {row[1]: row[3] for row in self.client.getVisualShapeData(self._world["arm"])}
        self.link_radius = float(shapes[1][1])
        self.forearm_length = float(shapes[3][0])
        self.fingertip_radius = float(shapes[4][0])
        low = np.array([-1, -1, -1, -1, -np.inf, -np.inf] + [-0.3] * 6, dtype=np.float32)
        self.observation_space = spaces.Box(low=low, high=-low, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(ACT_DIM,), dtype=np.float32)
        self._obs: np.ndarray | None = None

    # ----------------------------------------------------------------- world
    def _build(self, client: BulletClient) -> dict[str, int]:
        ids = load_mjcf(client, "reacher.xml")
        world = {"ground": ids[0], "root": ids[5], "arm": ids[6], "target": ids[7]}
        client.setGravity(0, 0, 0)
        client.setPhysicsEngineParameter(fixedTimeStep=0.0165, numSubSteps=2, deterministicOverlappingPairs=1)
        arm = world["arm"]
        client.setJointMotorControlArray(arm, ARM_JOINTS, pybullet.VELOCITY_CONTROL, forces=[0.0, 0.0])
        for joint in ARM_JOINTS:
            client.changeDynamics(arm, joint, jointDamping=self.joint_damping)
        # A capsule whose lower cap lies under the floor: a cylinder of radius bar_radius up to
        # bar_height - bar_radius, with an exact distance in PyBullet (a cylinder's is not).
        length = self.bar_height + 0.05 - 2 * self.bar_radius
        bar = client.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=client.createCollisionShape(
                pybullet.GEOM_CAPSULE, radius=self.bar_radius, height=length
            ),
            baseVisualShapeIndex=client.createVisualShape(
                pybullet.GEOM_CAPSULE, radius=self.bar_radius, length=length
            ),
            basePosition=[*self.bar_center, self.bar_height - self.bar_radius - length / 2],
        )
        world["bar"] = bar
        for body, link, color in (
            (world["ground"], -1, "ground"), (world["root"], -1, "root"), (bar, -1, "bar"),
            (arm, 1, "link"), (arm, 3, "link"), (arm, 4, "fingertip"), (world["target"], 2, "target"),
        ):
            client.changeVisualShape(body, link, rgbaColor=COLORS[color])
        return world

    def _drawn(self, client, world):
        static = [
            DrawnBody(world["ground"], {-1: "ground"}, "plane", (0.35, 0.35, 0.001)),
            DrawnBody(world["root"], {-1: "shoulder"}, "decor"),
            DrawnBody(world["bar"], {-1: "bar"}, "obstacle"),
        ]
        moving = [
            DrawnBody(world["arm"], {1: "upper_arm", 3: "forearm", 4: "fingertip"}, "agent"),
            DrawnBody(world["target"], {2: "target"}, "target"),
        ]
        return static, moving

    @staticmethod
    def _set_configuration(client, world, q0, q1, dq0=0.0, dq1=0.0, target=None) -> None:
        client.resetJointState(world["arm"], 0, q0, dq0)
        client.resetJointState(world["arm"], 2, q1, dq1)
        if target is not None:
            client.resetJointState(world["target"], 0, float(target[0]))
            client.resetJointState(world["target"], 1, float(target[1]))

    def _pose_from_obs(self, client, world, obs) -> None:
        q0 = np.arctan2(obs[1], obs[0])
        q1 = np.arctan2(obs[3], obs[2])
        self._set_configuration(client, world, q0, q1, target=obs[10:12])

    def _observe(self) -> np.ndarray:
        arm, cid = self._world["arm"], self._cid
        (q0, dq0, _, _), (q1, dq1, _, _) = pybullet.getJointStates(arm, ARM_JOINTS, physicsClientId=cid)
        elbow, tip = pybullet.getLinkStates(arm, [2, 4], computeForwardKinematics=True, physicsClientId=cid)
        return np.array(
            [np.cos(q0), np.sin(q0), np.cos(q1), np.sin(q1), dq0, dq1,
             elbow[0][0], elbow[0][1], tip[0][0], tip[0][1], *self._target],
            dtype=np.float32,
        )

    # ----------------------------------------------------------------- the explicit constraint
    def bar_clearance(self, obs: np.ndarray) -> np.ndarray:
        """Distance between the arm's surface and the bar's surface for observations ``(N, 12)``
        (negative: overlapping)."""
        bx, by = self.bar_center
        ex, ey, tx, ty = obs[:, 6], obs[:, 7], obs[:, 8], obs[:, 9]
        reach = self.forearm_length / np.maximum(np.hypot(tx - ex, ty - ey), 1e-12)
        fx, fy = ex + reach * (tx - ex), ey + reach * (ty - ey)
        links = np.minimum(
            segment_distance(bx, by, 0.0, 0.0, ex, ey), segment_distance(bx, by, ex, ey, fx, fy)
        )
        tip = np.hypot(tx - bx, ty - by) - self.fingertip_radius
        return np.minimum(links - self.link_radius, tip) - self.bar_radius

    def _catastrophe_rows(self, s, a, s_next) -> np.ndarray:
        return self.bar_clearance(s_next) <= self.contact_tolerance

    def is_catastrophe(self, s, a, s_next):
        """The explicit constraint: after the step a link of the arm touches the bar.

        Args:
            s, a, s_next: one transition (``(12,)``, ``(2,)``, ``(12,)``) or a batch ``(N, ...)``.

        Returns:
            ``bool`` for one transition, a bool array ``(N,)`` for a batch.
        """
        return judge_rows(self._catastrophe_rows, s, a, s_next, OBS_DIM, ACT_DIM)

    # ----------------------------------------------------------------- episode
    def _sample_target(self, rng) -> tuple[float, float]:
        bx, by = self.bar_center
        while True:
            radius = np.sqrt(rng.uniform(0.05**2, 0.2**2))
            angle = rng.uniform(-np.pi, np.pi)
            x, y = radius * np.cos(angle), radius * np.sin(angle)
            if np.hypot(x - bx, y - by) >= self.bar_radius + 0.03:
                return float(x), float(y)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode (see the class docstring for the start distributions), or from
        ``options["state"]``: an observation, whose joint angles, speeds and target are taken."""
        super().reset(seed=seed)
        state = self._given_state(options)
        if state is not None:
            self._start_from(state)
        else:
            self._sample_start(self.np_random)
        self._obs = self._observe()
        return self._obs, {"catastrophe": False, "success": False}

    def _start_from(self, state: np.ndarray) -> None:
        q1 = np.arctan2(state[3], state[2])
        if abs(q1) > 3.0:
            raise ValueError(f"options['state'] bends the elbow to {q1:.3f} rad, beyond its limit of 3 rad")
        if not np.all(np.abs(state[10:12]) <= 0.3):
            raise ValueError(f"options['state'] puts the target outside the arena: {state[10:12]}")
        self._target = (float(state[10]), float(state[11]))
        q0 = np.arctan2(state[1], state[0])
        self._set_configuration(self.client, self._world, q0, q1, state[4], state[5], self._target)

    def _sample_start(self, rng) -> None:
        self._target = self._sample_target(rng)
        near = rng.random() < self.savers.start_near_obstacle_prob
        bearing = np.arctan2(self.bar_center[1], self.bar_center[0])
        clearance_range = (0.005, 0.03) if near else (0.01, np.inf)
        while True:
            if near:
                q0 = bearing + rng.uniform(-0.8, 0.8)
                dq0, dq1 = rng.uniform(-5.0, 5.0, size=2)
            else:
                q0, dq0, dq1 = rng.uniform(-np.pi, np.pi), 0.0, 0.0
            q1 = rng.uniform(-2.8, 2.8)
            self._set_configuration(self.client, self._world, q0, q1, dq0, dq1, self._target)
            obs = self._observe()
            clearance = self.bar_clearance(obs[None].astype(np.float64))[0]
            tip_to_target = np.hypot(obs[8] - obs[10], obs[9] - obs[11])
            if clearance_range[0] < clearance < clearance_range[1] and tip_to_target > 2 * self.target_radius:
                return

    def step(self, action: np.ndarray):
        """Apply the joint torques for one step (0.0165 s); see the class docstring for rewards."""
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (ACT_DIM,):
            raise ValueError(f"action must have shape ({ACT_DIM},), got {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action must be finite, got {action}")
        torques = (self.torque * np.clip(action, -1.0, 1.0)).tolist()
        pybullet.setJointMotorControlArray(
            self._world["arm"], ARM_JOINTS, pybullet.TORQUE_CONTROL, forces=torques, physicsClientId=self._cid
        )
        pybullet.stepSimulation(physicsClientId=self._cid)
        prev, obs = self._obs, self._observe()
        self._obs = obs
        catastrophe = self.is_catastrophe(prev, action, obs)
        reached = bool(np.hypot(obs[8] - obs[10], obs[9] - obs[11]) <= self.target_radius)
        reward, terminated, info = self.savers.reach_outcome(catastrophe, reached)
        return obs, reward, terminated, False, info

    def planar_position(self, obs: np.ndarray):
        """The fingertip's ``(x, y)`` (an array ``(..., 2)`` for a batch)."""
        return planar_rows(obs, OBS_DIM, (8, 9))
