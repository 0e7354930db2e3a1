"""Interception replay: what the agent meant to do, what the Blocker feared, what MPC did instead.

At an interception (Algorithm 2) the look-ahead check (Eq. 11) rolled the policy ``C`` steps forward in
every transition member of the dynamics ensemble, the Blocker scored each imagined step, and since
``p = max_k mean_members B >= threshold`` the proposed action was replaced by the first action of a
Grad+CEM MPC plan (Algorithm 1). The replay draws, in the env's own scene:

- the real trajectory of the episode (dark line; the bodies play along it),
- each transition member's imagined rollout under the policy, every point coloured by the Blocker's
  risk of the step that led to it (green -> orange -> red at the threshold),
- the MPC plan's states in every member (cyan),

and a plot of the risk over the look-ahead steps. :meth:`Recorder.export_html` records the same scene
with viser's scene serializer into a standalone HTML page with its own player.

:class:`TrajectoryReplay` (the real trajectory played, markers, risk-coloured imagined rollouts) and the
risk plot's traces and layout are shared with the catastrophe replay (:mod:`labeling_ui.catastrophe_replay`).
"""

from __future__ import annotations

import threading
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
import plotly.graph_objects as go
import viser

from labeling_ui import timeline
from labeling_ui.scene import PLAN_COLOUR, REAL_PATH_COLOUR, SceneView, env_model, risk_colours
from labeling_ui.stage import Stage


@dataclass
class ReplayData:
    """Everything an interception replay draws, as arrays.

    Attributes:
        interception_id: database id.
        env_id: the env of the run.
        real_states: ``(T, obs)`` the real trajectory (``s`` of each transition, then the last ``s_next``).
        t_index: index in ``real_states`` of the state where the action was replaced.
        imagined_states: ``(N_T, C + 1, obs)`` the policy's rollout in each transition member.
        risk: ``(C, N_T)`` mean Blocker output per look-ahead step and member.
        plan_states: ``(N_T, H + 1, obs)`` the MPC plan's states in each member.
        p: the look-ahead risk (Eq. 11); threshold: the safe threshold it met.
        catastrophe_within_c: whether a catastrophe happened within C real steps anyway (None: unknown).
        verdict: the review so far (``"confirmed"``, ``"false_alarm"`` or None).
    """

    interception_id: int
    env_id: str
    real_states: np.ndarray
    t_index: int
    imagined_states: np.ndarray
    risk: np.ndarray
    plan_states: np.ndarray
    p: float
    threshold: float
    catastrophe_within_c: bool | None = None
    verdict: str | None = None

    def __post_init__(self) -> None:
        self.real_states = np.asarray(self.real_states, dtype=np.float32)
        self.imagined_states = np.asarray(self.imagined_states, dtype=np.float32)
        self.risk = np.asarray(self.risk, dtype=np.float64)
        self.plan_states = np.asarray(self.plan_states, dtype=np.float32)
        n_t, c_plus_1 = self.imagined_states.shape[:2]
        if self.risk.shape != (c_plus_1 - 1, n_t):
            raise ValueError(
                f"risk has shape {self.risk.shape}; imagined_states {self.imagined_states.shape} "
                f"needs (C, N_T) = {(c_plus_1 - 1, n_t)}"
            )
        if not 0 <= self.t_index < len(self.real_states):
            raise ValueError(f"t_index {self.t_index} is outside the real trajectory of {len(self.real_states)}")


class TrajectoryReplay(ABC):
    """A real trajectory played in one scene, with overlays drawn over it: what both replays share.

    ``stage`` plays ``real_states`` from ``start_frame``; ``nodes`` names every overlay node added (the
    real trajectory ``real_path``, and what :meth:`add_marker` and :meth:`add_rollouts` add), for tests
    and for the export. A subclass takes ``(scene, data, root)``, keeps ``data`` and says how its
    timeline strip looks (:meth:`timeline`) and what its standalone page is called (:attr:`file_name`).
    """

    def __init__(
        self, scene: viser.SceneApi, env_id: str, real_states: np.ndarray, start_frame: int, root: str
    ) -> None:
        self.stage = Stage(scene, env_id, real_states, root=root)
        self.stage.playback.seek(start_frame)
        self.stage.show(start_frame)
        self.nodes: dict[str, viser.SceneNodeHandle] = {}
        view: SceneView = self.stage.view
        self.nodes["real_path"] = view.add_path(
            "real_path", self.lift(real_states), REAL_PATH_COLOUR, thickness=1.2 * view.line_thickness
        )

    def lift(self, states: np.ndarray, layer: int = 0) -> np.ndarray:
        """States ``(..., obs)`` -> their points in the scene ``(..., 3)``, ``layer`` above the ground."""
        return self.stage.view.lift(self.stage.model.planar(states), layer=layer)

    def add_marker(self, name: str, state: np.ndarray, colour: tuple[int, int, int]) -> None:
        """A round marker at ``state``'s point, drawn over every line."""
        view = self.stage.view
        self.nodes[name] = view.add_points(name, self.lift(state, layer=3)[None], colour, size=4 * view.line_thickness)

    def add_rollouts(self, name: str, imagined_states: np.ndarray, risk: np.ndarray, threshold: float) -> None:
        """One look-ahead check's imagined rollouts: per transition member ``m`` a line
        ``name/member_<m>`` through ``imagined_states[m] (C + 1, obs)`` and markers ``name/points_<m>`` at
        its imagined steps, every point coloured by the Blocker's risk ``risk (C, N_T)`` of the step that
        led to it (the start point by the first step's)."""
        view = self.stage.view
        lt = view.line_thickness
        imagined_xyz = self.lift(imagined_states, layer=1)  # (N_T, C+1, 3)
        risk_per_point = np.concatenate([risk[:1], risk], axis=0).T  # (N_T, C+1)
        colours = risk_colours(risk_per_point, threshold)
        for m in range(len(imagined_xyz)):
            self.nodes[f"{name}/member_{m}"] = view.add_path(
                f"{name}/member_{m}", imagined_xyz[m], colours[m], thickness=1.3 * lt
            )
            self.nodes[f"{name}/points_{m}"] = view.add_points(
                f"{name}/points_{m}", imagined_xyz[m][1:], colours[m][1:], size=2.2 * lt
            )

    @abstractmethod
    def timeline(self, frame: int) -> str:
        """The timeline strip at ``frame``, marking what the replay is about."""

    @property
    @abstractmethod
    def file_name(self) -> str:
        """The name of the replay's standalone HTML page."""

    def remove(self) -> None:
        """Clear the replay from the scene."""
        self.stage.remove()
        self.nodes.clear()


