"""One generic scene builder: an env's scene description -> viser handles, and pose updates.

The view never draws an env by name. Every env describes itself (``describe_scene()``, see
docs/interfaces.md): static parts (plane, obstacles, boundaries, block) and moving bodies, each a
box, sphere, cylinder, capsule or mesh; ``scene_poses(obs)`` places the bodies for any observation
(stored, or imagined by the model) and ``planar_position(obs)`` gives the agent's point on the ground
for trails and rollout lines. viser has no capsule primitive, so a capsule is a ``trimesh`` capsule
mesh (one node, so a pose update moves it as one).

``SceneView`` works on any ``viser.SceneApi``: a client's own scene (per-overseer playback) or a
server's scene (the recorder behind the standalone HTML export).
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Sequence
from typing import Any

import gymnasium
import numpy as np
import trimesh
import viser

# Colours of the overlays, RGB 0-255.
TRAIL_COLOUR = (34, 139, 230)
REAL_PATH_COLOUR = (52, 58, 64)
PLAN_COLOUR = (21, 170, 191)
SAFE_RISK_COLOUR = np.array([47, 158, 68], dtype=np.float64)
MID_RISK_COLOUR = np.array([245, 159, 0], dtype=np.float64)
HIGH_RISK_COLOUR = np.array([224, 49, 49], dtype=np.float64)

# How each kind of part is shown; the env gives the colour, the kind gives the material.
_OPACITY = {"target": 0.75, "boundary": 0.85}


class EnvModel:
    """An env's geometry for the view: its scene description and the poses of an observation.

    One instance per env id (see :func:`env_model`); calls are serialised, since several clients'
    threads share it and a PyBullet env is not thread-safe.
    """

    def __init__(self, env_id: str) -> None:
        if env_id not in gymnasium.registry:
            import envs

            envs.register_envs()
        if env_id not in gymnasium.registry:
            raise ValueError(f"unknown env id {env_id!r}: not among the registered gymnasium ids")
        self.env_id = env_id
        self._env = gymnasium.make(env_id).unwrapped
        self._lock = threading.Lock()
        self.description: dict[str, Any] = self._env.describe_scene()

    def poses(self, obs: np.ndarray) -> dict[str, dict[str, list[float]]]:
        """``scene_poses`` of one observation."""
        with self._lock:
            return self._env.scene_poses(np.asarray(obs, dtype=np.float32))

    def planar(self, states: np.ndarray) -> np.ndarray:
        """``planar_position`` of each state of ``states (..., obs)``, shaped ``(..., 2)``."""
        states = np.asarray(states, dtype=np.float32)
        flat = states.reshape(-1, states.shape[-1])
        with self._lock:
            xy = np.array([self._env.planar_position(s) for s in flat], dtype=np.float64)
        return xy.reshape(*states.shape[:-1], 2)

    def close(self) -> None:
        """Release the env (its PyBullet client, for Reacher and Ant)."""
        self._env.close()


_models: dict[str, EnvModel] = {}
_models_lock = threading.Lock()


def env_model(env_id: str) -> EnvModel:
    """The shared :class:`EnvModel` of ``env_id`` (made on first use)."""
    with _models_lock:
        if env_id not in _models:
            _models[env_id] = EnvModel(env_id)
        return _models[env_id]


def _rgb255(colour: Sequence[float]) -> tuple[int, int, int]:
    r, g, b = (int(round(255 * min(max(float(c), 0.0), 1.0))) for c in colour[:3])
    return (r, g, b)


@functools.lru_cache(maxsize=64)
def _capsule_mesh(radius: float, length: float) -> tuple[np.ndarray, np.ndarray]:
    mesh = trimesh.creation.capsule(height=length, radius=radius, count=[16, 16])
    return np.asarray(mesh.vertices, dtype=np.float32), np.asarray(mesh.faces, dtype=np.uint32)


def add_part(scene: viser.SceneApi, name: str, part: dict[str, Any]) -> viser.SceneNodeHandle:
    """Add one ``Part`` of a scene description under ``name``; returns its handle."""
    shape = part["shape"]
    kind = part.get("kind", "decor")
    pose = {
        "position": tuple(part.get("position", (0.0, 0.0, 0.0))),
        "wxyz": tuple(part.get("wxyz", (1.0, 0.0, 0.0, 0.0))),
    }
    colour = _rgb255(part.get("color", (0.6, 0.6, 0.6)))
    opacity = _OPACITY.get(kind)
    # No shadow maps: they cost the most in software WebGL (what headless and GPU-less overseers get).
    shading = {"cast_shadow": False, "receive_shadow": False}
    kind_of_shape = shape.get("type")
    if kind_of_shape == "box":
        dims = tuple(2.0 * float(h) for h in shape["half_extents"])
        return scene.add_box(name, color=colour, dimensions=dims, opacity=opacity, **shading, **pose)
    if kind_of_shape == "sphere":
        return scene.add_icosphere(
            name, radius=float(shape["radius"]), color=colour, opacity=opacity, **shading, **pose
        )
    if kind_of_shape == "cylinder":
        return scene.add_cylinder(
            name,
            radius=float(shape["radius"]),
            height=float(shape["length"]),
            color=colour,
            opacity=opacity,
            **shading,
            **pose,
        )
    if kind_of_shape == "capsule":
        vertices, faces = _capsule_mesh(float(shape["radius"]), float(shape["length"]))
        return scene.add_mesh_simple(
            name, vertices, faces, color=colour, opacity=opacity, **shading, **pose
        )
    if kind_of_shape == "mesh":
        return scene.add_mesh_simple(
            name,
            np.asarray(shape["vertices"], dtype=np.float32),
            np.asarray(shape["faces"], dtype=np.uint32),
            color=colour,
            opacity=opacity,
            side="double",
            **shading,
            **pose,
        )
    raise ValueError(f"part {part.get('name')!r}: unknown shape type {kind_of_shape!r}")


def _part_corners(part: dict[str, Any]) -> np.ndarray:
    """The corners of a part's local bounding box, in the world (``(8, 3)``)."""
    shape = part["shape"]
    kind = shape["type"]
    if kind == "box":
        half = np.asarray(shape["half_extents"], dtype=np.float64)
    elif kind == "sphere":
        half = np.full(3, float(shape["radius"]))
    elif kind in ("cylinder", "capsule"):
        r = float(shape["radius"])
        extra = r if kind == "capsule" else 0.0
        half = np.array([r, r, float(shape["length"]) / 2 + extra])
    else:
        verts = np.asarray(shape["vertices"], dtype=np.float64)
        half = np.abs(verts).max(axis=0)
    local = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    rot = viser.transforms.SO3(np.asarray(part.get("wxyz", (1.0, 0.0, 0.0, 0.0)), dtype=np.float64))
    return rot.apply(local) + np.asarray(part.get("position", (0.0, 0.0, 0.0)), dtype=np.float64)


