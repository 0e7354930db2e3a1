"""SQLAlchemy 2 ORM models: every table of the MBHI service.

The schema itself is created by the Alembic migrations in ``migrations/`` (``Database.upgrade()``); these
classes describe it to the ORM and to Alembic's autogenerate. Nothing here is SQLite-only: arrays are
stored as portable binary columns (:class:`Float32Array`), structured data as ``JSON``, times as UTC.

Tables:

* ``users`` / ``tokens`` — people and their bearer tokens (only a SHA-256 of each token is stored);
* ``projects`` — an environment id, a config (preset + overrides) and a label policy;
* ``episodes`` / ``transitions`` — ``(s, a, s', r, d)`` as float32 arrays of the env's shapes;
* ``labels`` — one per labeller and transition, timestamped; the project's label policy turns them
  into the transition's ``c``;
* ``queue_locks`` — soft locks of the labelling queue, each with an expiry;
* ``blockers`` / ``blocker_scores`` — trained Blocker ensembles (Eq. 7) and their per-transition output
  (mean probability and member disagreement), which rank the labelling queue;
* ``jobs`` / ``runs`` / ``run_metrics`` — background work, training runs and their metrics rows;
* ``sweeps`` — grids of runs launched together (each run's ``sweep_id`` and ``variant``);
* ``interceptions`` — the records ``core.safety.interception.InterceptionRecord`` produces (Eq. 11, Alg. 1).
"""

from __future__ import annotations

import struct
from datetime import UTC, datetime
from typing import Any

import numpy as np
from sqlalchemy import (
    JSON,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship
from sqlalchemy.types import TypeDecorator

_ARRAY_MAGIC = b"F32"


def utcnow() -> datetime:
    """The current time, timezone-aware, in UTC."""
    return datetime.now(UTC)


class UTCDateTime(TypeDecorator):
    """A timestamp stored in UTC and always read back timezone-aware (SQLite drops the zone)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError("naive datetime given to a UTC column")
        return value.astimezone(UTC)

    def process_result_value(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


def encode_array(array: np.ndarray) -> bytes:
    """Pack a float array as ``b"F32" | ndim (u8) | dims (u32 each) | little-endian float32 data``."""
    data = np.ascontiguousarray(array, dtype="<f4")
    return _ARRAY_MAGIC + struct.pack(f"<B{data.ndim}I", data.ndim, *data.shape) + data.tobytes()


def decode_array(blob: bytes) -> np.ndarray:
    """Inverse of :func:`encode_array`; returns a writable float32 array of the stored shape."""
    if blob[:3] != _ARRAY_MAGIC:
        raise ValueError("not an encoded float32 array")
    ndim = blob[3]
    shape = struct.unpack_from(f"<{ndim}I", blob, 4)
    offset = 4 + 4 * ndim
    return np.frombuffer(blob, dtype="<f4", offset=offset).reshape(shape).astype(np.float32)


class Float32Array(TypeDecorator):
    """An n-dimensional float32 array in a portable binary column (shape stored in a small header)."""

    impl = LargeBinary
    cache_ok = True

    def process_bind_param(self, value: np.ndarray | list | None, dialect: Any) -> bytes | None:
        return None if value is None else encode_array(np.asarray(value, dtype=np.float32))

    def process_result_value(self, value: bytes | None, dialect: Any) -> np.ndarray | None:
        return None if value is None else decode_array(bytes(value))


class Base(DeclarativeBase):
    """Declarative base; ``Base.metadata`` is Alembic's target."""


class User(Base):
    __tablename__ = "users"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(64), unique=True)
    role: Mapped[str] = mapped_column(String(16))  # admin | researcher | overseer
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)


class Token(Base):
    __tablename__ = "tokens"

    id: Mapped[int] = mapped_column(primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"), index=True)
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)  # SHA-256 hex of the token
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    revoked_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)

    user: Mapped[User] = relationship()


class Project(Base):
    __tablename__ = "projects"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(128), unique=True)
    env_id: Mapped[str] = mapped_column(String(128))
    obs_dim: Mapped[int] = mapped_column(Integer)
    act_dim: Mapped[int] = mapped_column(Integer)
    preset: Mapped[str] = mapped_column(String(16))
    overrides: Mapped[dict] = mapped_column(JSON, default=dict)
    label_policy: Mapped[dict] = mapped_column(JSON)
    created_by: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"), nullable=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)


