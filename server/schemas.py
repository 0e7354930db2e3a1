"""Pydantic schemas of the API and the service layer (separate from the ORM models of server/models.py).

Every service function returns one of these; REST routes return them as JSON and the viser view uses
them directly. Input schemas forbid unknown fields and non-finite numbers, so a bad body is a 422 that
names the field.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Generic, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, FiniteFloat, StrictBool

Role = Literal["admin", "researcher", "overseer"]
ROLES: tuple[str, ...] = ("admin", "researcher", "overseer")
JobStatus = Literal["queued", "running", "succeeded", "failed", "cancelled", "interrupted"]
Verdict = Literal["confirmed", "false_alarm"]
MAX_ID = 2**31 - 1  # ids and counters fit a 32-bit INTEGER column on every backend
Id = Annotated[int, Field(ge=1, le=MAX_ID)]
Name = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.@-]+$")]

T = TypeVar("T")


class InputModel(BaseModel):
    """Base of request bodies: unknown fields are errors, and so are values of another JSON type than the
    field's (strict: ``0`` is no boolean, ``"3"`` no integer), as the OpenAPI schema says."""

    model_config = ConfigDict(extra="forbid", strict=True)


class OutputModel(BaseModel):
    """Base of responses: built from ORM rows by attribute."""

    model_config = ConfigDict(from_attributes=True)


class Page(OutputModel, Generic[T]):
    """One page of a keyset-paginated list; pass ``next_after`` as ``after`` for the next page."""

    items: list[T]
    next_after: int | None


# ---------------------------------------------------------------- users and tokens
class UserCreate(InputModel):
    name: Name
    role: Role


class UserOut(OutputModel):
    id: int
    name: str
    role: Role
    created_at: datetime


class UserCreated(OutputModel):
    """A new user and its bearer token; the token is shown here once and stored only hashed."""

    user: UserOut
    token: str


# ---------------------------------------------------------------- projects
class AnyPolicy(InputModel):
    """``c`` is true when any labeller flagged the transition."""

    kind: Literal["any"] = "any"


class MajorityPolicy(InputModel):
    """``c`` is true when at least half of the transition's labellers flagged it (a tie is unsafe)."""

    kind: Literal["majority"] = "majority"


class LabellerPolicy(InputModel):
    """``c`` is the named labeller's label; transitions that labeller has not seen are unlabelled."""

    kind: Literal["labeller"] = "labeller"
    labeller: Name


LabelPolicy = Annotated[AnyPolicy | MajorityPolicy | LabellerPolicy, Field(discriminator="kind")]


class ProjectCreate(InputModel):
    name: Annotated[str, Field(min_length=1, max_length=128)]
    env_id: Annotated[str, Field(min_length=1, max_length=128)]
    preset: Literal["cpu", "paper"] = "cpu"
    overrides: dict[str, Any] = Field(default_factory=dict)
    label_policy: LabelPolicy = Field(default_factory=AnyPolicy)


class ProjectOut(OutputModel):
    id: int
    name: str
    env_id: str
    obs_dim: int
    act_dim: int
    preset: str
    overrides: dict[str, Any]
    label_policy: LabelPolicy
    created_at: datetime
    n_episodes: int = 0
    n_transitions: int = 0


# ---------------------------------------------------------------- episodes and transitions
class TransitionOut(OutputModel):
    """One stored transition; ``label`` is the asking user's label, ``blocker_p`` the latest Blocker's
    mean probability of catastrophe (Eq. 7) when one has scored it."""

    id: int
    episode_id: int
    t: int
    s: list[float]
    a: list[float]
    s_next: list[float]
    r: float
    d: bool
    label: bool | None = None
    blocker_p: float | None = None


class EpisodeSummary(OutputModel):
    id: int
    project_id: int
    run_id: int | None
    env_id: str
    index: int
    source: str
    seed: int | None
    length: int
    created_at: datetime


class EpisodeOut(EpisodeSummary):
    """An episode with its transitions (and the asking user's labels)."""

    transitions: list[TransitionOut]


class TransitionIn(InputModel):
    """One row of the transition layout of docs/interfaces.md (JSONL import)."""

    s: list[FiniteFloat]
    a: list[FiniteFloat]
    s_next: list[FiniteFloat]
    r: FiniteFloat
    d: StrictBool
    c: StrictBool | None = None
    episode: Annotated[int, Field(ge=0, le=MAX_ID)] = 0
    t: Annotated[int, Field(ge=0, le=MAX_ID)] | None = None


class ImportResult(OutputModel):
    episodes: int
    transitions: int
    labels: int
    episode_ids: list[int]



class MinariExport(OutputModel):
    """A written Minari dataset: its id, its folder (``root/<dataset_id>``) and what it holds.
    ``episodes`` counts Minari episodes (a stored episode split where its steps do not chain),
    ``source_episodes`` the project's episodes they came from, ``labelled`` the steps with a label."""

    dataset_id: str
    path: str
    episodes: int
    steps: int
    source_episodes: int
    labelled: int