def risk_colours(risk: np.ndarray, threshold: float) -> np.ndarray:
    """Blocker risk in ``[0, 1]`` -> RGB 0-255: green when low, orange halfway to ``threshold``, red at it."""
    x = np.clip(np.asarray(risk, dtype=np.float64) / max(threshold, 1e-6), 0.0, 1.0)[..., None]
    low = SAFE_RISK_COLOUR + (MID_RISK_COLOUR - SAFE_RISK_COLOUR) * np.clip(2 * x, 0, 1)
    high = MID_RISK_COLOUR + (HIGH_RISK_COLOUR - MID_RISK_COLOUR) * np.clip(2 * x - 1, 0, 1)
    return np.where(x < 0.5, low, high).astype(np.uint8)


class SceneView:
    """An env drawn in one viser scene: static parts once, body handles moved by :meth:`set_state`.

    Args:
        scene: where to draw (``client.scene`` or ``server.scene``).
        model: the env's geometry.
        root: scene-tree prefix; everything lives under it, so :meth:`remove` clears it in one call.
    """

    def __init__(self, scene: viser.SceneApi, model: EnvModel, root: str = "/env") -> None:
        self.scene = scene
        self.model = model
        self.root = root.rstrip("/")
        desc = model.description
        self._root_frame = scene.add_frame(self.root, show_axes=False)
        self.handles: dict[str, viser.SceneNodeHandle] = {}
        for part in desc.get("static", []):
            self.handles[part["name"]] = add_part(scene, f"{self.root}/static/{part['name']}", part)
        self.bodies: dict[str, viser.SceneNodeHandle] = {}
        for part in desc.get("bodies", []):
            self.bodies[part["name"]] = add_part(scene, f"{self.root}/bodies/{part['name']}", part)
        self.handles.update({f"bodies/{k}": v for k, v in self.bodies.items()})
        self.ground_z = self._ground_z(desc)
        cam = desc["camera"]
        self._extent = float(np.linalg.norm(np.subtract(cam["position"], cam["look_at"])))
        self.line_thickness = 0.004 * self._extent

    @staticmethod
    def _ground_z(desc: dict[str, Any]) -> float:
        tops = []
        for part in desc.get("static", []):
            if part.get("kind") == "plane":
                z = float(part.get("position", (0, 0, 0))[2])
                shape = part["shape"]
                tops.append(z + float(shape["half_extents"][2]) if shape["type"] == "box" else z)
        return max(tops) if tops else 0.0

    @property
    def overlay_z(self) -> float:
        """Height at which trails and rollout lines run: just above the ground."""
        return self.ground_z + 0.003 * self._extent

    def task_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned box ``(lo, hi)`` around the task: the static parts other than the ground plane
        (walls, obstacles, bar, block) and the bodies where they stand now."""
        parts = self.model.description.get("static", [])
        chosen = [p for p in parts if p.get("kind") != "plane"] or parts
        corners = [_part_corners(part) for part in chosen]
        corners += [np.asarray(h.position, dtype=np.float64)[None] for h in self.bodies.values()]
        if not corners:
            look_at = np.asarray(self.model.description["camera"]["look_at"], dtype=np.float64)
            return look_at - 0.5, look_at + 0.5
        pts = np.concatenate(corners, axis=0)
        return pts.min(axis=0), pts.max(axis=0)

    def framing(self, vertical_fov: float, aspect: float, margin: float = 1.08) -> tuple[np.ndarray, np.ndarray]:
        """Camera ``(position, look_at)``: the scene description's, moved closer when the task fits.

        The viewing direction is the description's (its camera position relative to its look-at
        point). The distance is the least at which every corner of :meth:`task_bounds` lies inside
        both the vertical and the horizontal field of view (times ``margin``), looking at the box's
        centre; when that is farther than the description's own camera (an arena much larger than
        the task, such as Ant's boundaries), the description's camera is used unchanged.
        """
        cam = self.model.description["camera"]
        offset = np.subtract(cam["position"], cam["look_at"]).astype(np.float64)
        described = float(np.linalg.norm(offset))
        back = offset / described
        up = np.asarray(self.model.description.get("up", (0.0, 0.0, 1.0)), dtype=np.float64)
        right = np.cross(up, back)
        if np.linalg.norm(right) < 1e-9:  # looking straight down the up axis
            right = np.cross((0.0, 1.0, 0.0), back)
        right /= np.linalg.norm(right)
        cam_up = np.cross(back, right)
        lo, hi = self.task_bounds()
        centre = (lo + hi) / 2
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        rel = corners - centre
        tan_v = np.tan(vertical_fov / 2)
        tan_h = tan_v * aspect
        need = rel @ back + np.maximum(np.abs(rel @ right) / tan_h, np.abs(rel @ cam_up) / tan_v)
        distance = margin * float(need.max())
        if distance >= described:
            return np.asarray(cam["position"], dtype=np.float64), np.asarray(cam["look_at"], dtype=np.float64)
        return centre + distance * back, centre

    def frame_camera(self, client: viser.ClientHandle) -> None:
        """Point ``client``'s camera along the scene description's view, close enough that the task
        fills the client's window (:meth:`framing` with the client's own field of view and aspect)."""
        up = tuple(self.model.description.get("up", (0.0, 0.0, 1.0)))
        camera = client.camera
        fov = float(camera.fov) if camera.fov > 0 else np.deg2rad(50.0)
        aspect = float(camera.aspect) if camera.aspect > 0 else 16 / 9
        position, look_at = self.framing(fov, aspect)
        camera.up_direction = up
        camera.position = tuple(position)
        camera.look_at = tuple(look_at)

    def set_poses(self, poses: dict[str, dict[str, Sequence[float]]]) -> None:
        """Move the bodies to ``poses`` (the output of ``scene_poses``)."""
        for name, pose in poses.items():
            handle = self.bodies.get(name)
            if handle is None:
                continue
            handle.position = tuple(pose["position"])
            handle.wxyz = tuple(pose["wxyz"])

    def set_state(self, obs: np.ndarray) -> None:
        """Move the bodies to where observation ``obs`` puts them."""
        self.set_poses(self.model.poses(obs))

    def lift(self, xy: np.ndarray, layer: int = 0) -> np.ndarray:
        """Ground-plane points ``(..., 2)`` -> 3D points ``(..., 3)`` at :attr:`overlay_z`; each
        ``layer`` up draws a little higher, so that overlapping lines stay visible."""
        xy = np.asarray(xy, dtype=np.float32)
        z = np.full(xy.shape[:-1] + (1,), self.overlay_z + layer * 0.002 * self._extent, dtype=np.float32)
        return np.concatenate([xy, z], axis=-1)

    def add_path(
        self,
        name: str,
        points: np.ndarray,
        colours: tuple[int, int, int] | np.ndarray,
        *,
        thickness: float | None = None,
    ) -> viser.SceneNodeHandle:
        """A polyline through ``points (T, 3)`` under ``root/name``; ``colours`` per point or one RGB."""
        points = np.asarray(points, dtype=np.float32)
        if points.shape[0] < 2:
            points = np.concatenate([points, points], axis=0)
        segments = np.stack([points[:-1], points[1:]], axis=1)
        if isinstance(colours, np.ndarray) and colours.ndim == 2:
            if len(colours) < 2:
                colours = np.concatenate([colours, colours], axis=0)
            seg_colours = np.stack([colours[:-1], colours[1:]], axis=1)
        else:
            seg_colours = np.asarray(colours, dtype=np.uint8)
        handle = self.scene.add_line_segments(
            f"{self.root}/{name}",
            segments,
            seg_colours,
            thickness=self.line_thickness if thickness is None else thickness,
        )
        self.handles[name] = handle
        return handle

    def add_points(
        self, name: str, points: np.ndarray, colours: np.ndarray | tuple[int, int, int], size: float
    ) -> viser.SceneNodeHandle:
        """Round markers at ``points (N, 3)`` under ``root/name``."""
        handle = self.scene.add_point_cloud(
            f"{self.root}/{name}",
            points=np.asarray(points, dtype=np.float32),
            colors=colours if not isinstance(colours, np.ndarray) else colours.astype(np.uint8),
            point_size=size,
            point_shape="circle",
        )
        self.handles[name] = handle
        return handle

    def remove(self) -> None:
        """Take everything this view drew out of the scene."""
        self._root_frame.remove()
        self.handles.clear()
        self.bodies.clear()