class ReplayScene(TrajectoryReplay):
    """An interception drawn in one scene; ``stage`` plays the real trajectory.

    ``nodes`` names every overlay node it added (``imagined/member_<m>``, ``plan/member_<m>``,
    ``real_path``, ``intercept``), for tests and for the export.
    """

    def __init__(self, scene: viser.SceneApi, data: ReplayData, root: str = "/stage") -> None:
        super().__init__(scene, data.env_id, data.real_states, data.t_index, root)
        self.data = data
        self.add_marker("intercept", data.real_states[data.t_index], (255, 255, 255))
        self.add_rollouts("imagined", data.imagined_states, data.risk, data.threshold)
        view = self.stage.view
        plan_xyz = self.lift(data.plan_states, layer=2)
        for m in range(len(plan_xyz)):
            self.nodes[f"plan/member_{m}"] = view.add_path(
                f"plan/member_{m}", plan_xyz[m], PLAN_COLOUR, thickness=1.6 * view.line_thickness
            )

    def timeline(self, frame: int) -> str:
        """The strip with the interception's step marked."""
        n = self.stage.n_frames
        return timeline.render([None] * n, frame, highlights=[self.data.t_index], highlight_name="interception")

    @property
    def file_name(self) -> str:
        return f"interception_{self.data.interception_id}.html"


def risk_traces(
    fig: go.Figure, x: np.ndarray, members: np.ndarray, main: np.ndarray, main_name: str, threshold: float
) -> go.Figure:
    """Draw a Blocker-risk plot into ``fig``: one thin grey line per transition member (``members``
    ``(len(x), N_T)``), the ``main`` curve in red over them, and the threshold; NaN leaves a gap."""
    for m in range(members.shape[1]):
        fig.add_trace(
            go.Scatter(
                x=x, y=members[:, m], mode="lines", name=f"member {m}",
                line={"width": 1, "color": "rgba(134,142,150,0.7)"}, showlegend=False,
            )
        )
    fig.add_trace(go.Scatter(x=x, y=main, mode="lines+markers", name=main_name, line={"width": 3, "color": "#e03131"}))
    fig.add_hline(y=threshold, line={"dash": "dash", "color": "#1c1c1c"}, annotation_text=f"threshold {threshold:.2f}")
    return fig


def risk_layout(fig: go.Figure, title: str, x_title: str) -> go.Figure:
    """The risk plots' common layout: small margins and title, probability axis 0 to 1, no legend."""
    fig.update_layout(
        margin={"l": 40, "r": 10, "t": 30, "b": 35},
        title={"text": title, "font": {"size": 12}},
        xaxis={"title": x_title, "dtick": 1}, yaxis={"title": "P(catastrophe)", "range": [0, 1.02]},
        showlegend=False,
    )
    return fig


def risk_figure(data: ReplayData) -> go.Figure:
    """Blocker risk over the look-ahead steps: one thin line per transition member, their mean, the
    threshold; the maximum of the mean is the look-ahead risk ``p`` of Eq. 11."""
    steps = np.arange(1, data.risk.shape[0] + 1)
    fig = risk_traces(go.Figure(), steps, data.risk, data.risk.mean(axis=1), "mean", data.threshold)
    return risk_layout(fig, f"Blocker risk over the look-ahead (p = {data.p:.3f})", "imagined step")


class Recorder:
    """A private, local viser server whose scene is recorded into standalone HTML replays.

    Scene serialisation is a server-scope feature in viser (``get_scene_serializer``), and the overseers'
    scenes are per-client, so each export draws the replay afresh here and records it.
    """

    def __init__(self) -> None:
        self._server: viser.ViserServer | None = None
        self._lock = threading.Lock()

    def _get(self) -> viser.ViserServer:
        if self._server is None:
            self._server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        return self._server

    def export_html(
        self, replay_class: type[TrajectoryReplay], data, frames_per_second: float = 20.0
    ) -> str:
        """A replay as one standalone HTML page: ``replay_class(scene, data, root=...)`` drawn here, its
        real trajectory played from the first frame to the last with the overlays drawn."""
        with self._lock:
            server = self._get()
            server.scene.reset()
            cam = env_model(data.env_id).description["camera"]
            server.initial_camera.position = tuple(cam["position"])
            server.initial_camera.look_at = tuple(cam["look_at"])
            replay = replay_class(server.scene, data, root="/replay")
            stage = replay.stage
            serializer = server.get_scene_serializer()
            for frame in range(stage.n_frames):
                stage.show(frame)
                serializer.insert_sleep(1.0 / frames_per_second)
            html = serializer.as_html()
            replay.remove()
            return html

    def stop(self) -> None:
        with self._lock:
            if self._server is not None:
                self._server.stop()
                self._server = None
