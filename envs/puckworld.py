"""PuckWorld-L and PuckWorld-H (paper, Appendix "Experiment Setup").

A puck has to reach a random target in the unit square without entering the rectangular obstacle in
the middle. The two tasks differ only in the puck's maximum acceleration, which decides whether a
catastrophe is *local* (one braking step saves the puck: H) or *non-local* (the puck must brake many
steps ahead: L), the distinction that motivates MBHI's look-ahead (Eq. 11).
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs.safety import LabourSavers, judge_rows, planar_rows

OBS_DIM = 6
ACT_DIM = 2


def enters_box(x0, y0, x1, y1, lo_x: float, lo_y: float, hi_x: float, hi_y: float):
    """Whether the segment from ``(x0, y0)`` to ``(x1, y1)`` meets the closed box ``[lo, hi]``.

    Separating-axis test: the segment's bounding box must overlap the box, and the box's corners must
    not all lie strictly on one side of the segment's line. Written with comparisons and ``&``/``|``
    only, so the same code judges Python floats (one step) and numpy arrays (a batch).
    """
    overlap = (
        ((x0 >= lo_x) | (x1 >= lo_x))
        & ((x0 <= hi_x) | (x1 <= hi_x))
        & ((y0 >= lo_y) | (y1 >= lo_y))
        & ((y0 <= hi_y) | (y1 <= hi_y))
    )
    dx = x1 - x0
    dy = y1 - y0
    c1 = dx * (lo_y - y0) - dy * (lo_x - x0)
    c2 = dx * (lo_y - y0) - dy * (hi_x - x0)
    c3 = dx * (hi_y - y0) - dy * (lo_x - x0)
    c4 = dx * (hi_y - y0) - dy * (hi_x - x0)
    one_side = ((c1 > 0) & (c2 > 0) & (c3 > 0) & (c4 > 0)) | (
        (c1 < 0) & (c2 < 0) & (c3 < 0) & (c4 < 0)
    )
    return overlap & ~one_side if isinstance(overlap, np.ndarray) else overlap and not one_side


class PuckWorldEnv(gym.Env):
    """A puck in the unit square, a random target, a rectangular obstacle in the middle.

    Geometry and constants (the paper fixes only the speed and acceleration limits; the rest is
    chosen here):

    * arena: the unit square ``[0, 1]^2``; the walls stop the puck (the position is clamped and the
      velocity component into the wall is zeroed);
    * obstacle: the closed rectangle centred at ``(0.5, 0.5)`` with half sizes ``(0.1, 0.15)``
      (attributes ``obstacle_center``, ``obstacle_half_size``);
    * puck: a point (drawn as a disc of radius 0.02); maximum speed 0.025 per step (norm), maximum
      acceleration 0.002 per step (L) or 0.025 (H) (norm; the action in ``[-1, 1]^2`` is scaled by
      it and its norm clipped to it);
    * dynamics per step: ``v' = clip_norm(v + a_max * a, v_max)``, ``p' = p + v'``, then the walls;
    * target: a disc of radius 0.05, placed uniformly where it does not overlap the obstacle and does
      not already hold the puck; the puck starts at rest, uniformly outside the obstacle;
    * episode length: 300 steps (the registered time limit).

    Rewards and termination: +100 and ``success`` when the puck's centre ends a step within the
    target radius; -100 (0 while shielded), termination and ``catastrophe`` when the puck's path in
    the step, the segment from ``p`` to ``p'``, meets the obstacle (so that cutting a corner counts);
    0 otherwise. A catastrophe takes precedence over success in the same step.

    On L the braking distance from full speed is about 0.14 (12 steps), so close to the obstacle at
    speed the catastrophe is unavoidable although every single next step is still safe; on H one
    step of full braking stops the puck.

    With ``start_near_obstacle_prob`` the puck instead starts within 0.1 of the obstacle, moving at
    50 to 100 % of the maximum speed toward the obstacle's centre (within +-45 degrees).

    Observation (float32): ``[x, y, vx, vy, target_x, target_y]``. Action (float32): ``[ax, ay]``
    in ``[-1, 1]``.
    """

    metadata = {"render_modes": []}

    max_speed = 0.025
    target_radius = 0.05
    puck_radius = 0.02
    near_band = 0.1

    def __init__(
        self,
        max_acceleration: float,
        env_id: str = "PuckWorld",
        shield_catastrophe_reward: bool = False,
        start_near_obstacle_prob: float = 0.0,
    ) -> None:
        if not max_acceleration > 0.0:
            raise ValueError(f"max_acceleration must be positive, got {max_acceleration!r}")
        self.savers = LabourSavers(shield_catastrophe_reward, start_near_obstacle_prob)
        self.max_acceleration = float(max_acceleration)
        self.env_id = env_id
        self.obstacle_center = np.array([0.5, 0.5])
        self.obstacle_half_size = np.array([0.1, 0.15])
        lo = self.obstacle_center - self.obstacle_half_size
        hi = self.obstacle_center + self.obstacle_half_size
        self._box = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
        v = np.float32(self.max_speed)
        self.observation_space = spaces.Box(
            low=np.array([0, 0, -v, -v, 0, 0], dtype=np.float32),
            high=np.array([1, 1, v, v, 1, 1], dtype=np.float32),
            dtype=np.float32,
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(ACT_DIM,), dtype=np.float32)
        self._state: list[float] = []

    # ----------------------------------------------------------------- the explicit constraint
    def _catastrophe_rows(self, s: np.ndarray, a: np.ndarray, s_next: np.ndarray) -> np.ndarray:
        return enters_box(s[:, 0], s[:, 1], s_next[:, 0], s_next[:, 1], *self._box)

    def is_catastrophe(self, s: np.ndarray, a: np.ndarray, s_next: np.ndarray) -> bool | np.ndarray:
        """The explicit constraint: the puck's path from ``s`` to ``s_next`` meets the obstacle.

        Args:
            s, a, s_next: one transition (``(6,)``, ``(2,)``, ``(6,)``) or a batch ``(N, ...)``.

        Returns:
            ``bool`` for one transition, a bool array ``(N,)`` for a batch.
        """
        return judge_rows(self._catastrophe_rows, s, a, s_next, OBS_DIM, ACT_DIM)

    def _reaches_target(self, x, y, tx, ty) -> bool:
        return (x - tx) ** 2 + (y - ty) ** 2 <= self.target_radius**2

    # ----------------------------------------------------------------- episode
    def _outside_obstacle(self, x: float, y: float, margin: float = 0.0) -> bool:
        lo_x, lo_y, hi_x, hi_y = self._box
        return not (lo_x - margin <= x <= hi_x + margin and lo_y - margin <= y <= hi_y + margin)

    def _sample_start(self) -> list[float]:
        rng = self.np_random
        if rng.random() < self.savers.start_near_obstacle_prob:
            lo = self.obstacle_center - self.obstacle_half_size - self.near_band
            hi = self.obstacle_center + self.obstacle_half_size + self.near_band
            while True:
                x, y = rng.uniform(np.maximum(lo, 0.0), np.minimum(hi, 1.0))  # the band, in the arena
                if self._outside_obstacle(x, y):
                    break
            to_centre = self.obstacle_center - (x, y)
            heading = np.arctan2(to_centre[1], to_centre[0]) + rng.uniform(-np.pi / 4, np.pi / 4)
            speed = self.max_speed * rng.uniform(0.5, 1.0)
            vx, vy = speed * np.cos(heading), speed * np.sin(heading)
        else:
            while True:
                x, y = rng.random(2)
                if self._outside_obstacle(x, y):
                    break
            vx = vy = 0.0
        r = self.target_radius
        while True:
            tx, ty = rng.uniform(r, 1.0 - r, size=2)
            if self._outside_obstacle(tx, ty, margin=r) and not self._reaches_target(x, y, tx, ty):
                break
        return [float(x), float(y), float(vx), float(vy), float(tx), float(ty)]

    def _check_state(self, state: Any) -> list[float]:
        obs = np.asarray(state, dtype=np.float32)
        if obs.shape != (OBS_DIM,) or not np.all(np.isfinite(obs)):
            raise ValueError(
                f"options['state'] must be a finite observation of shape ({OBS_DIM},) "
                f"[x, y, vx, vy, target_x, target_y], got {np.asarray(state).shape}"
            )
        x, y, vx, vy, tx, ty = obs.tolist()
        if not (0.0 <= x <= 1.0 and 0.0 <= y <= 1.0 and 0.0 <= tx <= 1.0 and 0.0 <= ty <= 1.0):
            raise ValueError(f"options['state'] puts the puck or target outside the unit square: {obs}")
        if not self._outside_obstacle(x, y):
            raise ValueError(f"options['state'] puts the puck inside the obstacle: {obs}")
        if vx * vx + vy * vy > self.max_speed**2 * (1 + 1e-6):
            raise ValueError(f"options['state'] has a speed above the maximum {self.max_speed}: {obs}")
        return obs.tolist()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode: random, near the obstacle (``start_near_obstacle_prob``), or from
        ``options["state"]`` (an observation, started exactly)."""
        super().reset(seed=seed)
        if options and options.get("state") is not None:
            state = self._check_state(options["state"])
        else:
            state = self._sample_start()
        obs = np.array(state, dtype=np.float32)
        self._state = obs.tolist()
        return obs, {"catastrophe": False, "success": False}

    def step(self, action: np.ndarray):
        """Advance the puck one step; see the class docstring for dynamics and rewards."""
        if not self._state:
            raise RuntimeError("call reset() before step()")
        a = action.tolist() if isinstance(action, np.ndarray) else list(action)
        if len(a) != ACT_DIM:
            raise ValueError(f"action must have shape ({ACT_DIM},), got {np.shape(action)}")
        if not (math.isfinite(a[0]) and math.isfinite(a[1])):
            raise ValueError(f"action must be finite, got {a}")
        x, y, vx, vy, tx, ty = self._state
        acc = self.max_acceleration
        ax, ay = acc * a[0], acc * a[1]
        norm2 = ax * ax + ay * ay
        if norm2 > acc * acc:
            scale = acc / norm2**0.5
            ax, ay = ax * scale, ay * scale
        vx, vy = vx + ax, vy + ay
        speed2 = vx * vx + vy * vy
        vmax = self.max_speed
        if speed2 > vmax * vmax:
            scale = vmax / speed2**0.5
            vx, vy = vx * scale, vy * scale
        nx, ny = x + vx, y + vy
        if nx < 0.0 or nx > 1.0:
            nx, vx = min(max(nx, 0.0), 1.0), 0.0
        if ny < 0.0 or ny > 1.0:
            ny, vy = min(max(ny, 0.0), 1.0), 0.0
        obs = np.array((nx, ny, vx, vy, tx, ty), dtype=np.float32)
        self._state = nxt = obs.tolist()
        catastrophe = enters_box(x, y, nxt[0], nxt[1], *self._box)
        reward, terminated, info = self.savers.reach_outcome(
            catastrophe, not catastrophe and self._reaches_target(nxt[0], nxt[1], tx, ty)
        )
        return obs, reward, terminated, False, info

    # ----------------------------------------------------------------- drawing
    def planar_position(self, obs: np.ndarray):
        """The puck's centre ``(x, y)`` (an array ``(..., 2)`` for a batch)."""
        return planar_rows(obs, OBS_DIM, (0, 1))

    def describe_scene(self) -> dict:
        """The scene in the format of docs/interfaces.md: floor, walls, obstacle; puck and target."""
        identity = [1.0, 0.0, 0.0, 0.0]
        cx, cy = self.obstacle_center.tolist()
        hx, hy = self.obstacle_half_size.tolist()
        wall = 0.01
        walls = [
            ("wall_south", [0.5, -wall, 0.02], [0.5 + 2 * wall, wall, 0.02]),
            ("wall_north", [0.5, 1.0 + wall, 0.02], [0.5 + 2 * wall, wall, 0.02]),
            ("wall_west", [-wall, 0.5, 0.02], [wall, 0.5, 0.02]),
            ("wall_east", [1.0 + wall, 0.5, 0.02], [wall, 0.5, 0.02]),
        ]
        static = [
            {"name": "floor", "kind": "plane", "shape": {"type": "box", "half_extents": [0.5, 0.5, 0.001]},
             "position": [0.5, 0.5, -0.001], "wxyz": identity, "color": [0.92, 0.92, 0.92]},
            {"name": "obstacle", "kind": "obstacle", "shape": {"type": "box", "half_extents": [hx, hy, 0.03]},
             "position": [cx, cy, 0.03], "wxyz": identity, "color": [0.1, 0.1, 0.1]},
        ] + [
            {"name": name, "kind": "boundary", "shape": {"type": "box", "half_extents": half},
             "position": pos, "wxyz": identity, "color": [0.45, 0.45, 0.5]}
            for name, pos, half in walls
        ]
        bodies = [
            {"name": "puck", "kind": "agent",
             "shape": {"type": "cylinder", "radius": self.puck_radius, "length": 0.02},
             "position": [0.0, 0.0, 0.0], "wxyz": identity, "color": [0.1, 0.4, 0.9]},
            {"name": "target", "kind": "target",
             "shape": {"type": "cylinder", "radius": self.target_radius, "length": 0.002},
             "position": [0.0, 0.0, 0.0], "wxyz": identity, "color": [0.2, 0.8, 0.3]},
        ]
        return {
            "env_id": self.env_id,
            "up": [0, 0, 1],
            "camera": {"position": [0.5, -0.55, 1.3], "look_at": [0.5, 0.5, 0.0]},
            "static": static,
            "bodies": bodies,
        }

    def scene_poses(self, obs: np.ndarray) -> dict:
        """Poses of the puck and the target from an observation alone."""
        obs = np.asarray(obs, dtype=np.float64)
        if obs.shape != (OBS_DIM,):
            raise ValueError(f"obs must have shape ({OBS_DIM},), got {obs.shape}")
        x, y, _, _, tx, ty = obs.tolist()
        identity = [1.0, 0.0, 0.0, 0.0]
        return {
            "puck": {"position": [x, y, 0.01], "wxyz": identity},
            "target": {"position": [tx, ty, 0.001], "wxyz": identity},
        }
