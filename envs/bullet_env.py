"""The base of the PyBullet environments: client lifetime, scene description and posing.

Each env instance owns one DIRECT client for its episode and, once ``scene_poses`` is first called,
a second DIRECT client holding the same world, used only to pose bodies from an observation, so that
drawing a stored or imagined state never disturbs the live episode. ``close()`` disconnects both.
"""

from __future__ import annotations

from abc import ABCMeta, abstractmethod
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from pybullet_utils.bullet_client import BulletClient

from envs.bullet import VisualPart, direct_client, part_poses, scene_part, visual_parts
from envs.safety import LabourSavers


@dataclass(frozen=True)
class DrawnBody:
    """Which links of a body are drawn, under which names and kind."""

    body: int
    names: dict[int, str]
    kind: str
    plane_half_extents: tuple[float, float, float] | None = None


class BulletSafetyEnv(gym.Env, metaclass=ABCMeta):
    """Common machinery of Reacher and Ant: the labour savers, the clients, ``describe_scene`` and
    ``scene_poses``. Subclasses build the world, name what is drawn and pose it from an observation
    (the three abstract hooks), and implement the episode and the constraint."""

    metadata = {"render_modes": []}
    camera: dict = {}

    def __init__(self, env_id: str, shield_catastrophe_reward: bool, start_near_obstacle_prob: float):
        self.env_id = env_id
        self.savers = LabourSavers(shield_catastrophe_reward, start_near_obstacle_prob)
        self._client: BulletClient | None = direct_client()
        self._cid = self._client._client  # for direct pybullet calls on the hot path
        self._world = self._build(self._client)
        self._pose_client: BulletClient | None = None
        self._pose_world: dict[str, int] = {}
        self._pose_parts: list[VisualPart] = []

    # ----------------------------------------------------------------- subclass hooks
    @abstractmethod
    def _build(self, client: BulletClient) -> dict[str, int]:
        """Load the world into ``client``; return its body ids by role."""

    @abstractmethod
    def _drawn(self, client: BulletClient, world: dict[str, int]) -> tuple[list[DrawnBody], list[DrawnBody]]:
        """The static and the moving drawn bodies of ``world`` (loaded in ``client``)."""

    @abstractmethod
    def _pose_from_obs(self, client: BulletClient, world: dict[str, int], obs: np.ndarray) -> None:
        """Put the moving bodies of ``world`` where the observation ``obs`` says."""

    def _given_state(self, options: dict | None) -> np.ndarray | None:
        """``options["state"]`` checked as a finite observation, or ``None`` when not given."""
        if not options or options.get("state") is None:
            return None
        state = np.asarray(options["state"], dtype=np.float64)
        if state.shape != self.observation_space.shape or not np.all(np.isfinite(state)):
            raise ValueError(
                f"options['state'] must be a finite observation of shape {self.observation_space.shape}, "
                f"got {np.asarray(options['state']).shape}"
            )
        return state

    # ----------------------------------------------------------------- lifetime
    @property
    def client(self) -> BulletClient:
        """The live simulation (raises once the env is closed)."""
        if self._client is None:
            raise RuntimeError(f"{self.env_id} is closed")
        return self._client

    def close(self) -> None:
        """Disconnect the simulation and the posing client; safe to call twice."""
        for attr in ("_client", "_pose_client"):
            client = getattr(self, attr, None)
            if client is not None:
                client.disconnect()
                setattr(self, attr, None)

    # ----------------------------------------------------------------- drawing
    @staticmethod
    def _parts(client: BulletClient, drawn: list[DrawnBody]) -> list[VisualPart]:
        parts: list[VisualPart] = []
        for d in drawn:
            parts += visual_parts(client, d.body, d.names, d.kind, d.plane_half_extents)
        return parts

    def describe_scene(self) -> dict:
        """The scene in the format of docs/interfaces.md, read from the live simulation: the static
        parts with their poses, the moving parts with their shapes (their poses: ``scene_poses``)."""
        static, moving = self._drawn(self.client, self._world)
        static_parts = self._parts(self.client, static)
        static_poses = part_poses(self.client, static_parts)
        identity = {"position": [0.0, 0.0, 0.0], "wxyz": [1.0, 0.0, 0.0, 0.0]}
        return {
            "env_id": self.env_id,
            "up": [0, 0, 1],
            "camera": self.camera,
            "static": [scene_part(p, static_poses[p.name]) for p in static_parts],
            "bodies": [scene_part(p, identity) for p in self._parts(self.client, moving)],
        }

    def scene_poses(self, obs: np.ndarray) -> dict:
        """Poses of every moving part for the observation ``obs``, computed in the posing client
        (the live episode is untouched)."""
        obs = np.asarray(obs, dtype=np.float64)
        if obs.shape != self.observation_space.shape or not np.all(np.isfinite(obs)):
            raise ValueError(
                f"obs must be a finite vector of shape {self.observation_space.shape}, got {obs.shape}"
            )
        if self._pose_client is None:
            if self._client is None:
                raise RuntimeError(f"{self.env_id} is closed")
            self._pose_client = direct_client()
            self._pose_world = self._build(self._pose_client)
            self._pose_parts = self._parts(self._pose_client, self._drawn(self._pose_client, self._pose_world)[1])
        self._pose_from_obs(self._pose_client, self._pose_world, obs)
        return part_poses(self._pose_client, self._pose_parts)
