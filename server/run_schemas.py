"""Request and response schemas of the jobs half of the API: episode generation, Blocker training,
training runs and interception review (the rest live in ``server.schemas``).

Request bodies forbid unknown fields and are range-checked, so a bad body is a 422 naming the field.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Field

from server.schemas import MAX_ID, InputModel, OutputModel, RunOut, Verdict

Seed = Annotated[int, Field(ge=0, le=MAX_ID)]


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
    seed: Seed | None = None

    def blocker_config(self) -> dict[str, Any]:
        """The fields that were given, as ``BlockerConfig`` keyword arguments."""
        return self.model_dump(exclude_none=True)


class RunLaunch(InputModel):
    """A training run of the project's environment (``core.config.TrainConfig``); mbhi and hirl use the
    project's latest Blocker. ``overrides`` are ``core.config.HyperParams`` fields, validated."""

    algo: Literal["mbhi", "hirl", "steve", "ddpg", "ppo"] = "mbhi"
    preset: Literal["cpu", "paper"] | None = Field(None, description="the project's preset if omitted")
    steps: Annotated[int, Field(ge=1, le=100_000_000)] = 20_000
    seed: Seed = 0
    overrides: dict[str, Any] = Field(default_factory=dict)


class ReviewIn(InputModel):
    """An overseer's verdict on an interception: ``confirmed`` (the imagined future was a catastrophe)
    or ``false_alarm`` (it was safe)."""

    verdict: Verdict


class RunDetail(RunOut):
    """A run with its job's error and its last checkpoint (a resume continues from that step)."""

    error: str | None
    checkpoint_step: int | None
    n_interceptions: int
    n_metrics: int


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
