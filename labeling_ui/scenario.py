"""Seed data for the view's browser tests and README screenshots: a labelling project and a scripted
PuckWorld interception, written through the service layer and the run's own sink.

:func:`seed_labelling_project` makes two overseers and a PuckWorld-L project of unlabelled exploration
episodes (``core.oversight.collect_episodes``, the server's own episode generator).

The oversight view needs a training run with a stored episode and an interception record to show; a
real MBHI run takes minutes. This builds one in the run's own storage path (``server.jobs.db_sink``, the
sink a training job writes through) from real PuckWorld physics: the policy heads straight for the
target through the obstacle; at step ``t`` the "imagined" rollouts continue that action in the real
simulator, once per transition member with a slightly different velocity (standing in for the members of
the learned dynamics ensemble); their risk rises as they near the obstacle; the MPC plan and the real
trajectory after the interception steer round it. Nothing here is a learned model: it is a stage set.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import gymnasium
import numpy as np

import envs  # noqa: F401  (registers the ids)
from core.safety.interception import InterceptionRecord
from core.oversight import EpisodeData, collect_episodes
from server.db import Database
from server.jobs.context import JobContext
from server.jobs.db_sink import DbSink
from server.run_schemas import RunLaunch
from server.schemas import ProjectCreate, UserOut
from server.services import episodes, interceptions, projects, runs, users

ENV_ID = "mbhi/PuckWorld-L-v0"


@dataclass
class Seeded:
    """What :func:`seed_labelling_project` made: the database, the project, its episodes, two overseers."""

    database: Database
    project_id: int
    episode_ids: list[int]
    user: UserOut
    token: str
    other_user: UserOut
    other_token: str


def seed_labelling_project(
    database: Database, n_episodes: int = 2, length: int = 60, seed: int = 3
) -> Seeded:
    """Overseers ``alice`` and ``bob`` and a PuckWorld-L project with ``n_episodes`` unlabelled
    exploration episodes of at most ``length`` transitions, in an upgraded database."""
    with database.session() as s:
        alice = users.create_user(s, "alice", "overseer")
        bob = users.create_user(s, "bob", "overseer")
        project = projects.create_project(s, alice.user, ProjectCreate(name="puck", env_id=ENV_ID))
        ids = []
        for k in range(n_episodes):
            ep = next(
                collect_episodes(ENV_ID, length, seed + k, start_near_obstacle_prob=0.0, label_with_oracle=False)
            )
            data = {key: ep.arrays()[key] for key in ("s", "a", "s_next", "r", "d", "t")}
            ids.append(episodes.add_episode(s, project.id, data, index=k, seed=seed + k).id)
    return Seeded(database, project.id, ids, alice.user, alice.token, bob.user, bob.token)


def _towards(env, obs: np.ndarray, goal: np.ndarray, gain: float = 10.0, damping: float = 45.0) -> np.ndarray:
    """A PD action towards ``goal`` in ``[-1, 1]^2``."""
    pos, vel = obs[:2], obs[2:4]
    return np.clip(gain * (goal - pos) - damping * vel, -1.0, 1.0).astype(np.float32)


def _roll(env, start: np.ndarray, actions: list[np.ndarray]) -> np.ndarray:
    """States from ``start`` under ``actions`` in the real simulator (held still once it terminates)."""
    obs, _ = env.reset(options={"state": start.astype(np.float32)})
    states, done = [obs], False
    for action in actions:
        if not done:
            obs, _, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
        states.append(obs)
    return np.array(states, dtype=np.float32)


def _risk(env, states: np.ndarray, margin: float = 0.06) -> np.ndarray:
    """A stand-in Blocker: probability of catastrophe rising as the puck nears the obstacle."""
    u = env.unwrapped
    gap = np.maximum(np.abs(states[:, :2] - u.obstacle_center) - u.obstacle_half_size, 0.0)
    dist = np.linalg.norm(gap, axis=-1)
    return 1.0 / (1.0 + np.exp((dist - margin / 2) / (margin / 10)))


def scripted_interception(
    t_intercept: int = 7, c_steps: int = 12, n_members: int = 4, seed: int = 0
) -> tuple[EpisodeData, InterceptionRecord]:
    """The episode and the interception record of the scripted run (see the module docstring)."""
    env = gymnasium.make(ENV_ID)
    rng = np.random.default_rng(seed)
    start = np.array([0.12, 0.47, 0.0, 0.0, 0.88, 0.52], dtype=np.float32)
    target = start[4:6]
    obs, _ = env.reset(options={"state": start})
    s, a, s_next, r, d = [], [], [], [], []
    proposed = None
    detour = [np.array([0.24, 0.76]), np.array([0.64, 0.76]), target]  # over the obstacle's far side
    for t in range(300):
        if t < t_intercept:
            action = _towards(env, obs, target)
        else:
            if t == t_intercept:
                proposed = _towards(env, obs, target)
            if len(detour) > 1 and np.linalg.norm(obs[:2] - detour[0]) < 0.08:
                detour.pop(0)
            action = _towards(env, obs, detour[0])
        nxt, reward, terminated, truncated, info = env.step(action)
        s.append(obs), a.append(action), s_next.append(nxt), r.append(reward), d.append(terminated)
        obs = nxt
        if terminated or truncated or info.get("success"):
            break
    n = len(s)
    episode = EpisodeData(
        s=np.array(s, np.float32), a=np.array(a, np.float32), s_next=np.array(s_next, np.float32),
        r=np.array(r, np.float32), d=np.array(d, bool), c=np.zeros(n, bool),
        episode=np.zeros(n, np.int64), t=np.arange(n), env_id=ENV_ID, seed=seed, labelled=False,
    )
    state = episode.s[t_intercept]
    imagined, risks = [], []
    for _ in range(n_members):
        member_start = state.copy()
        angle = rng.normal(0.0, 0.12)  # each member's velocity turned a little (its speed kept)
        rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        member_start[2:4] = (rot @ state[2:4]).astype(np.float32)
        rollout = _roll(env, member_start, [proposed] * c_steps)
        imagined.append(rollout)
        risks.append(_risk(env, rollout[1:]))
    plan_actions = [_towards(env, state, np.array([0.2, 0.8]))] * c_steps
    plan = _roll(env, state, plan_actions)
    plan_states = np.stack([plan + rng.normal(0.0, 0.002, size=plan.shape).astype(np.float32) * [1, 1, 0, 0, 0, 0]
                            for _ in range(n_members)])
    risk = np.array(risks).T  # (C, N_T)
    record = InterceptionRecord(
        run_step=t_intercept, episode=0, t=t_intercept, state=state.tolist(),
        proposed_action=proposed.tolist(), p=float(risk.mean(axis=1).max()), risk=risk.tolist(),
        imagined_states=np.array(imagined).tolist(), plan_actions=np.array(plan_actions).tolist(),
        plan_states=plan_states.tolist(), executed_action=plan_actions[0].tolist(),
        catastrophe_within_c=False, threshold=0.96, c_steps=c_steps,
    )
    env.close()
    return episode, record


def store_scripted_run(database: Database, user, project_id: int, data_dir: Path) -> tuple[int, int]:
    """Queue a run of the project (``runs.launch_run``; no worker executes it) and write the scripted
    episode and interception through the run's :class:`~server.jobs.db_sink.DbSink`. Returns
    ``(run_id, interception_id)``."""
    with database.session() as s:
        run = runs.launch_run(s, user, project_id, RunLaunch(algo="steve", steps=1000), data_dir)
    context = JobContext(
        job_id=run.job_id, kind="train_run", config={}, seed=0, project_id=project_id,
        database=database, data_dir=data_dir,
    )
    sink = DbSink(context, run.id, project_id, plan_method="gradcem")
    episode, record = scripted_interception()
    sink.on_episode(episode)
    sink.on_interception(record)
    with database.session() as s:
        (summary,) = interceptions.list_interceptions(s, run.id)
    return run.id, summary.id
