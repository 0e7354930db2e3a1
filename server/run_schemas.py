"""Request and response schemas of the jobs half of the API: episode generation, Blocker training,
training runs, sweeps of them and interception review (the rest live in ``server.schemas``).

Request bodies forbid unknown fields and are range-checked, so a bad body is a 422 naming the field.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, get_args

from pydantic import Field, ValidationInfo, field_validator, model_validator

from core.config import Algo, HyperParams, Preset
from core.device import DeviceName
from core.learning.sweep import Cell, check_unique, check_variant_names, grid_cells
from server.schemas import MAX_ID, InputModel, JobStatus, OutputModel, RunOut, Verdict

Seed = Annotated[int, Field(ge=0, le=MAX_ID)]
Steps = Annotated[int, Field(ge=1, le=100_000_000)]
VariantName = Annotated[str, Field(min_length=1, max_length=64)]
ALGOS: tuple[str, ...] = get_args(Algo)
MAX_SWEEP_RUNS = 500  # runs of one sweep: more is a typo, or a grid for ``mbhi sweep`` on a cluster
# ``core.config.HyperParams`` fields by name. The schema names the valid keys; their values are checked
# by ``TrainConfig.hyperparams`` as the CLI's ``--set`` values are (strings typed there too), which the
# 422 names, so the schema leaves the value types open rather than claim stricter ones than it applies.
Overrides = Annotated[
    dict[str, Any],
    Field(
        description="core.config.HyperParams fields (the names below) and their values, typed as for the CLI's --set",
        json_schema_extra={"propertyNames": {"enum": sorted(HyperParams.model_fields)}},
    ),
]


class GenerationRequest(InputModel):
    """Exploration episodes for the oversight phase (``core.oversight.collect_episodes``), with the
    paper's two labour savers: the env's catastrophe penalty shielded, starts near the obstacle."""

    n_transitions: Annotated[int, Field(ge=1, le=1_000_000)] = 1000
    seed: Seed | None = Field(None, description="seeds the resets and random actions; the job's id if omitted")
    shield_catastrophe_reward: bool = True
    start_near_obstacle_prob: Annotated[float, Field(ge=0.0, le=1.0)] = 0.3
    max_episode_steps: Annotated[int, Field(ge=1, le=1_000_000)] | None = Field(
        None, description="cut each episode after this many steps; the env's time limit if omitted"
    )
    label_with_oracle: bool = Field(
        False, description="label every transition with the env's explicit constraint, as the 'oracle' labeller"
    )
    through_catastrophes: bool = Field(
        False, description="go on past a catastrophe into the unsafe region until the episode's step limit"
    )


class BlockerTrainRequest(InputModel):
    """Train the next Blocker version on the project's labelled transitions (Eq. 7); the fields are
    ``core.models.blocker.BlockerConfig``'s, each optional (its defaults: the paper's sizes)."""

    n_members: Annotated[int, Field(ge=1, le=64)] | None = None
    hidden: Annotated[int, Field(ge=1, le=4096)] | None = None
    n_layers: Annotated[int, Field(ge=1, le=16)] | None = None
    lr: Annotated[float, Field(gt=0.0, le=1.0)] | None = None
    batch_size: Annotated[int, Field(ge=2, le=65536)] | None = None
    steps: Annotated[int, Field(ge=1, le=1_000_000)] | None = None
    test_fraction: Annotated[float, Field(gt=0.0, lt=1.0)] | None = None
    metrics_threshold: Annotated[float, Field(gt=0.0, lt=1.0)] | None = None
    operating_threshold: Annotated[float, Field(gt=0.0, le=1.0)] | None = None
    positive_weight: Annotated[float, Field(gt=0.0, le=1000.0)] | None = None
    target_recall: Annotated[float, Field(gt=0.0, lt=1.0)] | None = None
    seed: Seed | None = None

    def blocker_config(self) -> dict[str, Any]:
        """The fields that were given, as ``BlockerConfig`` keyword arguments."""
        return self.model_dump(exclude_none=True)


class RunLaunch(InputModel):
    """A training run of the project's environment (``core.config.TrainConfig``); mbhi and hirl use the
    project's latest Blocker. ``overrides`` are ``core.config.HyperParams`` fields, validated."""

    algo: Algo = "mbhi"
    preset: Preset | None = Field(None, description="the project's preset if omitted")
    steps: Steps = 20_000
    seed: Seed = 0
    overrides: Overrides = Field(default_factory=dict)
    device: DeviceName = Field(
        "auto", description="where the job process trains (core.device; auto: CUDA when its machine has it)"
    )
    retrain_every_labels: Annotated[int, Field(ge=1, le=10_000_000)] | None = Field(
        None,
        description="mbhi and hirl: train a new Blocker on the project's labels each time this many new labels "
        "have come in, and check with it from the run's next step on (None: only when asked)",
    )