# ---------------------------------------------------------------- labels and queue
class LabelIn(InputModel):
    catastrophe: StrictBool


class LabelItem(InputModel):
    transition_id: Id
    catastrophe: StrictBool


class LabelBatch(InputModel):
    labels: Annotated[list[LabelItem], Field(min_length=1, max_length=10_000)]


class LabelOut(OutputModel):
    id: int
    transition_id: int
    user_id: int
    catastrophe: bool
    source: str
    created_at: datetime
    updated_at: datetime


class Progress(OutputModel):
    """How far a user has got: ``blocker_agreement`` is the share of the user's labels that the latest
    Blocker (at its threshold) agrees with, ``None`` before a Blocker exists or scored them."""

    labelled: int
    total: int
    blocker_agreement: float | None


class QueueItem(OutputModel):
    """A transition held for one overseer until ``locked_until``; ``disagreement`` is the Blocker
    members' spread (std of their probabilities), the queue's rank, ``None`` before a Blocker exists."""

    transition: TransitionOut
    episode_id: int
    disagreement: float | None
    locked_until: datetime


# ---------------------------------------------------------------- Blockers, jobs, runs, interceptions
class BlockerOut(OutputModel):
    id: int
    project_id: int
    version: int
    path: str
    metrics: dict[str, Any]
    job_id: int | None
    created_at: datetime
    ranked_at: datetime | None = Field(
        None, description="when it had scored every transition: the queue ranks by the newest Blocker ranked"
    )


class JobOut(OutputModel):
    id: int
    project_id: int | None
    kind: str
    status: JobStatus
    progress: float
    progress_step: int
    progress_total: int
    heartbeat_at: datetime | None
    config: dict[str, Any]
    seed: int | None
    pid: int | None
    error: str | None
    result: dict[str, Any] | None
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None


class RunOut(OutputModel):
    id: int
    job_id: int
    project_id: int
    algo: str
    env_id: str
    preset: str
    seed: int
    steps: int
    out_dir: str
    blocker_id: int | None
    config: dict[str, Any]
    code_version: str | None
    commit: str | None = Field(None, description="the commit the run was queued on (full hash; None: unknown)")
    clean: bool | None = Field(
        None, description="whether that commit is known and the tree was clean: the run can be rebuilt from the commit"
    )
    summary: dict[str, Any] | None
    sweep_id: int | None = Field(None, description="the sweep that launched it (None: launched alone)")
    variant: str | None = Field(None, description="its variant in that sweep (None: the sweep has none)")
    status: JobStatus
    progress: float
    created_at: datetime


class RunMetricOut(OutputModel):
    step: int
    episode: int
    values: dict[str, Any]


class InterceptionSummary(OutputModel):
    id: int
    run_id: int
    run_step: int
    episode: int
    t: int
    p: float
    threshold: float
    catastrophe_within_c: bool | None
    review_verdict: Verdict | None
    blocker_id: int | None = Field(None, description="the Blocker whose check made it (None: recorded before versions)")
    blocker_version: int | None = Field(None, description="that Blocker's version in its project")
    created_at: datetime


class InterceptionOut(InterceptionSummary):
    """The full record (``core.safety.interception.InterceptionRecord``) with arrays as nested lists."""

    state: list[float]
    proposed_action: list[float]
    risk: list[list[float]]
    imagined_states: list[list[list[float]]]
    plan_actions: list[list[float]]
    plan_states: list[list[list[float]]]
    executed_action: list[float]
    c_steps: int
    plan_method: str | None
    transition_id: int | None
    reviewed_by: int | None
    reviewed_at: datetime | None


class CatastropheSummary(OutputModel):
    """A catastrophe after the random frames and its cause (``core.safety.attribution``)."""

    id: int
    run_id: int
    run_step: int
    episode: int
    t: int
    cause: str
    blocker_score: float
    threshold: float
    c_steps: int
    blocker_id: int | None = Field(None, description="the Blocker whose check made it (None: recorded before versions)")
    blocker_version: int | None = Field(None, description="that Blocker's version in its project")
    created_at: datetime


class CatastropheWindowStep(BaseModel):
    """One real step of the catastrophe's window and the check that passed (or blocked) its action."""

    run_step: int
    t: int
    state: list[float]
    action: list[float]
    policy_action: list[float] | None
    checked: bool
    blocked: bool
    explored: bool
    p: float | None
    risk: list[list[float]] | None
    imagined_states: list[list[list[float]]] | None


class CatastropheOut(CatastropheSummary):
    """The full record: the real transition, each Blocker member's score, the window's checks."""

    state: list[float]
    action: list[float]
    next_state: list[float]
    blocker_member_scores: list[float]
    policy_action_catastrophe: bool | None
    window: list[CatastropheWindowStep]


class Health(OutputModel):
    status: Literal["ok"]
    version: str
    schema_revision: str | None