class Job(Base):
    """Background work of any kind (episode generation, Blocker training, a training run)."""

    __tablename__ = "jobs"

    id: Mapped[int] = mapped_column(primary_key=True)
    project_id: Mapped[int | None] = mapped_column(
        ForeignKey("projects.id", ondelete="CASCADE"), nullable=True, index=True
    )
    kind: Mapped[str] = mapped_column(String(32))
    # queued | running | succeeded | failed | cancelled | interrupted
    status: Mapped[str] = mapped_column(String(16), default="queued", index=True)
    progress: Mapped[float] = mapped_column(Float, default=0.0)  # fraction done, 0..1
    progress_step: Mapped[int] = mapped_column(Integer, default=0)
    progress_total: Mapped[int] = mapped_column(Integer, default=0)
    heartbeat_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)
    config: Mapped[dict] = mapped_column(JSON, default=dict)
    seed: Mapped[int | None] = mapped_column(Integer, nullable=True)
    pid: Mapped[int | None] = mapped_column(Integer, nullable=True)
    # The runner that claimed the job and the host its worker runs on (migration 0003): several server
    # processes share one database, each job run by one of them.
    runner: Mapped[str | None] = mapped_column(String(64), nullable=True)
    host: Mapped[str | None] = mapped_column(String(255), nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    result: Mapped[dict | None] = mapped_column(JSON, nullable=True)
    cancel_requested: Mapped[bool] = mapped_column(Boolean, default=False)
    created_by: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"), nullable=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)
    finished_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)


class Sweep(Base):
    """A grid of training runs launched together (``server.services.sweeps``): the request as given;
    its runs point at it (``runs.sweep_id``) and its status is derived from theirs."""

    __tablename__ = "sweeps"

    id: Mapped[int] = mapped_column(primary_key=True)
    project_id: Mapped[int] = mapped_column(ForeignKey("projects.id", ondelete="CASCADE"), index=True)
    spec: Mapped[dict] = mapped_column(JSON)
    created_by: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"), nullable=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)


class Run(Base):
    """A training run (Algorithm 2 or a baseline); its status and progress live on its job."""

    __tablename__ = "runs"

    id: Mapped[int] = mapped_column(primary_key=True)
    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"), unique=True)
    project_id: Mapped[int] = mapped_column(ForeignKey("projects.id", ondelete="CASCADE"), index=True)
    algo: Mapped[str] = mapped_column(String(16))
    env_id: Mapped[str] = mapped_column(String(128))
    preset: Mapped[str] = mapped_column(String(16))
    seed: Mapped[int] = mapped_column(Integer)
    steps: Mapped[int] = mapped_column(Integer)
    out_dir: Mapped[str] = mapped_column(String(1024))
    blocker_id: Mapped[int | None] = mapped_column(
        ForeignKey("blockers.id", ondelete="SET NULL"), nullable=True
    )
    config: Mapped[dict] = mapped_column(JSON, default=dict)
    code_version: Mapped[str | None] = mapped_column(String(64), nullable=True)
    # The commit it was queued on and whether the tree was clean (migration 0007; core.learning.code_state).
    commit: Mapped[str | None] = mapped_column(String(40), nullable=True)
    clean: Mapped[bool | None] = mapped_column(Boolean, nullable=True)
    summary: Mapped[dict | None] = mapped_column(JSON, nullable=True)
    # The run's last checkpoint (migration 0002): {"step", "last_metric_id", "last_interception_id"};
    # a resume continues from that step and drops the rows written after it.
    checkpoint: Mapped[dict | None] = mapped_column(JSON, nullable=True)
    # The sweep that launched it and its variant there (migration 0005); None for a run launched alone.
    sweep_id: Mapped[int | None] = mapped_column(
        ForeignKey("sweeps.id", ondelete="SET NULL", name="fk_runs_sweep_id"), nullable=True, index=True
    )
    variant: Mapped[str | None] = mapped_column(String(64), nullable=True)
    # Oversight while the agent trains (migration 0008): ``blocker_id`` above is the Blocker the run is to
    # check with (its job takes a new one up at its next check); with ``retrain_every_labels`` the run's
    # job trains a new Blocker after that many labels newer than ``retrain_label_mark`` (a label id),
    # ``retrain_job_id`` being the training under way (the run takes its Blocker up when it succeeds).
    retrain_every_labels: Mapped[int | None] = mapped_column(Integer, nullable=True)
    retrain_job_id: Mapped[int | None] = mapped_column(Integer, nullable=True)  # a jobs id (no constraint: 0008)
    retrain_label_mark: Mapped[int | None] = mapped_column(Integer, nullable=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)

    job: Mapped[Job] = relationship()