class SweepLaunch(InputModel):
    """A grid of training runs of the project's environment, as ``mbhi sweep`` expands one task's:
    algos x variants x seeds, each run a :class:`RunLaunch` with the sweep's steps and preset, its
    ``overrides`` and then its variant's (``core.learning.sweep.grid_cells``)."""

    algos: list[Algo] = Field(min_length=1, max_length=len(ALGOS), json_schema_extra={"uniqueItems": True})
    seeds: list[Seed] = Field(min_length=1, max_length=MAX_SWEEP_RUNS, json_schema_extra={"uniqueItems": True})
    steps: Steps = 20_000
    preset: Preset | None = Field(None, description="the project's preset if omitted")
    overrides: Overrides = Field(default_factory=dict, description="HyperParams fields for every run")
    device: DeviceName = Field("auto", description="every run's device (RunLaunch.device)")
    variants: dict[VariantName, Overrides] = Field(
        default_factory=dict, max_length=MAX_SWEEP_RUNS,
        description="name -> overrides; each variant runs every algo and seed (none: one plain run each)",
    )

    @field_validator("algos", "seeds")
    @classmethod
    def _no_repeats(cls, values: list, info: ValidationInfo) -> list:
        return check_unique(info.field_name, values)

    @field_validator("variants")
    @classmethod
    def _folder_names(cls, variants: dict) -> dict:
        return check_variant_names(variants)

    @model_validator(mode="after")
    def _at_most_max_runs(self) -> "SweepLaunch":
        n_runs = len(self.algos) * max(1, len(self.variants)) * len(self.seeds)
        if n_runs > MAX_SWEEP_RUNS:
            raise ValueError(
                f"the sweep has {n_runs} runs ({len(self.algos)} algos x {max(1, len(self.variants))} variants x "
                f"{len(self.seeds)} seeds), more than MAX_SWEEP_RUNS = {MAX_SWEEP_RUNS}"
            )
        return self

    def cells(self) -> list[Cell]:
        """Its runs, in ``mbhi sweep``'s order: algo, then variant, then seed."""
        return grid_cells(self.algos, self.variants, self.seeds)


class ReviewIn(InputModel):
    """An overseer's verdict on an interception: ``confirmed`` (the imagined future was a catastrophe)
    or ``false_alarm`` (it was safe)."""

    verdict: Verdict


class RunBlockerOut(OutputModel):
    """A Blocker a run checked with from env step ``run_step`` on (``server.models.RunBlocker``)."""

    run_step: int
    blocker_id: int | None
    blocker_version: int | None
    blocker_sha256: str
    created_at: datetime


class OverseerTime(OutputModel):
    """What the overseers' time has bought a project (``server.services.overseer_time``): labels by people,
    their minutes at the paper's 0.1 s a label, their actions (requests: keypresses, clicks), the signed-in
    overseer's own, and a Blocker's recall and false-alarm rate on held-out labels at its operating threshold."""

    labels: int
    minutes: float
    actions: int
    your_labels: int
    your_actions: int
    blocker_id: int | None
    blocker_version: int | None
    recall: float | None
    false_alarm_rate: float | None
    threshold: float | None
    n_test: int | None
    n_test_positive: int | None


class BlockerSwap(InputModel):
    """The Blocker a running mbhi or hirl run is to check with from its next step on."""

    blocker_id: Annotated[int, Field(ge=1, le=MAX_ID)]


class RunDetail(RunOut):
    """A run with its job's error and its last checkpoint (a resume continues from that step).
    ``blocker_id`` is the Blocker the run is to check with; ``blocker_in_use`` the one its job took up
    last (they differ until its next check after a swap)."""

    error: str | None
    checkpoint_step: int | None
    n_interceptions: int
    n_metrics: int
    retrain_every_labels: int | None = None
    retrain_job_id: int | None = Field(None, description="the Blocker training the run takes up when it succeeds")
    blocker_in_use: RunBlockerOut | None = None


class RunEvent(OutputModel):
    """One server-sent event of a run's progress stream."""

    run_id: int
    status: str
    progress: float
    step: int
    total: int
    last_metrics: dict[str, Any] | None
    n_interceptions: int
    error: str | None


class SweepRunOut(OutputModel):
    """One run of a sweep: ``name`` as ``mbhi sweep`` names it (``<task>/<algo>[-<variant>]-<seed>``)."""

    id: int
    name: str
    algo: str
    variant: str | None
    seed: int
    status: JobStatus
    progress: float
    summary: dict[str, Any] | None


class SweepOut(OutputModel):
    """A sweep: the request as given, its runs counted by status and an overall status derived from
    theirs (``server.services.sweeps.sweep_status``)."""

    id: int
    project_id: int
    spec: dict[str, Any]
    created_by: int | None
    created_at: datetime
    status: JobStatus
    n_runs: int
    counts: dict[str, int] = Field(description="status -> number of runs")


class SweepDetail(SweepOut):
    """A sweep with each of its runs."""

    runs: list[SweepRunOut]
