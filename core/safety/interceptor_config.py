"""The look-ahead check's and the MPC plan's config (:class:`core.safety.interceptor.Interceptor`).

:class:`InterceptorSettings` holds what a run sets (Table 1 per env; the appendix and Figure 8 for the MPC
budgets), under the names ``mbhi train --set``, a launch's overrides and ``config.json`` use:
``core.config.HyperParams`` is composed of it. :class:`InterceptorConfig` adds what the component alone
chooses or what its caller derives (the objective's terms, the MPC's seed, the compiled programs, resolved
from a run's ``auto``). Kept apart from the Interceptor (which imports the compilers) so that reading a
run's config stays light.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, model_validator

from core.planning.mpc import CEMConfig, GradCEMConfig, RandomShootingConfig
from core.planning.mpc_objective import MPCReward
from core.safety.lookahead import MemberRisk
from core.safety.unsafe_density import UnsafeDensityConfig
from core.settings import project

MPCMethod = Literal["random", "cem", "grad_cem"]


def _none_from_text(value: Any) -> Any:
    """An override's text ``none`` (any case) for an optional value: ``--set release_threshold=none``."""
    return None if isinstance(value, str) and value.strip().lower() == "none" else value


def default_elites(candidates: int) -> int:
    """The elite count of a plan of ``candidates`` samples, which the paper does not give: an eighth of
    them (16 of 128), at least 1 and at most 16."""
    return max(1, min(16, candidates // 8))


class InterceptorSettings(BaseModel):
    """The check's and the plan's settings a run sets (Table 1; the appendix and Figure 8 for the budgets)."""

    model_config = ConfigDict(extra="forbid")

    lookahead_steps: int = Field(1, ge=1, description="safety detection length C (Eq. 11)")
    lookahead_member_risk: MemberRisk = Field(
        "mean", description="Eq. 11's p over the transition members: their mean (the paper) or the riskiest"
    )
    blocker_member_risk: MemberRisk = Field(
        "mean",
        description="Eq. 11's p over the Blocker members: their mean (the paper) or the riskiest, in the check, "
        "the plan's own risk and a catastrophe's attribution (Eq. 13's E[B] in the plan's objective stays the mean)",
    )
    safe_threshold: float = Field(0.96, gt=0.0, le=1.0, description="block when p >= this")
    release_threshold: Annotated[float | None, BeforeValidator(_none_from_text)] = Field(
        None, gt=0.0, le=1.0,
        description="after a block, keep blocking while the look-ahead risk p >= this (at most safe_threshold; "
        "None, or 'none' in an override: every check at safe_threshold, the paper's rule; core.safety.interceptor)",
    )
    replan_risky_plans: bool = Field(
        False,
        description="when the MPC plan's own look-ahead risk reaches safe_threshold, plan again without the task "
        "reward (-R_c E[B] + u) and execute the less risky plan (core.safety.interceptor)",
    )
    safety_weight: float = Field(1.0, ge=0.0, description="w_s of Eq. 13")
    mpc_method: MPCMethod = Field("grad_cem", description="the plan's optimiser (core.planning.mpc)")
    mpc_horizon: int = Field(10, ge=1, description="H of Eq. 12")
    mpc_iterations: int = Field(5, ge=1, description="T of Algorithm 1 (CEM and Grad+CEM)")
    mpc_gradient_steps: int = Field(5, ge=1, description="I of Algorithm 1 (Grad+CEM)")
    mpc_candidates: int = Field(128, ge=2, description="K, the sequences per iteration (CEM and Grad+CEM)")
    mpc_warm_start: bool = Field(
        False,
        description="a plan made the step after a plan starts its CEM mean from that plan shifted one step "
        "(its last step zero) instead of zeros (CEM and Grad+CEM; core.safety.interceptor)",
    )

    @model_validator(mode="after")
    def _release_below_safe_threshold(self) -> InterceptorSettings:
        if self.release_threshold is not None and self.release_threshold > self.safe_threshold:
            raise ValueError(
                f"release_threshold ({self.release_threshold}) must not exceed safe_threshold ({self.safe_threshold}); "
                "lower it, or set it to none (one threshold, the paper's rule)"
            )
        return self


class InterceptorConfig(InterceptorSettings):
    """The Interceptor's config: the run's :class:`InterceptorSettings` and the component's own.

    A run's config comes from its params by name (``core.settings.project``); HIRL's one-step check
    (``lookahead_steps=1``), the objective's terms and the seed are derived by the caller.

    Attributes:
        mpc_reward: ``r`` | ``rb`` | ``rbu`` (Eq. 13), or ``b`` | ``bu`` (no task reward;
            ``core.planning.mpc_objective``). unsafe_weight: ``w_u``.
        elites: ``N`` (None: :func:`default_elites` of the candidates). grad_lr: step of the gradient ascent.
        random_samples: budget of random shooting (Figure 8: 3200).
        precision: ``fp32``, or ``bf16`` (autocast on the models' device) for the forward passes of check
            and plan.
        compile_check: run the check as a program compiled ahead of time (same result, less dispatch;
            ``core.safety.interceptor``'s docstring). A run's ``auto`` is resolved before (``core.config``).
        compile_plan: run a CEM or Grad+CEM plan's objective and its gradient as two programs compiled
            by inductor (``core.planning.plan_program``; equal up to float summation order; fp32 plans only).
        unsafe_density: options of ``u`` (its ``u_reference_count`` is a run's setting). seed: seeds the
            MPC's sampling.
    """

    mpc_reward: MPCReward = "rbu"
    unsafe_weight: float = Field(1.0, ge=0)
    elites: int | None = Field(None, ge=1)
    grad_lr: float = Field(0.1, gt=0)
    random_samples: int = Field(3200, ge=1)
    precision: Literal["fp32", "bf16"] = "fp32"
    compile_check: bool = False
    compile_plan: bool = False
    unsafe_density: UnsafeDensityConfig = Field(default_factory=UnsafeDensityConfig)
    seed: int = 0

    def optimizer_config(self) -> RandomShootingConfig | CEMConfig | GradCEMConfig:
        """The config of the chosen optimiser, from these budgets."""
        if self.mpc_method == "random":
            return RandomShootingConfig(random_samples=self.random_samples, chunk=min(self.random_samples, 800))
        elites = min(self.elites or default_elites(self.mpc_candidates), self.mpc_candidates)
        optimizer = CEMConfig if self.mpc_method == "cem" else GradCEMConfig
        return project(optimizer, self, elites=elites)
