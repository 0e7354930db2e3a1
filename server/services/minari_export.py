"""A project's labelled transitions as a Minari dataset (Minari 0.5, HDF5 storage), for offline safe RL.

Which steps: every stored episode that holds at least one transition labelled by the project's label
policy, whole, so that its observations chain; its unlabelled steps are marked ``labelled = False``.
Episodes without any label are left out. A stored episode whose steps do not chain (a gap in ``t``,
``s_next[t] != s[t + 1]``, or a termination before its last step, as an imported log may have) becomes
several Minari episodes, cut where the chain breaks, so that no stored array is lost or altered.

Each Minari episode of ``n`` steps holds ``observations (n + 1, obs)`` (the states, then the last
``s_next``), ``actions (n, act)``, ``rewards``, ``terminations`` (the stored ``d``) and ``truncations``
(true at the last step of a segment that did not terminate). Its ``infos`` follow Minari's convention of
``n + 1`` entries, ``infos[0]`` being the reset's and ``infos[k + 1]`` step ``k``'s:

* ``catastrophe`` (bool): the project's ``c`` by its label policy (false where not ``labelled``);
* ``labelled`` (bool): the policy counts a label of this step;
* ``n_labels``, ``n_flagged`` (int): every labeller's labels of the step, and those flagging a catastrophe;
* ``agreement`` (float): the share of those labellers who gave the majority verdict (1 = unanimous;
  NaN without labels);
* ``transition_id``, ``t`` (int): the step in the database (-1 at ``infos[0]``); ``episode_id``: its episode.

The dataset's metadata holds the env's spec (``recover_environment()`` works once ``import envs`` has
registered it), its observation and action spaces, and under ``mbhi`` the project's id, name, env id,
label policy and what was exported. Needs the optional extra ``[minari]``.
"""

from __future__ import annotations

import re
import shutil
import tempfile
import unicodedata
from pathlib import Path

import gymnasium as gym
import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.envspec import env_spaces
from server.errors import ConflictError, ServiceError
from server.models import Project, Transition
from server.schemas import MinariExport
from server.services import labels
from server.services.projects import project_row

INSTALL_HINT = 'pip install -e ".[minari]"'
EPISODE_CHUNK = 200
INFO_KEYS = ("catastrophe", "labelled", "n_labels", "n_flagged", "agreement", "transition_id", "episode_id", "t")


class MinariMissingError(ServiceError):
    """The Minari export was asked for where the optional extra ``[minari]`` is not installed (HTTP 501)."""

    status_code = 501


def require_minari() -> None:
    """Raise :class:`MinariMissingError`, naming the extra to install, unless minari and h5py import."""
    try:
        import h5py  # noqa: F401  (Minari's HDF5 storage)
        import minari  # noqa: F401
    except ImportError as exc:
        raise MinariMissingError(
            f"the Minari export needs the optional extra [minari]: {INSTALL_HINT} ({exc})"
        ) from None


def dataset_id(project: Project) -> str:
    """``mbhi-<name>-v0``: the project's name reduced to lowercase ASCII letters, digits and dashes
    (``project-<id>`` when nothing is left), a valid Minari id and a safe folder name."""
    ascii_name = unicodedata.normalize("NFKD", project.name).encode("ascii", "ignore").decode()
    slug = re.sub(r"[^a-z0-9]+", "-", ascii_name.lower()).strip("-")[:48].strip("-")
    return f"mbhi-{slug or f'project-{project.id}'}-v0"


def check_exportable(session: Session, project_id: int) -> Project:
    """The project, once it is known that a dataset can be written for it.

    Raises:
        NotFoundError: unknown project.
        MinariMissingError: the ``[minari]`` extra is not installed.
        ConflictError: the project has no labelled transition.
    """
    project = project_row(session, project_id)
    require_minari()
    if not labels.labelled_episodes(session, project_id, limit=1):
        raise ConflictError(
            f"project {project_id} ({project.name!r}) has no labelled transitions: label some before exporting "
            "a Minari dataset"
        )
    return project


