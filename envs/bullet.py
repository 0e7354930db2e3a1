"""PyBullet plumbing shared by Reacher and Ant: one DIRECT client per env, scenes read from the simulation.

Shapes and colours of every drawn part come from ``getVisualShapeData`` and poses from
``getBasePositionAndOrientation`` / ``getLinkStates``, so the 3D view draws exactly what PyBullet
simulates. One quirk of PyBullet's MJCF importer is handled here: a ``fromto`` capsule is reported
with an identity local frame, although its axis runs along the ``fromto`` direction. The importer
centres such a link's inertial frame on the capsule, so the axis is the direction from the link frame
to the centre of mass (``getDynamicsInfo``'s local inertial position), whose length is half the
capsule's; :func:`visual_parts` checks that and raises if a model breaks the rule.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import pybullet
import pybullet_data
from pybullet_utils.bullet_client import BulletClient

MJCF_DIR = os.path.join(pybullet_data.getDataPath(), "mjcf")


def direct_client() -> BulletClient:
    """A new PyBullet physics server in DIRECT mode (no GUI, no shared memory)."""
    return BulletClient(connection_mode=pybullet.DIRECT)


def load_mjcf(client: BulletClient, name: str, self_collision: bool = False) -> tuple[int, ...]:
    """Load ``pybullet_data/mjcf/<name>`` and return the ids of the bodies it created."""
    flags = 0
    if self_collision:
        flags = pybullet.URDF_USE_SELF_COLLISION | pybullet.URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS
    return tuple(client.loadMJCF(os.path.join(MJCF_DIR, name), flags=flags))


def wxyz(xyzw) -> list[float]:
    """PyBullet's ``[x, y, z, w]`` quaternion as the scene format's ``[w, x, y, z]``."""
    return [float(xyzw[3]), float(xyzw[0]), float(xyzw[1]), float(xyzw[2])]


def _z_to(direction: np.ndarray) -> tuple[float, float, float, float]:
    """The ``xyzw`` quaternion turning local +z onto the unit vector ``direction``."""
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, direction)
    s = float(np.linalg.norm(axis))
    c = float(np.dot(z, direction))
    if s < 1e-12:
        return (0.0, 0.0, 0.0, 1.0) if c > 0 else (1.0, 0.0, 0.0, 0.0)
    axis = axis / s
    half = np.arctan2(s, c) / 2.0
    return (*(axis * np.sin(half)).tolist(), float(np.cos(half)))


@dataclass(frozen=True)
class VisualPart:
    """One drawn shape of a PyBullet body: which link carries it, its shape and its local frame."""

    name: str
    kind: str
    body: int
    link: int  # -1 for the base
    shape: dict
    local_position: tuple[float, float, float]
    local_xyzw: tuple[float, float, float, float]
    color: list[float]


def _shape(client: BulletClient, body: int, link: int, geom: int, dims, plane_half_extents):
    """Convert PyBullet's geometry type and dimensions to the scene format; also the extra local
    rotation the shape needs (only MJCF ``fromto`` capsules and cylinders need one)."""
    if geom == pybullet.GEOM_SPHERE:
        return {"type": "sphere", "radius": float(dims[0])}, (0.0, 0.0, 0.0, 1.0)
    if geom == pybullet.GEOM_BOX:
        return {"type": "box", "half_extents": [float(d) / 2 for d in dims]}, (0.0, 0.0, 0.0, 1.0)
    if geom == pybullet.GEOM_PLANE:
        if plane_half_extents is None:
            raise ValueError(f"body {body} has a plane; give its drawn half extents")
        return {"type": "box", "half_extents": list(plane_half_extents)}, (0.0, 0.0, 0.0, 1.0)
    if geom in (pybullet.GEOM_CAPSULE, pybullet.GEOM_CYLINDER):
        length, radius = float(dims[0]), float(dims[1])
        kind = "capsule" if geom == pybullet.GEOM_CAPSULE else "cylinder"
        rotation = (0.0, 0.0, 0.0, 1.0)
        offset = np.asarray(client.getDynamicsInfo(body, link)[3], dtype=np.float64)
        if link >= 0 and np.linalg.norm(offset) > 1e-9:
            if abs(2 * np.linalg.norm(offset) - length) > 1e-4:
                raise ValueError(
                    f"body {body} link {link}: a {kind} of length {length} whose inertial offset "
                    f"{offset.tolist()} is not half its length; cannot place its axis"
                )
            rotation = _z_to(offset / np.linalg.norm(offset))
        return {"type": kind, "radius": radius, "length": length}, rotation
    raise ValueError(f"body {body} link {link}: geometry type {geom} cannot be drawn")


def visual_parts(
    client: BulletClient,
    body: int,
    names: dict[int, str],
    kind: str,
    plane_half_extents: tuple[float, float, float] | None = None,
) -> list[VisualPart]:
    """The drawn shapes of ``body`` whose link index is a key of ``names`` (``-1``: the base).

    Args:
        client: the simulation holding ``body``.
        body: a body id.
        names: link index -> part name; links not named are not drawn.
        kind: the scene kind of every part ("agent", "obstacle", ...).
        plane_half_extents: how large to draw a plane (planes are infinite in PyBullet).

    Returns:
        One :class:`VisualPart` per drawn shape, in link order.
    """
    parts = []
    for row in client.getVisualShapeData(body):
        link = row[1]
        if link not in names:
            continue
        shape, rotation = _shape(client, body, link, row[2], row[3], plane_half_extents)
        _, local_xyzw = client.multiplyTransforms((0, 0, 0), row[6], (0, 0, 0), rotation)
        parts.append(
            VisualPart(
                name=names[link],
                kind=kind,
                body=body,
                link=link,
                shape=shape,
                local_position=tuple(row[5]),
                local_xyzw=tuple(local_xyzw),
                color=[float(c) for c in row[7][:3]],
            )
        )
    missing = set(names) - {p.link for p in parts}
    if missing:
        raise ValueError(f"body {body} has no visual shape on links {sorted(missing)}")
    return parts


def part_poses(client: BulletClient, parts: list[VisualPart]) -> dict[str, dict]:
    """World poses (scene format) of ``parts`` in the client's current state.

    Link frames come from one batched ``getLinkStates`` per body (centre-of-mass frames, which is
    what ``getVisualShapeData``'s local frames are relative to).
    """
    frames: dict[tuple[int, int], tuple] = {}
    by_body: dict[int, list[int]] = {}
    for part in parts:
        by_body.setdefault(part.body, []).append(part.link)
    for body, links in by_body.items():
        if -1 in links:
            frames[(body, -1)] = client.getBasePositionAndOrientation(body)
        child_links = sorted({link for link in links if link >= 0})
        if child_links:
            states = client.getLinkStates(body, child_links, computeForwardKinematics=True)
            for link, state in zip(child_links, states):
                frames[(body, link)] = (state[0], state[1])
    poses = {}
    for part in parts:
        pos, orn = frames[(part.body, part.link)]
        world_pos, world_orn = client.multiplyTransforms(pos, orn, part.local_position, part.local_xyzw)
        poses[part.name] = {"position": [float(v) for v in world_pos], "wxyz": wxyz(world_orn)}
    return poses


def scene_part(part: VisualPart, pose: dict) -> dict:
    """A ``Part`` of docs/interfaces.md from a visual part and its pose."""
    return {
        "name": part.name,
        "kind": part.kind,
        "shape": part.shape,
        "position": pose["position"],
        "wxyz": pose["wxyz"],
        "color": part.color,
    }
