"""What one client's 3D view shows: an env, a sequence of states to play, and a trail.

A stage owns a :class:`~labeling_ui.scene.SceneView` in the client's own scene and a
:class:`~labeling_ui.playback.Playback`; the poses of every frame are computed once when the states are
loaded, so moving the playhead only moves handles (viser's advice: keep the handles, set their poses).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import viser

from labeling_ui.playback import Playback
from labeling_ui.scene import TRAIL_COLOUR, SceneView, env_model


class Stage:
    """An env's states played in ``scene``.

    Args:
        scene: the client's scene.
        env_id: the env to draw.
        states: ``(n_frames, obs)``: frame ``i`` shows ``states[i]``.
        trail_start: the state before frame 0 (the episode's first ``s``), where the trail begins.
        root: scene-tree prefix.
        playback: reuse this playback (its speed and loop stay); a new one otherwise.
    """

    def __init__(
        self,
        scene: viser.SceneApi,
        env_id: str,
        states: np.ndarray,
        *,
        trail_start: np.ndarray | None = None,
        root: str = "/stage",
        playback: Playback | None = None,
    ) -> None:
        states = np.asarray(states, dtype=np.float32)
        if states.ndim != 2 or len(states) == 0:
            raise ValueError(f"states must be (n_frames, obs) with n_frames >= 1, got {states.shape}")
        self.env_id = env_id
        self.model = env_model(env_id)
        self.view = SceneView(scene, self.model, root=root)
        self.states = states
        self._poses = [self.model.poses(s) for s in states]
        path = states if trail_start is None else np.concatenate([trail_start[None], states], axis=0)
        self._trail_xyz = self.view.lift(self.model.planar(path))
        self._trail_offset = 0 if trail_start is None else 1
        self._trail = self.view.add_path("trail", self._trail_xyz[:2], TRAIL_COLOUR)
        if playback is None:
            playback = Playback(len(states))
        else:
            playback.load(len(states))
        self.playback = playback
        self.shown_frame = -1
        # Called with the frame each time show() puts a new one on screen (overlays that follow the playhead).
        self.on_frame: Callable[[int], None] | None = None
        self.show(0)

    @property
    def n_frames(self) -> int:
        return len(self.states)

    def show(self, frame: int) -> None:
        """Put the bodies where frame ``frame`` has them, draw the trail up to it, and tell :attr:`on_frame`."""
        frame = min(max(int(frame), 0), self.n_frames - 1)
        if frame == self.shown_frame:
            return
        self.view.set_poses(self._poses[frame])
        upto = frame + self._trail_offset + 1
        pts = self._trail_xyz[: max(upto, 2)]
        self._trail.points = np.stack([pts[:-1], pts[1:]], axis=1)
        self.shown_frame = frame
        if self.on_frame is not None:
            self.on_frame(frame)

    def frame_camera(self, client: viser.ClientHandle) -> None:
        """Frame the task in ``client``'s camera, as the scene description says."""
        self.view.frame_camera(client)

    def remove(self) -> None:
        """Clear this stage from the scene."""
        self.view.remove()
