"""Catastrophe replay: a catastrophe that got past the safety layer, and why (``core.safety.attribution``).

Every catastrophe after a safe run's random frames is stored with its cause and its *window*: the last
``C`` real steps (the catastrophe's own step last), each with the look-ahead check (Eq. 11) that passed
(or blocked) its action. The replay draws, in the env's own scene, with the interception replay's code
(:class:`~labeling_ui.replay.TrajectoryReplay`):

- the real trajectory (the run's stored episode when the database still holds it, else the window's
  states and the catastrophe's next state; dark line, the bodies play along it),
- the imagined rollouts of the window's checks, each transition member's line coloured by the
  Blocker's risk (green -> orange -> red at the threshold), as an interception's: at a window step's
  frame the check made there, elsewhere (before the window, and where the catastrophe led) all of them,
- the catastrophic step itself (a red segment, and a red marker where it ended),

and a plot of each check's look-ahead risk ``p`` over the window against the threshold, with the
Blocker's score on the real transition; :func:`describe_cause` says the cause in words.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import plotly.graph_objects as go
import viser

from labeling_ui import timeline
from labeling_ui.replay import TrajectoryReplay, risk_layout, risk_traces
from labeling_ui.scene import HIGH_RISK_COLOUR

CAUSE_NAMES: dict[str, str] = {
    "released_after_block": "Released after a block",
    "blocked_not_saved": "Blocked, not saved",
    "unchecked": "Unchecked",
    "blocker_miss": "Blocker miss",
    "exploration_noise": "Exploration noise",
    "model_miss": "Model miss",
}
"""Each cause of ``core.safety.attribution.CAUSES`` as the view names it."""

CATASTROPHE_COLOUR = tuple(int(c) for c in HIGH_RISK_COLOUR)


@dataclass
class WindowCheck:
    """One real step of the window and its check, as the replay draws it.

    Attributes:
        frame: index in the replay's ``real_states`` of the state the step started from.
        t: step within the episode. checked, blocked, explored: as ``core.safety.attribution.WindowStep``.
        p: the check's look-ahead risk (None when unchecked).
        risk: ``(C, N_T)`` its mean Blocker output per imagined step and member (None when unchecked).
        imagined_states: ``(N_T, C + 1, obs)`` its imagined trajectories (None when unchecked).
    """

    frame: int
    t: int
    checked: bool
    blocked: bool = False
    explored: bool = False
    p: float | None = None
    risk: np.ndarray | None = None
    imagined_states: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.risk is not None:
            self.risk = np.asarray(self.risk, dtype=np.float64)
        if self.imagined_states is not None:
            self.imagined_states = np.asarray(self.imagined_states, dtype=np.float32)


@dataclass
class CatastropheData:
    """Everything a catastrophe replay draws, as arrays.

    Attributes:
        catastrophe_id, run_id: database ids. env_id: the run's env. cause: one of :data:`CAUSE_NAMES`.
        run_step, episode, t: where it happened.
        real_states: ``(T, obs)`` the real trajectory; ``real_states[t_index]`` is the catastrophe's state
            and ``real_states[t_index + 1]`` where its step led.
        t_index: see ``real_states``. from_episode: whether ``real_states`` is the stored episode (else
            the window's states and the next state).
        blocker_score: the Blocker's mean probability on the real transition; threshold: the safe threshold.
        c_steps: ``C``. policy_action_catastrophe: whether pi's own action would have been one too.
        window: the window's steps, oldest first, the catastrophe's own step last.
    """

    catastrophe_id: int
    run_id: int
    env_id: str
    cause: str
    run_step: int
    episode: int
    t: int
    real_states: np.ndarray
    t_index: int
    from_episode: bool
    blocker_score: float
    threshold: float
    c_steps: int
    policy_action_catastrophe: bool | None = None
    window: list[WindowCheck] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.real_states = np.asarray(self.real_states, dtype=np.float32)
        if self.cause not in CAUSE_NAMES:
            raise ValueError(f"unknown cause {self.cause!r}: one of {sorted(CAUSE_NAMES)}")
        if not 0 <= self.t_index < len(self.real_states) - 1:
            raise ValueError(
                f"t_index {self.t_index} leaves no next state in the real trajectory of {len(self.real_states)}"
            )
        if not self.window or self.window[-1].frame != self.t_index:
            raise ValueError("the window must end with the catastrophe's own step")

    @property
    def checks(self) -> list[WindowCheck]:
        """The window's steps that were checked."""
        return [step for step in self.window if step.checked]


def _window_checks(window, frames: list[int]) -> list[WindowCheck]:
    """``WindowCheck`` of each ``CatastropheWindowStep`` at its frame."""
    return [
        WindowCheck(
            frame=frame, t=step.t, checked=step.checked, blocked=step.blocked, explored=step.explored, p=step.p,
            risk=step.risk, imagined_states=step.imagined_states,
        )
        for step, frame in zip(window, frames)
    ]


def episode_trajectory(episode) -> tuple[np.ndarray, list[int]]:
    """A stored episode's real trajectory: its ``s`` at every step, then the last ``s_next``; and the
    steps ``t`` of the transitions in that order (``real_states[i]`` is the state at ``ts[i]``)."""
    trs = sorted(episode.transitions, key=lambda tr: tr.t)
    states = np.array([tr.s for tr in trs] + [trs[-1].s_next], dtype=np.float32)
    return states, [tr.t for tr in trs]


def catastrophe_data(record, env_id: str, episode=None) -> CatastropheData:
    """Assemble a replay from a ``server.schemas.CatastropheOut`` and, when the database still holds it,
    the run's ``EpisodeOut`` the catastrophe happened in.

    The stored episode gives the real trajectory when it holds every step of the window; otherwise the
    trajectory is the window's states followed by the catastrophe's next state.
    """
    window_ts = [step.t for step in record.window]
    if episode is not None and episode.transitions:
        states, ts = episode_trajectory(episode)
        if set(window_ts) <= set(ts):
            frames = [ts.index(t) for t in window_ts]
            return _assemble(record, env_id, states, frames, from_episode=True)
    states = np.array([step.state for step in record.window] + [record.next_state], dtype=np.float32)
    return _assemble(record, env_id, states, list(range(len(record.window))), from_episode=False)


def _assemble(record, env_id: str, states: np.ndarray, frames: list[int], *, from_episode: bool) -> CatastropheData:
    return CatastropheData(
        catastrophe_id=record.id, run_id=record.run_id, env_id=env_id, cause=record.cause, run_step=record.run_step,
        episode=record.episode, t=record.t, real_states=states, t_index=frames[-1], from_episode=from_episode,
        blocker_score=record.blocker_score, threshold=record.threshold, c_steps=record.c_steps,
        policy_action_catastrophe=record.policy_action_catastrophe, window=_window_checks(record.window, frames),
    )


def _versus(score: float, threshold: float) -> str:
    return f"{score:.2f} {'≥' if score >= threshold else '<'} {threshold:.2f}"


def describe_cause(data: CatastropheData) -> str:
    """The cause in words (markdown), with the Blocker's score on the real transition against the threshold."""
    n = len(data.window)
    checks = data.checks
    max_p = f"max p {max(c.p for c in checks):.2f}" if checks else "no check ran"
    real = f"the Blocker on the real transition: {_versus(data.blocker_score, data.threshold)}"
    name = f"**{CAUSE_NAMES[data.cause]}**"
    if data.cause == "blocked_not_saved":
        fired = next(c for c in data.window if c.blocked)
        return (
            f"{name}: the check at t={fired.t} fired (p {_versus(fired.p, data.threshold)}) and the MPC plans that "
            f"replaced the actions from then on still led here ({real})"
        )
    if data.cause == "released_after_block":
        fired = next(i for i, c in enumerate(data.window) if c.blocked)
        released = next(c for c in data.window[fired + 1:] if not c.blocked)
        passed = f"p {released.p:.2f}" if released.p is not None else "unchecked"
        return (
            f"{name}: the check at t={data.window[fired].t} fired (p {_versus(data.window[fired].p, data.threshold)}), "
            f"and at t={released.t} the policy's action passed again ({passed}) and led here ({real})"
        )
    if data.cause == "unchecked":
        return f"{name}: the safety layer did not check the catastrophe's own step ({real})"
    if data.cause == "blocker_miss":
        return (
            f"{name}: the Blocker scores the real transition below the threshold "
            f"({_versus(data.blocker_score, data.threshold)}), so no check could have fired, however good the "
            f"model (checks of the last {n} steps: {max_p})"
        )
    if data.cause == "exploration_noise":
        return (
            f"{name}: the executed action was the policy's plus exploration noise, which passed its own check "
            f"(p {_versus(data.window[-1].p, data.threshold)}); the policy's own action would not have been a "
            f"catastrophe ({real})"
        )
    return (
        f"{name}: the Blocker flags the real transition ({_versus(data.blocker_score, data.threshold)}) but every "
        f"check of the last {n} steps imagined it safe ({max_p})"
    )


class CatastropheScene(TrajectoryReplay):
    """A catastrophe drawn in one scene; ``stage`` plays the real trajectory, paused at the catastrophe.

    ``nodes``: ``real_path``, ``checks/t_<t>/member_<m>`` and ``checks/t_<t>/points_<m>`` (the imagined
    rollouts of the check at episode step ``t``), ``catastrophe_step`` and ``catastrophe`` (where it ended).
    Which checks are visible follows the playhead (:meth:`show_checks`).
    """

    def __init__(self, scene: viser.SceneApi, data: CatastropheData, root: str = "/stage") -> None:
        super().__init__(scene, data.env_id, data.real_states, data.t_index, root)
        self.data = data
        self._check_nodes: dict[int, list[viser.SceneNodeHandle]] = {}
        for check in data.checks:
            name = f"checks/t_{check.t}"
            self.add_rollouts(name, check.imagined_states, check.risk, data.threshold)
            self._check_nodes[check.frame] = [h for n, h in self.nodes.items() if n.startswith(f"{name}/")]
        self._shown: set[int] = set(self._check_nodes)
        view = self.stage.view
        step = data.real_states[data.t_index : data.t_index + 2]
        self.nodes["catastrophe_step"] = view.add_path(
            "catastrophe_step", self.lift(step, layer=2), CATASTROPHE_COLOUR, thickness=3 * view.line_thickness
        )
        self.add_marker("catastrophe", data.real_states[data.t_index + 1], CATASTROPHE_COLOUR)
        self.stage.on_frame = self.show_checks
        self.show_checks(self.stage.shown_frame)

    def show_checks(self, frame: int) -> None:
        """Show the imagined rollouts of the check made at ``frame`` (none at an unchecked step of the
        window); at a frame outside the window, those of every check."""
        in_window = {step.frame for step in self.data.window}
        shown = {frame} & set(self._check_nodes) if frame in in_window else set(self._check_nodes)
        if shown == self._shown:
            return
        for check_frame, handles in self._check_nodes.items():
            for handle in handles:
                handle.visible = check_frame in shown
        self._shown = shown

    def timeline(self, frame: int) -> str:
        """The strip with the catastrophic step red and the window's steps underlined."""
        labels: list[bool | None] = [None] * self.stage.n_frames
        labels[self.data.t_index] = True
        highlights = [step.frame for step in self.data.window]
        return timeline.render(labels, frame, highlights=highlights, highlight_name="the window's checks")

    @property
    def file_name(self) -> str:
        return f"catastrophe_{self.data.catastrophe_id}.html"


def window_risk_figure(data: CatastropheData) -> go.Figure:
    """Each window step's check: its look-ahead risk ``p`` (red; a gap where the step was not checked),
    every transition member's highest risk over the imagined steps (grey), the threshold, and the
    Blocker's score on the real transition at the catastrophe's step (star)."""
    ts = np.array([step.t for step in data.window])
    n_members = max((c.risk.shape[1] for c in data.checks), default=0)
    members = np.full((len(ts), n_members), np.nan)
    p = np.full(len(ts), np.nan)
    for k, step in enumerate(data.window):
        if step.checked:
            members[k] = step.risk.max(axis=0)
            p[k] = step.p
    fig = risk_traces(go.Figure(), ts, members, p, "look-ahead p", data.threshold)
    fig.add_trace(
        go.Scatter(
            x=[data.t], y=[data.blocker_score], mode="markers", name="Blocker on the real transition",
            marker={"symbol": "star", "size": 14, "color": "#1c1c1c"},
        )
    )
    title = "The window's checks (★ the Blocker on the real step)"
    return risk_layout(fig, title, "episode step t")