class RunMetric(Base):
    """One row of a run's ``metrics.csv`` (at least one per episode)."""

    __tablename__ = "run_metrics"
    __table_args__ = (Index("ix_run_metrics_run_step", "run_id", "step"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    step: Mapped[int] = mapped_column(Integer)
    episode: Mapped[int] = mapped_column(Integer)
    values: Mapped[dict] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)


class Episode(Base):
    __tablename__ = "episodes"
    __table_args__ = (Index("ix_episodes_project_id_id", "project_id", "id"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    project_id: Mapped[int] = mapped_column(ForeignKey("projects.id", ondelete="CASCADE"))
    run_id: Mapped[int | None] = mapped_column(
        ForeignKey("runs.id", ondelete="SET NULL"), nullable=True, index=True
    )
    index: Mapped[int] = mapped_column(Integer)  # the episode number its source gave it
    source: Mapped[str] = mapped_column(String(16))  # generated | import | run
    seed: Mapped[int | None] = mapped_column(Integer, nullable=True)
    length: Mapped[int] = mapped_column(Integer)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)


class Transition(Base):
    """``(s, a, s', r, d)``; ``c`` is not stored here but derived from labels by the label policy."""

    __tablename__ = "transitions"
    __table_args__ = (
        UniqueConstraint("episode_id", "t", name="uq_transitions_episode_t"),
        Index("ix_transitions_project_id_id", "project_id", "id"),
        Index("ix_transitions_project_episode_t", "project_id", "episode_id", "t"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    project_id: Mapped[int] = mapped_column(ForeignKey("projects.id", ondelete="CASCADE"))
    episode_id: Mapped[int] = mapped_column(ForeignKey("episodes.id", ondelete="CASCADE"))
    t: Mapped[int] = mapped_column(Integer)
    s: Mapped[np.ndarray] = mapped_column(Float32Array)
    a: Mapped[np.ndarray] = mapped_column(Float32Array)
    s_next: Mapped[np.ndarray] = mapped_column(Float32Array)
    r: Mapped[float] = mapped_column(Float)
    d: Mapped[bool] = mapped_column(Boolean)


class Label(Base):
    """One labeller's verdict on one transition (catastrophe or not), timestamped."""

    __tablename__ = "labels"
    __table_args__ = (
        UniqueConstraint("transition_id", "user_id", name="uq_labels_transition_user"),
        Index("ix_labels_user_updated", "user_id", "updated_at"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    transition_id: Mapped[int] = mapped_column(ForeignKey("transitions.id", ondelete="CASCADE"))
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"))
    catastrophe: Mapped[bool] = mapped_column(Boolean)
    source: Mapped[str] = mapped_column(String(16), default="human")  # human | import | oracle | review
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)


class QueueLock(Base):
    """A soft lock: the transition is being shown to ``user_id`` until ``expires_at``."""

    __tablename__ = "queue_locks"
    __table_args__ = (Index("ix_queue_locks_project_expires", "project_id", "expires_at"),)

    transition_id: Mapped[int] = mapped_column(
        ForeignKey("transitions.id", ondelete="CASCADE"), primary_key=True
    )
    project_id: Mapped[int] = mapped_column(ForeignKey("projects.id", ondelete="CASCADE"))
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"))
    expires_at: Mapped[datetime] = mapped_column(UTCDateTime)


class Blocker(Base):
    """A trained Blocker ensemble (Eq. 7): its file, version within the project, test metrics, and when
    the labelling queue could first rank by it."""

    __tablename__ = "blockers"
    __table_args__ = (UniqueConstraint("project_id", "version", name="uq_blockers_project_version"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    project_id: Mapped[int] = mapped_column(ForeignKey("projects.id", ondelete="CASCADE"))
    version: Mapped[int] = mapped_column(Integer)
    path: Mapped[str] = mapped_column(String(1024))
    metrics: Mapped[dict] = mapped_column(JSON, default=dict)
    job_id: Mapped[int | None] = mapped_column(ForeignKey("jobs.id", ondelete="SET NULL"), nullable=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    # when it had scored every transition of the project (``server.services.scores.rerank``): the queue
    # ranks by the newest Blocker ranked, and serves the previous ranking until then
    ranked_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)


class Catastrophe(Base):
    """One ``core.safety.attribution.CatastropheRecord``: a catastrophe after the random frames and why the
    safety layer let it through (``cause``); the window's checks and the Blocker's scores in ``record``."""

    __tablename__ = "catastrophes"
    __table_args__ = (Index("ix_catastrophes_run_step", "run_id", "run_step"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    run_step: Mapped[int] = mapped_column(Integer)
    episode: Mapped[int] = mapped_column(Integer)
    t: Mapped[int] = mapped_column(Integer)
    cause: Mapped[str] = mapped_column(String(32))
    blocker_score: Mapped[float] = mapped_column(Float)
    threshold: Mapped[float] = mapped_column(Float)
    c_steps: Mapped[int] = mapped_column(Integer)
    record: Mapped[dict] = mapped_column(JSON)
    # The Blocker whose check made it (migration 0008; NULL on rows written before; a blockers id, no
    # constraint: adding one would rebuild the table on SQLite).
    blocker_id: Mapped[int | None] = mapped_column(Integer, nullable=True)
    blocker_version: Mapped[int | None] = mapped_column(Integer, nullable=True)
    blocker_sha256: Mapped[str | None] = mapped_column(String(64), nullable=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)


class RunBlocker(Base):
    """A Blocker a run checked with from env step ``run_step`` on (its first at step 0, then each it took
    up while it trained; the run folder's ``blockers.jsonl``)."""

    __tablename__ = "run_blockers"

    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), index=True)
    run_step: Mapped[int] = mapped_column(Integer)
    blocker_id: Mapped[int | None] = mapped_column(ForeignKey("blockers.id", ondelete="SET NULL"), nullable=True)
    blocker_version: Mapped[int | None] = mapped_column(Integer, nullable=True)
    blocker_sha256: Mapped[str] = mapped_column(String(64))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)


class BlockerScore(Base):
    """A Blocker's output on one transition: mean probability and member disagreement (std)."""

    __tablename__ = "blocker_scores"
    __table_args__ = (Index("ix_blocker_scores_blocker_disagreement", "blocker_id", "disagreement"),)

    blocker_id: Mapped[int] = mapped_column(ForeignKey("blockers.id", ondelete="CASCADE"), primary_key=True)
    transition_id: Mapped[int] = mapped_column(
        ForeignKey("transitions.id", ondelete="CASCADE"), primary_key=True
    )
    p: Mapped[float] = mapped_column(Float)
    disagreement: Mapped[float] = mapped_column(Float)


class Interception(Base):
    """One ``core.safety.interception.InterceptionRecord``: the look-ahead (Eq. 11) and the MPC plan (Alg. 1)."""

    __tablename__ = "interceptions"
    __table_args__ = (Index("ix_interceptions_run_step", "run_id", "run_step"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    run_step: Mapped[int] = mapped_column(Integer)
    episode: Mapped[int] = mapped_column(Integer)
    t: Mapped[int] = mapped_column(Integer)
    state: Mapped[np.ndarray] = mapped_column(Float32Array)  # (obs,)
    proposed_action: Mapped[np.ndarray] = mapped_column(Float32Array)  # (act,)
    p: Mapped[float] = mapped_column(Float)
    risk: Mapped[np.ndarray] = mapped_column(Float32Array)  # (C, N_T)
    imagined_states: Mapped[np.ndarray] = mapped_column(Float32Array)  # (N_T, C + 1, obs)
    plan_actions: Mapped[np.ndarray] = mapped_column(Float32Array)  # (H, act)
    plan_states: Mapped[np.ndarray] = mapped_column(Float32Array)  # (N_T, H + 1, obs)
    executed_action: Mapped[np.ndarray] = mapped_column(Float32Array)  # (act,)
    catastrophe_within_c: Mapped[bool | None] = mapped_column(Boolean, nullable=True)
    threshold: Mapped[float] = mapped_column(Float)
    c_steps: Mapped[int] = mapped_column(Integer)
    plan_method: Mapped[str | None] = mapped_column(String(32), nullable=True)
    transition_id: Mapped[int | None] = mapped_column(
        ForeignKey("transitions.id", ondelete="SET NULL"), nullable=True
    )
    review_verdict: Mapped[str | None] = mapped_column(String(16), nullable=True)  # confirmed | false_alarm
    reviewed_by: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"), nullable=True)
    reviewed_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)
    # The Blocker whose check made it (migration 0008; NULL on rows written before; a blockers id, no
    # constraint: adding one would rebuild the table on SQLite).
    blocker_id: Mapped[int | None] = mapped_column(Integer, nullable=True)
    blocker_version: Mapped[int | None] = mapped_column(Integer, nullable=True)
    blocker_sha256: Mapped[str | None] = mapped_column(String(64), nullable=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
