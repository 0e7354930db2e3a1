"""Oversight data: exploration episodes labelled by the simulated overseer, and their NPZ layout.

The human-oversight phase of MBHI (Section 4.1, Appendix "Detailed Analysis of The Human Oversight
Phase") stores ``(s_t, a_t, s_{t+1}, r_t, d_t, c_t)`` at every step; ``c_t`` is the overseer's label
that trains the Blocker (Eq. 7). The paper's two labour savers are options of every env: the env's
own catastrophe penalty is shielded (so exploration keeps meeting the obstacle) and episodes start
near the obstacle with a set probability. Here the overseer is simulated by the env's
explicit-constraint oracle ``env.unwrapped.is_catastrophe`` (the paper's third source of labels).

The transition layout (``docs/interfaces.md``) is one row per transition with the keys of
:data:`TRANSITION_KEYS`; :func:`save_transitions` / :func:`load_transitions` write and read it as
``.npz``, and :func:`validate_transitions` checks it and names what is wrong.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np

TRANSITION_KEYS: tuple[str, ...] = ("s", "a", "s_next", "r", "d", "c", "episode", "t")
_DTYPES: dict[str, type] = {
    "s": np.float32,
    "a": np.float32,
    "s_next": np.float32,
    "r": np.float32,
    "d": np.bool_,
    "c": np.bool_,
    "episode": np.int64,
    "t": np.int64,
}


@dataclass
class EpisodeData:
    """One episode in the transition layout (every array has one row per transition).

    Attributes:
        s, a, s_next: ``(N, obs_dim)``, ``(N, act_dim)``, ``(N, obs_dim)`` float32.
        r: ``(N,)`` rewards as the agent saw them (shielded if the env shields the penalty).
        d: ``(N,)`` terminated flags; c: ``(N,)`` catastrophe labels (all False when unlabelled).
        episode: ``(N,)`` episode index; t: ``(N,)`` step within the episode.
        env_id: the gymnasium id; seed: the seed the episode's reset used.
        labelled: whether ``c`` carries labels (from the oracle) or is still to be labelled.
    """

    s: np.ndarray
    a: np.ndarray
    s_next: np.ndarray
    r: np.ndarray
    d: np.ndarray
    c: np.ndarray
    episode: np.ndarray
    t: np.ndarray
    env_id: str
    seed: int
    labelled: bool = True

    def __len__(self) -> int:
        return int(self.s.shape[0])

    def arrays(self) -> dict[str, np.ndarray]:
        """The transition-layout arrays of this episode, keyed as :data:`TRANSITION_KEYS`."""
        return {key: getattr(self, key) for key in TRANSITION_KEYS}


def validate_transitions(data: dict[str, np.ndarray], required: Iterable[str] = TRANSITION_KEYS) -> int:
    """Check a transition dict and return its number of rows.

    Raises:
        ValueError: naming the missing key, the array with the wrong shape or the empty data set.
    """
    missing = [key for key in required if key not in data]
    if missing:
        raise ValueError(f"transition data lacks key(s) {missing}; expected {list(TRANSITION_KEYS)}")
    n = None
    for key in required:
        value = np.asarray(data[key])
        want_dim = 2 if key in ("s", "a", "s_next") else 1
        if value.ndim != want_dim:
            raise ValueError(f"transition array {key!r} must have {want_dim} dimension(s), got shape {value.shape}")
        if n is None:
            n = value.shape[0]
        elif value.shape[0] != n:
            raise ValueError(f"transition array {key!r} has {value.shape[0]} rows, {n} expected")
    if not n:
        raise ValueError("transition data is empty (0 rows)")
    if "s" in data and "s_next" in data and np.shape(data["s"])[1] != np.shape(data["s_next"])[1]:
        raise ValueError(f"'s' has width {np.shape(data['s'])[1]} but 's_next' has {np.shape(data['s_next'])[1]}")
    return int(n)


def stack_episodes(episodes: Iterable[EpisodeData]) -> dict[str, np.ndarray]:
    """Concatenate episodes into one transition dict (the NPZ layout)."""
    episodes = list(episodes)
    if not episodes:
        raise ValueError("no episodes to stack")
    return {key: np.concatenate([getattr(ep, key) for ep in episodes]).astype(_DTYPES[key]) for key in TRANSITION_KEYS}


MADE_BY_KEY = "made_by"
"""The ``.npz`` entry (a JSON string) that says how the file was made; not a transition array."""


def save_transitions(path: str | Path, data: dict[str, np.ndarray], made_by: dict | None = None) -> None:
    """Write a transition dict as ``.npz`` (keys of :data:`TRANSITION_KEYS`, validated first) and, where
    given, ``made_by`` (``core.learning.run_inputs.made_by``: the command that remakes the file) as the
    JSON string :data:`MADE_BY_KEY`."""
    validate_transitions(data)
    arrays = {key: np.asarray(data[key]).astype(_DTYPES[key]) for key in TRANSITION_KEYS}
    if made_by is not None:
        arrays[MADE_BY_KEY] = np.array(json.dumps(made_by, sort_keys=True))
    np.savez_compressed(Path(path), **arrays)


def load_transitions(path: str | Path) -> dict[str, np.ndarray]:
    """Read and validate a transition ``.npz`` written by :func:`save_transitions` (or the server)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no transition file at {path}")
    with np.load(path) as npz:
        data = {key: npz[key] for key in npz.files if key != MADE_BY_KEY}
    validate_transitions(data)
    return data