def chain_breaks(t: np.ndarray, s: np.ndarray, s_next: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Indices ``i`` after which a stored episode (rows ordered by ``t``) stops being one trajectory:
    ``t`` jumps, ``s_next[i]`` is not ``s[i + 1]``, or step ``i`` terminated."""
    if len(t) < 2:
        return np.zeros(0, dtype=np.int64)
    cut = (np.diff(t) != 1) | d[:-1] | np.any(s_next[:-1] != s[1:], axis=1)
    return np.flatnonzero(cut)


def _info(values: dict[str, np.ndarray], first: dict[str, object]) -> dict[str, np.ndarray]:
    """Per-step info arrays with the reset's entry ``first`` put in front (``n + 1`` entries)."""
    return {k: np.concatenate([np.asarray([first[k]], dtype=v.dtype), v]) for k, v in values.items()}


def episode_buffers(session: Session, project_id: int, episode_id: int) -> tuple[list, int]:
    """One stored episode as Minari ``EpisodeBuffer``s (one per unbroken chain of steps) and the number
    of its steps the label policy counts a label for."""
    from minari.data_collector import EpisodeBuffer

    rows = session.scalars(
        select(Transition).where(Transition.episode_id == episode_id).order_by(Transition.t)
    ).all()
    verdict = dict(labels.resolved(session, project_id, episode_id=episode_id, limit=len(rows) + 1))
    counts = labels.label_counts(session, episode_id)
    ids = np.array([r.id for r in rows], dtype=np.int64)
    t = np.array([r.t for r in rows], dtype=np.int64)
    s, a, s_next = (np.stack([getattr(r, k) for r in rows]).astype(np.float32) for k in ("s", "a", "s_next"))
    r = np.array([row.r for row in rows], dtype=np.float64)
    d = np.array([row.d for row in rows], dtype=bool)
    n_labels = np.array([counts.get(i, (0, 0))[0] for i in ids.tolist()], dtype=np.int32)
    n_flagged = np.array([counts.get(i, (0, 0))[1] for i in ids.tolist()], dtype=np.int32)
    with np.errstate(invalid="ignore", divide="ignore"):
        agreement = (np.maximum(n_flagged, n_labels - n_flagged) / n_labels).astype(np.float32)
    steps = {
        "catastrophe": np.array([verdict.get(i, False) for i in ids.tolist()], dtype=bool),
        "labelled": np.array([i in verdict for i in ids.tolist()], dtype=bool),
        "n_labels": n_labels, "n_flagged": n_flagged, "agreement": agreement,
        "transition_id": ids, "episode_id": np.full(len(ids), episode_id, dtype=np.int64), "t": t,
    }
    reset = {"catastrophe": False, "labelled": False, "n_labels": 0, "n_flagged": 0, "agreement": np.nan,
             "transition_id": -1, "episode_id": episode_id, "t": -1}
    bounds = [0, *(chain_breaks(t, s, s_next, d) + 1).tolist(), len(rows)]
    buffers = []
    for start, stop in zip(bounds[:-1], bounds[1:]):
        truncations = np.zeros(stop - start, dtype=bool)
        truncations[-1] = not d[stop - 1]
        buffers.append(EpisodeBuffer(
            observations=np.concatenate([s[start:stop], s_next[stop - 1:stop]]),
            actions=a[start:stop], rewards=r[start:stop], terminations=d[start:stop], truncations=truncations,
            infos=_info({k: v[start:stop] for k, v in steps.items()}, reset),
        ))
    return buffers, int(steps["labelled"].sum())


def write_dataset(database, project_id: int, root: Path | str) -> MinariExport:
    """Write the project's Minari dataset to ``root/<dataset_id>/data`` (``root`` is a
    ``MINARI_DATASETS_PATH``: ``minari.load_dataset(dataset_id)`` then reads it). Reads the database one
    episode per short session; the folder appears whole or not at all.

    Raises:
        NotFoundError, MinariMissingError, ConflictError: see :func:`check_exportable`; ConflictError
            also when ``root/<dataset_id>`` exists already.
    """
    with database.session() as session:
        project = check_exportable(session, project_id)
        name, env_id, policy = project.name, project.env_id, dict(project.label_policy)
        dims = (project.obs_dim, project.act_dim)
        target_id = dataset_id(project)
    import minari
    from minari.dataset.minari_storage import MinariStorage

    root = Path(root)
    target = root / target_id
    if target.exists():
        raise ConflictError(f"{target} exists already: remove it or export elsewhere")
    obs_space, act_space = env_spaces(env_id)
    root.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".mbhi-export-", dir=root))
    try:
        (staging / target_id).mkdir()
        storage = MinariStorage.new(
            staging / target_id / "data", observation_space=obs_space, action_space=act_space,
            env_spec=gym.spec(env_id), data_format="hdf5", jpeg_encoding=False,
        )
        n_episodes = n_steps = n_source = n_labelled = 0
        after = None
        while True:
            with database.session() as session:
                episode_ids = labels.labelled_episodes(session, project_id, after, EPISODE_CHUNK)
            if not episode_ids:
                break
            for episode_id in episode_ids:
                with database.session() as session:
                    buffers, labelled = episode_buffers(session, project_id, episode_id)
                storage.update_episodes(buffers)
                n_source += 1
                n_episodes += len(buffers)
                n_steps += sum(len(b) for b in buffers)
                n_labelled += labelled
            after = episode_ids[-1]
        storage.update_metadata({
            "dataset_id": target_id,
            "minari_version": minari.__version__,
            "description": f"Labelled transitions of the MBHI oversight project {name!r} ({env_id}); "
                           "infos[k + 1] holds step k's catastrophe label and labeller agreement.",
            "mbhi": {"project_id": project_id, "project_name": name, "env_id": env_id, "label_policy": policy,
                     "obs_dim": dims[0], "act_dim": dims[1], "source_episodes": n_source,
                     "labelled_steps": n_labelled, "info_keys": list(INFO_KEYS)},
        })
        (staging / target_id).rename(target)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return MinariExport(dataset_id=target_id, path=str(target), episodes=n_episodes, steps=n_steps,
                        source_episodes=n_source, labelled=n_labelled)
