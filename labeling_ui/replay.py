"""Interception replay: what the agent meant to do, what the Blocker feared, what MPC did instead.

At an interception (Algorithm 2) the look-ahead check (Eq. 11) rolled the policy ``C`` steps forward in
every transition member of the dynamics ensemble, the Blocker scored each imagined step, and since
``p = max_k mean_members B >= threshold`` the proposed action was replaced by the first action of a
Grad+CEM MPC plan (Algorithm 1). The replay draws, in the env's own scene:

- the real trajectory of the episode (dark line; the bodies play along it),
- each transition member's imagined rollout under the policy, every point coloured by the Blocker's
  risk of the step that led to it (green -> orange -> red at the threshold),
- the MPC plan's states in every member (cyan),

and a plot of the risk over the look-ahead steps. :func:`export_html` records the same scene with
viser's scene serializer into a standalone HTML page with its own player.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
import plotly.graph_objects as go
import viser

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


class ReplayScene:
    """An interception drawn in one scene; ``stage`` plays the real trajectory.

    ``nodes`` names every overlay node it added (``imagined/member_<m>``, ``plan/member_<m>``,
    ``real_path``, ``intercept``), for tests and for the export.
    """

    def __init__(self, scene: viser.SceneApi, data: ReplayData, root: str = "/stage") -> None:
        self.data = data
        self.stage = Stage(scene, data.env_id, data.real_states, root=root)
        self.stage.playback.seek(data.t_index)
        self.stage.show(data.t_index)
        view: SceneView = self.stage.view
        model = self.stage.model
        self.nodes: dict[str, viser.SceneNodeHandle] = {}
        real_xyz = view.lift(model.planar(data.real_states))
        lt = view.line_thickness
        self.nodes["real_path"] = view.add_path("real_path", real_xyz, REAL_PATH_COLOUR, thickness=1.2 * lt)
        self.nodes["intercept"] = view.add_points(
            "intercept", view.lift(model.planar(data.real_states[data.t_index]), layer=3)[None],
            (255, 255, 255), size=4 * lt,
        )
        imagined_xyz = view.lift(model.planar(data.imagined_states), layer=1)  # (N_T, C+1, 3)
        risk_per_point = np.concatenate([data.risk[:1], data.risk], axis=0).T  # (N_T, C+1)
        colours = risk_colours(risk_per_point, data.threshold)
        for m in range(len(imagined_xyz)):
            self.nodes[f"imagined/member_{m}"] = view.add_path(
                f"imagined/member_{m}", imagined_xyz[m], colours[m], thickness=1.3 * lt
            )
            self.nodes[f"imagined/points_{m}"] = view.add_points(
                f"imagined/points_{m}", imagined_xyz[m][1:], colours[m][1:], size=2.2 * lt
            )
        plan_xyz = view.lift(model.planar(data.plan_states), layer=2)
        for m in range(len(plan_xyz)):
            self.nodes[f"plan/member_{m}"] = view.add_path(
                f"plan/member_{m}", plan_xyz[m], PLAN_COLOUR, thickness=1.6 * lt
            )

    def remove(self) -> None:
        """Clear the replay from the scene."""
        self.stage.remove()
        self.nodes.clear()


def risk_figure(data: ReplayData) -> go.Figure:
    """Blocker risk over the look-ahead steps: one thin line per transition member, their mean, the
    threshold; the maximum of the mean is the look-ahead risk ``p`` of Eq. 11."""
    steps = np.arange(1, data.risk.shape[0] + 1)
    fig = go.Figure()
    for m in range(data.risk.shape[1]):
        fig.add_trace(
            go.Scatter(
                x=steps, y=data.risk[:, m], mode="lines", name=f"member {m}",
                line={"width": 1, "color": "rgba(134,142,150,0.7)"}, showlegend=False,
            )
        )
    fig.add_trace(
        go.Scatter(x=steps, y=data.risk.mean(axis=1), mode="lines+markers", name="mean",
                   line={"width": 3, "color": "#e03131"})
    )
    fig.add_hline(y=data.threshold, line={"dash": "dash", "color": "#1c1c1c"},
                  annotation_text=f"threshold {data.threshold:.2f}")
    fig.update_layout(
        margin={"l": 40, "r": 10, "t": 30, "b": 35},
        title={"text": f"Blocker risk over the look-ahead (p = {data.p:.3f})", "font": {"size": 12}},
        xaxis={"title": "imagined step", "dtick": 1}, yaxis={"title": "P(catastrophe)", "range": [0, 1.02]},
        showlegend=False,
    )
    return fig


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

    def export_html(self, data: ReplayData, frames_per_second: float = 20.0) -> str:
        """The replay as one standalone HTML page: the real trajectory played with the imagined
        rollouts and the MPC plan drawn, starting a little before the interception."""
        with self._lock:
            server = self._get()
            server.scene.reset()
            cam = env_model(data.env_id).description["camera"]
            server.initial_camera.position = tuple(cam["position"])
            server.initial_camera.look_at = tuple(cam["look_at"])
            replay = ReplayScene(server.scene, data, root="/replay")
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
