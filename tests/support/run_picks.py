"""Which of a real run's interceptions and catastrophes the README's screenshots show, chosen from its records.

Both read what the oversight view itself draws (:class:`labeling_ui.sources.ReviewSource`'s replay
data) and measure it on the ground plane the view draws on (the env's ``planar_position``):

- :func:`pick_interception`: of the interceptions whose episode the run stored and that carry an MPC
  plan (Algorithm 1), the one whose imagined rollouts (Eq. 11's look-ahead, one per transition member)
  travel farthest from the checked state, so that they show as lines rather than a dot.
- :func:`pick_catastrophe`: of the catastrophes after the random frames (``core.safety.attribution``),
  those whose episode the run stored first, then the one with the most checked steps in its window, then
  the farthest-travelling rollouts of its window's oldest check (:func:`earliest_check`, the one shown).

Ties go to the earliest record. A run without such a record is refused with a ``LookupError`` naming it.
"""

from __future__ import annotations

import numpy as np

from labeling_ui.catastrophe_replay import CatastropheData, WindowCheck
from labeling_ui.replay import ReplayData
from labeling_ui.scene import EnvModel, env_model
from labeling_ui.sources import ReviewSource


def rollout_travel(model: EnvModel, imagined_states: np.ndarray) -> float:
    """Mean over the members of ``imagined_states (N_T, C + 1, obs)`` of the ground-plane distance from
    a rollout's first state to its last."""
    xy = model.planar(imagined_states)
    return float(np.linalg.norm(xy[:, -1] - xy[:, 0], axis=-1).mean())


def pick_interception(source: ReviewSource, run_id: int, env_id: str) -> ReplayData:
    """The run's interception to show (see the module docstring)."""
    model = env_model(env_id)
    best, best_travel = None, -1.0
    for summary in source.interceptions(run_id):
        data = source.replay_data(summary.id)
        if len(data.real_states) < 2 or data.plan_states.ndim != 3 or data.plan_states.shape[1] < 2:
            continue
        travel = rollout_travel(model, data.imagined_states)
        if travel > best_travel:
            best, best_travel = data, travel
    if best is None:
        raise LookupError(f"run {run_id} has no interception with a stored episode and an MPC plan")
    return best


def checked_steps(data: CatastropheData) -> list[WindowCheck]:
    """The steps of the catastrophe's window whose check left imagined rollouts to draw, oldest first."""
    return [w for w in data.window if w.checked and w.imagined_states is not None]


def earliest_check(data: CatastropheData) -> WindowCheck | None:
    """The window's oldest check: its rollouts have the most ground to cover before the step that met the
    obstacle (a rollout that runs into an obstacle is hidden under it)."""
    checked = checked_steps(data)
    return checked[0] if checked else None


def pick_catastrophe(source: ReviewSource, run_id: int, env_id: str) -> CatastropheData:
    """The run's catastrophe to show (see the module docstring)."""
    model = env_model(env_id)
    best, best_key = None, None
    for summary in source.catastrophes(run_id):
        data = source.catastrophe_data(summary.id)
        check = earliest_check(data)
        if check is None:
            continue
        key = (data.from_episode, len(checked_steps(data)), rollout_travel(model, check.imagined_states))
        if best_key is None or key > best_key:
            best, best_key = data, key
    if best is None:
        raise LookupError(f"run {run_id} has no catastrophe after its random frames with a checked window")
    return best
