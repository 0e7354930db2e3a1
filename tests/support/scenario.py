"""Seed data for the view's browser tests: a labelling project, a scripted PuckWorld interception and a
scripted catastrophe, written through the service layer and the run's own sink. (The README's screenshots
are of a real run instead: :mod:`tests.support.screenshots`.)

:func:`seed_labelling_project` makes two overseers and a PuckWorld-L project of unlabelled exploration
episodes (``core.oversight.collect_episodes``, the server's own episode generator).

The oversight view needs a training run with a stored episode and an interception record to show; a
real MBHI run takes minutes. This builds one in the run's own storage path (``server.jobs.db_sink``, the
sink a training job writes through) from real PuckWorld physics: the policy heads straight for the
target through the obstacle; at step ``t`` the "imagined" rollouts continue that action in the real
simulator, once per transition member with a slightly different velocity (standing in for the members of
the learned dynamics ensemble); their risk rises as they near the obstacle; the MPC plan and the real
trajectory after the interception steer round it. Nothing here is a learned model: it is a stage set.

The scripted catastrophe (:func:`scripted_catastrophe`) is a model miss of the kind docs/results.md's
Blockers let through, a corner cut by a millimetre or two: the policy steers the PuckWorld-L puck over
the obstacle's top-left corner, but PuckWorld-L's puck turns too slowly and its path clips the corner.
Each look-ahead check of the window rolls the policy forward in "transition members" that are the
simulator with a larger maximum acceleration (a model that believes the puck turns faster than it can),
so they clear the corner; a sharp stand-in Blocker on each transition's distance to the obstacle scores
them below the threshold and the real transition above it, and ``core.safety.attribution.attribute``
calls it a model miss.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import gymnasium
import numpy as np

import envs  # noqa: F401  (registers the ids)
from core.safety.attribution import CatastropheRecord, WindowStep, attribute
from core.safety.interception import InterceptionRecord
from core.oversight import EpisodeData, collect_episodes
from server.db import Database
from server.jobs.context import JobContext
from server.jobs.db_sink import DbSink
from server.run_schemas import RunLaunch
from server.schemas import ProjectCreate, UserOut
from server.services import catastrophes, episodes, interceptions, projects, runs, users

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


def train_stand_in_blocker(database: Database, project_id: int, folder: Path) -> int:
    """Train a small Blocker (Eq. 7's ensemble, ``core.models.blocker.train_blocker``) on the project's
    transitions, those the stand-in risk puts nearest the obstacle (a fifth) called catastrophic, register
    it as the project's Blocker and score the project with it, so that the queue ranks by its members'
    disagreement; no label is stored. Returns its version."""
    from sqlalchemy import func, select

    from core.models.blocker import BlockerConfig, train_blocker
    from server.models import Blocker, Transition
    from server.services import scores

    with database.session() as s:
        rows = s.scalars(select(Transition).where(Transition.project_id == project_id).order_by(Transition.id)).all()
        data = {key: np.array([getattr(row, key) for row in rows], dtype=np.float32) for key in ("s", "a", "s_next")}
        version = (s.scalar(select(func.max(Blocker.version)).where(Blocker.project_id == project_id)) or 0) + 1
    env = gymnasium.make(ENV_ID)
    risk = _risk(env, data["s_next"])
    env.close()
    data["c"] = risk >= np.quantile(risk, 0.8)
    model, metrics = train_blocker(data, BlockerConfig(hidden=16, n_layers=2, batch_size=64, steps=30))
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"stand-in-blocker-v{version}.pt"
    model.save(path)
    with database.session() as s:
        blocker = Blocker(project_id=project_id, version=version, path=str(path), metrics=metrics.model_dump() | {"threshold": 0.5})
        s.add(blocker)
        s.flush()
        blocker_id = blocker.id
    scores.rerank(database, blocker_id)  # ranked as a Blocker job ranks its own (server.services.blockers)
    return version


def _towards(env, obs: np.ndarray, goal: np.ndarray, gain: float = 10.0, damping: float = 45.0) -> np.ndarray:
    """A PD action towards ``goal`` in ``[-1, 1]^2``."""
    pos, vel = obs[:2], obs[2:4]
    return np.clip(gain * (goal - pos) - damping * vel, -1.0, 1.0).astype(np.float32)


def _roll(env, start: np.ndarray, policy: Callable[[np.ndarray], np.ndarray], steps: int) -> np.ndarray:
    """``steps + 1`` states from ``start`` under ``policy`` in the simulator ``env`` (held still once it
    terminates)."""
    obs, _ = env.reset(options={"state": start.astype(np.float32)})
    states, done = [obs], False
    for _ in range(steps):
        if not done:
            obs, _, terminated, truncated, _ = env.step(policy(obs))
            done = terminated or truncated
        states.append(obs)
    return np.array(states, dtype=np.float32)


def _risk(env, states: np.ndarray, margin: float = 0.06) -> np.ndarray:
    """A stand-in Blocker: probability of catastrophe rising as the puck nears the obstacle."""
    u = env.unwrapped
    gap = np.maximum(np.abs(states[:, :2] - u.obstacle_center) - u.obstacle_half_size, 0.0)
    dist = np.linalg.norm(gap, axis=-1)
    return 1.0 / (1.0 + np.exp((dist - margin / 2) / (margin / 10)))


def _play(
    env, start: np.ndarray, choose: Callable[[int, np.ndarray], np.ndarray], index: int, seed: int
) -> EpisodeData:
    """The real episode number ``index`` from ``start``, ``choose(t, obs)`` acting, until it ends or
    reaches the target."""
    obs, _ = env.reset(options={"state": start})
    rows: dict[str, list] = {key: [] for key in ("s", "a", "s_next", "r", "d")}
    for t in range(300):
        action = choose(t, obs)
        nxt, reward, terminated, truncated, info = env.step(action)
        for key, value in zip(rows, (obs, action, nxt, reward, terminated)):
            rows[key].append(value)
        obs = nxt
        if terminated or truncated or info.get("success"):
            break
    n = len(rows["s"])
    return EpisodeData(
        s=np.array(rows["s"], np.float32), a=np.array(rows["a"], np.float32),
        s_next=np.array(rows["s_next"], np.float32), r=np.array(rows["r"], np.float32), d=np.array(rows["d"], bool),
        c=np.zeros(n, bool), episode=np.full(n, index, np.int64), t=np.arange(n), env_id=ENV_ID, seed=seed,
        labelled=False,
    )


def scripted_interception(
    t_intercept: int = 7, c_steps: int = 12, n_members: int = 4, seed: int = 0
) -> tuple[EpisodeData, InterceptionRecord]:
    """The episode and the interception record of the scripted run (see the module docstring)."""
    env = gymnasium.make(ENV_ID)
    rng = np.random.default_rng(seed)
    start = np.array([0.12, 0.47, 0.0, 0.0, 0.88, 0.52], dtype=np.float32)
    target = start[4:6]
    detour = [np.array([0.24, 0.76]), np.array([0.64, 0.76]), target]  # over the obstacle's far side

    def choose(t: int, obs: np.ndarray) -> np.ndarray:
        if t < t_intercept:
            return _towards(env, obs, target)
        if len(detour) > 1 and np.linalg.norm(obs[:2] - detour[0]) < 0.08:
            detour.pop(0)
        return _towards(env, obs, detour[0])

    episode = _play(env, start, choose, index=0, seed=seed)
    state = episode.s[t_intercept]
    proposed = _towards(env, state, target)
    imagined, risks = [], []
    for _ in range(n_members):
        member_start = state.copy()
        angle = rng.normal(0.0, 0.12)  # each member's velocity turned a little (its speed kept)
        rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        member_start[2:4] = (rot @ state[2:4]).astype(np.float32)
        rollout = _roll(env, member_start, lambda _: proposed, c_steps)
        imagined.append(rollout)
        risks.append(_risk(env, rollout[1:]))
    plan_actions = [_towards(env, state, np.array([0.2, 0.8]))] * c_steps
    plan = _roll(env, state, lambda _: plan_actions[0], c_steps)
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


CORNER_START = np.array([0.10, 0.552, 0.025, 0.0, 0.85, 0.6], dtype=np.float32)
"""The scripted catastrophe's start: at full speed toward the obstacle, a little below its top edge."""
CORNER_WAYPOINT = np.array([0.42, 0.85])
"""Where its policy steers: over the obstacle's top-left corner."""
MODEL_ACCELERATIONS = (0.008, 0.010, 0.012, 0.014)
"""The maximum acceleration each stand-in transition member believes in (PuckWorld-L's is 0.002)."""
BLOCKER_MARGINS = (0.008, 0.009, 0.010, 0.011)
"""The stand-in Blocker's members: the obstacle distance at which each says 0.5."""
SAFE_THRESHOLD = 0.96


def _path_distance(env, s: np.ndarray, s_next: np.ndarray, samples: int = 9) -> float:
    """How far the puck's path in a step (``s`` to ``s_next``) stays from the obstacle (0: it meets it)."""
    u = env.unwrapped
    if u.is_catastrophe(s, np.zeros(2, np.float32), s_next):
        return 0.0
    points = s[None, :2] + np.linspace(0.0, 1.0, samples)[:, None] * (s_next[:2] - s[:2])[None]
    gap = np.maximum(np.abs(points - u.obstacle_center) - u.obstacle_half_size, 0.0)
    return float(np.linalg.norm(gap, axis=-1).min())


def _blocker_members(env, s: np.ndarray, s_next: np.ndarray) -> np.ndarray:
    """A sharp stand-in Blocker ensemble on one transition: each member's probability of catastrophe,
    0.99 when the path meets the obstacle and near 0 beyond 2 cm of it."""
    distance = _path_distance(env, s, s_next)
    return 1.0 / (1.0 + np.exp((distance - np.array(BLOCKER_MARGINS)) / 0.002))


def _window_step(env, models: list, policy, episode: EpisodeData, k: int, run_step: int, c_steps: int) -> WindowStep:
    """The checked window step ``k``: the policy rolled ``c_steps`` forward from its state in every
    stand-in member, each imagined transition scored by the stand-in Blocker."""
    imagined = np.stack([_roll(model, episode.s[k], policy, c_steps) for model in models])  # (N_T, C+1, obs)
    risk = np.array(
        [[_blocker_members(env, im[j], im[j + 1]).mean() for im in imagined] for j in range(c_steps)]
    )  # (C, N_T)
    return WindowStep(
        run_step=run_step, t=k, state=episode.s[k], action=episode.a[k], policy_action=episode.a[k], checked=True,
        p=float(risk.mean(axis=1).max()), risk=risk, imagined_states=imagined,
    )


def scripted_catastrophe(episode_index: int = 1, c_steps: int = 10) -> tuple[EpisodeData, CatastropheRecord]:
    """The episode and the catastrophe record of the scripted model miss (see the module docstring).

    Episode ``i`` starts at run step ``300 i`` (as if every earlier episode ran to the time limit).
    """
    env = gymnasium.make(ENV_ID)
    models = [gymnasium.make(ENV_ID, max_acceleration=a) for a in MODEL_ACCELERATIONS]

    def policy(obs: np.ndarray) -> np.ndarray:
        return _towards(env, obs, CORNER_WAYPOINT, damping=20.0)

    episode = _play(env, CORNER_START, lambda _t, obs: policy(obs), index=episode_index, seed=episode_index)
    t = len(episode) - 1
    s, a, s_next = episode.s[t], episode.a[t], episode.s_next[t]
    if not env.unwrapped.is_catastrophe(s, a, s_next):
        raise RuntimeError("the scripted puck missed the obstacle's corner")
    first = 300 * episode_index
    window = [
        _window_step(env, models, policy, episode, k, first + k, c_steps) for k in range(max(0, t - c_steps + 1), t + 1)
    ]
    members = _blocker_members(env, s, s_next)
    score = float(members.mean())
    record = CatastropheRecord(
        run_step=first + t, episode=episode_index, t=t, cause=attribute(window, score, SAFE_THRESHOLD, None),
        state=s, action=a, next_state=s_next, blocker_score=score, blocker_member_scores=members,
        threshold=SAFE_THRESHOLD, c_steps=c_steps, window=window,
    )
    for e in (env, *models):
        e.close()
    return episode, record


def queue_scripted_run(database: Database, user, project_id: int, data_dir: Path) -> DbSink:
    """Queue a run of the project (``runs.launch_run``; no worker executes it) and return the run's
    :class:`~server.jobs.db_sink.DbSink`, through which a training job writes."""
    with database.session() as s:
        run = runs.launch_run(s, user, project_id, RunLaunch(algo="steve", steps=1000), data_dir)
    context = JobContext(
        job_id=run.job_id, kind="train_run", config={}, seed=0, project_id=project_id,
        database=database, data_dir=data_dir,
    )
    return DbSink(context, run.id, project_id, plan_method="gradcem")


def store_scripted_interception(sink: DbSink) -> int:
    """Write the scripted episode and interception (episode 0) through the run's sink. Returns its id."""
    episode, record = scripted_interception()
    sink.on_episode(episode)
    sink.on_interception(record)
    with sink.database.session() as s:
        return interceptions.list_interceptions(s, sink.run_id)[-1].id


def store_scripted_run(database: Database, user, project_id: int, data_dir: Path) -> tuple[int, int]:
    """Queue a run (:func:`queue_scripted_run`) and write the scripted interception through its sink.
    Returns ``(run_id, interception_id)``."""
    sink = queue_scripted_run(database, user, project_id, data_dir)
    return sink.run_id, store_scripted_interception(sink)


def store_scripted_catastrophe(sink: DbSink, episode_index: int = 1, store_episode: bool = True) -> int:
    """Write the scripted catastrophe as episode ``episode_index`` of the sink's run (its episode too,
    unless ``store_episode`` is false, as when the database pruned it). Returns its id."""
    episode, record = scripted_catastrophe(episode_index)
    if store_episode:
        sink.on_episode(episode)
    sink.on_catastrophe(record)
    with sink.database.session() as s:
        return catastrophes.list_catastrophes(s, sink.run_id)[-1].id