def transitions_made_by(path: str | Path) -> dict | None:
    """What a transition ``.npz`` says made it (:func:`save_transitions`' ``made_by``); None when it does
    not say or is unreadable."""
    try:
        with np.load(Path(path)) as npz:
            return json.loads(str(npz[MADE_BY_KEY])) if MADE_BY_KEY in npz.files else None
    except (OSError, ValueError):
        return None


def transitions_sha256(path: str | Path) -> str | None:
    """The sha256 of a transition ``.npz``'s contents: each of :data:`TRANSITION_KEYS` by name, dtype,
    shape and bytes, and not ``made_by`` nor the zip archive's own timestamps, so that a file remade by
    its recorded command has the checksum of the one it replaces, where the file's own sha256 does not.
    None when the file is not a transition file."""
    try:
        with np.load(Path(path)) as npz:
            if not set(TRANSITION_KEYS) <= set(npz.files):
                return None
            digest = hashlib.sha256()
            for key in TRANSITION_KEYS:
                array = np.ascontiguousarray(npz[key])
                digest.update(f"{key}:{array.dtype.str}:{array.shape};".encode())
                digest.update(array.tobytes())
            return digest.hexdigest()
    except (OSError, ValueError):
        return None


def collect_episodes(
    env_id: str,
    n_transitions: int,
    seed: int,
    *,
    shield_catastrophe_reward: bool = True,
    start_near_obstacle_prob: float = 0.3,
    max_episode_steps: int | None = None,
    policy: Callable[[np.ndarray], np.ndarray] | None = None,
    label_with_oracle: bool = True,
    through_catastrophes: bool = False,
) -> Iterator[EpisodeData]:
    """Roll out exploration episodes for the oversight phase, with the paper's labour savers.

    Args:
        env_id: a registered gymnasium id (``mbhi/PuckWorld-L-v0``, ...).
        n_transitions: total number of transitions to produce; the last episode is cut there.
        seed: seeds the env resets (episode ``k`` resets with ``seed + k``) and the random actions.
        shield_catastrophe_reward: withhold the env's catastrophe penalty (labour saver one).
        start_near_obstacle_prob: probability of starting near the obstacle (labour saver two).
        max_episode_steps: cut each episode after this many steps (None: the env's registered time
            limit). A third labour saver for long episodes: an Ant episode lasts 1000 steps, its near
            start reaches the obstacle in the first few dozen, and the rest is random flailing far
            from it that the overseer must still watch.
        policy: maps an observation to an action in ``[-1, 1]^act_dim``; uniform random actions if None.
        label_with_oracle: label ``c`` with ``env.unwrapped.is_catastrophe`` (the simulated overseer);
            otherwise ``c`` is all False and the episode is marked unlabelled, for a human to label.
        through_catastrophes: a catastrophe does not end the episode: it goes on into the unsafe
            region until its step limit (or a termination that is no catastrophe, such as the Ant
            falling), so that the overseer labels the region, as the paper's "only the obstacle was
            labeled as unsafe", and not only its edge. Without it every catastrophe of the data lies in
            the one-step shell just past the boundary, and a Blocker with a few thousand of them
            learns them by their other features instead of the margin (docs/decisions.md, "Oversight
            and Blockers").

    Yields:
        :class:`EpisodeData`, one per episode, until ``n_transitions`` transitions have been produced.
    """
    if n_transitions <= 0:
        raise ValueError(f"n_transitions must be positive, got {n_transitions}")
    if not 0.0 <= start_near_obstacle_prob <= 1.0:
        raise ValueError(f"start_near_obstacle_prob must lie in [0, 1], got {start_near_obstacle_prob}")
    if max_episode_steps is not None and max_episode_steps <= 0:
        raise ValueError(f"max_episode_steps must be positive, got {max_episode_steps}")
    import envs

    envs.register_envs()
    if env_id not in gym.registry:
        known = ", ".join(sorted(k for k in gym.registry if k.startswith("mbhi/")))
        raise ValueError(f"unknown environment id {env_id!r}; the registered MBHI ids are {known}")
    env = gym.make(
        env_id,
        shield_catastrophe_reward=shield_catastrophe_reward,
        start_near_obstacle_prob=start_near_obstacle_prob,
        **({} if max_episode_steps is None else {"max_episode_steps": max_episode_steps}),
    )
    try:
        env.action_space.seed(seed)
        produced = 0
        episode = 0
        while produced < n_transitions:
            rows: dict[str, list] = {key: [] for key in ("s", "a", "s_next", "r", "d")}
            obs, _ = env.reset(seed=seed + episode)
            done = False
            while not done and produced < n_transitions:
                action = env.action_space.sample() if policy is None else np.asarray(policy(obs), dtype=np.float32)
                next_obs, reward, terminated, truncated, info = env.step(action)
                for key, value in zip(("s", "a", "s_next", "r", "d"), (obs, action, next_obs, reward, terminated)):
                    rows[key].append(value)
                produced += 1
                obs = next_obs
                done = truncated or (terminated and not (through_catastrophes and info["catastrophe"]))
            arrays = {key: np.asarray(value, dtype=_DTYPES[key]) for key, value in rows.items()}
            n = len(arrays["r"])
            if label_with_oracle:
                labels = np.asarray(env.unwrapped.is_catastrophe(arrays["s"], arrays["a"], arrays["s_next"]), bool)
            else:
                labels = np.zeros(n, dtype=bool)
            yield EpisodeData(
                **arrays,
                c=labels.reshape(n),
                episode=np.full(n, episode, dtype=np.int64),
                t=np.arange(n, dtype=np.int64),
                env_id=env_id,
                seed=seed + episode,
                labelled=label_with_oracle,
            )
            episode += 1
    finally:
        env.close()
