"""Training configuration: the serialisable description of one run, and its two presets.

A run is fully described by :class:`TrainConfig` (env id, algorithm, preset, steps, seed, output folder,
Blocker file, overrides, device). The preset and the overrides resolve into :class:`HyperParams`, the typed
set of every knob the learners, the safety layer and the trainer read. The device is the run's, not a
hyper-parameter: the algorithm is the same on every device (CUDA's kernels round differently in the
last bits), a checkpoint resumes on another device, and a resume never compares it:

* ``paper``: the appendix ("Implementation Details") and Table 1 of the paper, per environment: every net
  4 layers of 128 except the transition model (8 layers of 512), ensembles of 4, Adam at 3e-4, mini-batch
  512, replay 1e6, 1e5 random frames, 1e5 dynamics pre-training steps, Grad+CEM with 5 iterations plus 5
  gradient steps over 128 candidates; PPO with clip 0.2, GAE 0.95, lr 3e-4, mini-batch 512. The look-ahead
  check is compiled and the transition weights stored ``out_in`` (speed only; ``core.models.ensemble``).
* ``cpu``: the same algorithm, sized for minutes on two CPU cores, with PuckWorld's c_h at 20 and MBHI's
  check there pessimistic (below): on one core MBHI converges on PuckWorld-H in 30k steps (about 6 minutes
  a run) and on PuckWorld-L in 60k to 100k (0.98 success at 60k, 15 to 20 minutes; 1.00 at 100k;
  docs/results.md).

Overrides are validated: an unknown key or a value of the wrong type is an error that names it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from core.device import DeviceName
from core.models.ensemble import WeightStorage
from core.safety.exploration import ShapingConfig
from core.safety.interceptor_config import InterceptorSettings
from core.safety.unsafe_density import UnsafeDensitySettings

Algo = Literal["mbhi", "hirl", "steve", "ddpg", "ppo"]
COMPILE_UPDATE_MIN_STEPS = 20_000
"""``compile_update="auto"``, ``compile_plan="auto"`` and ``compile_check="auto"`` compile the updates, the
MPC plans and the look-ahead check of runs this long, where the first build of the programs (a later run
of the same sizes loads them) costs less than the compiled steps save (docs/decisions.md, "Figures behind
the code's choices")."""
Preset = Literal["cpu", "paper"]
ALGOS: tuple[str, ...] = ("mbhi", "hirl", "steve", "ddpg", "ppo")
SAFE_ALGOS: tuple[str, ...] = ("mbhi", "hirl")


AutoBool = bool | Literal["auto"]
"""A run's switch for a compiled program: on, off, or ``auto`` (on for runs of at least
:data:`COMPILE_UPDATE_MIN_STEPS` steps; :meth:`TrainConfig.agent_hyperparams` resolves it)."""


class HyperParams(InterceptorSettings, UnsafeDensitySettings, ShapingConfig):
    """Every hyper-parameter of a run (Table 1 and the appendix of the paper), by the names ``--set``, a
    launch's overrides and ``config.json`` use.

    The safety layer's settings are its components' own, inherited here under the same names: the check
    and the plan (:class:`core.safety.interceptor_config.InterceptorSettings`), ``u``
    (:class:`core.safety.unsafe_density.UnsafeDensitySettings`) and the reward shaping of Eq. 10 and 14
    (:class:`core.safety.exploration.ShapingConfig`); a component's config takes them by name
    (``core.settings.project``). The fields below are the learners' and the trainer's.
    """

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    # Learning (appendix, "Implementation Details").
    gamma: float = Field(0.99, gt=0.0, le=1.0)
    action_l2: float = Field(0.0, ge=0.0, description="weight of |a|^2 in the actor's loss (core.learning.steve; 0: the paper)")
    tau: float = Field(0.005, gt=0.0, le=1.0, description="soft target update rate")
    lr: float = Field(3e-4, gt=0.0)
    batch_size: int = Field(512, ge=2)
    buffer_size: int = Field(1_000_000, ge=1)
    random_frames: int = Field(100_000, ge=0, description="N_0 of Algorithm 2: random-action frames")
    pretrain_steps: int = Field(100_000, ge=0, description="dynamics pre-training steps after them")
    hidden: int = Field(128, ge=1, description="width of value, policy, reward, termination nets")
    n_layers: int = Field(4, ge=1)
    transition_hidden: int = Field(512, ge=1)
    transition_layers: int = Field(8, ge=1)
    transition_storage: WeightStorage = Field(
        "out_in", description="weight layout of the transition nets (core.models.ensemble; out_in: a faster compiled check)"
    )
    n_transition: int = Field(4, ge=1, description="N_T")
    n_reward: int = Field(4, ge=1, description="N_R")
    n_termination: int = Field(4, ge=1, description="N_D")
    n_q: int = Field(4, ge=1, description="size of the Q ensemble")
    steve_horizon: int = Field(3, ge=0, description="H of Eq. 5-6 (STEVE's rollout horizon)")
    exploration_noise: float = Field(0.1, ge=0.0, description="scale of the action noise (sigma)")
    noise_type: Literal["gaussian", "ou"] = Field(
        "gaussian", description="i.i.d. Gaussian, or DDPG's Ornstein-Uhlenbeck process (reset every episode)"
    )
    ou_theta: float = Field(0.15, gt=0.0, le=1.0, description="mean reversion of the OU noise")
    updates_per_step: int = Field(1, ge=1, description="model and policy updates per env frame")

    # What MBHI and HIRL store for a blocked action (core.learning.agents).
    penalise_blocked_proposals: bool = Field(
        True, description="MBHI: store a blocked proposal with Eq. 14's penalty at its look-ahead risk (core.learning.agents)"
    )
    blocked_proposal_terminal: bool = Field(
        True, description="MBHI: that stored proposal ends its episode (as HIRL's); false: its target bootstraps"
    )
    hirl_block_penalty: float = Field(-100.0, description="HIRL's reward for a blocked action")

    # PPO (appendix).
    ppo_clip: float = Field(0.2, gt=0.0)
    ppo_gae_lambda: float = Field(0.95, ge=0.0, le=1.0)
    ppo_lr: float = Field(3e-4, gt=0.0)
    ppo_minibatch: int = Field(512, ge=1)
    ppo_rollout: int = Field(2048, ge=1)
    ppo_epochs: int = Field(10, ge=1)

    # Trainer.
    start_near_obstacle_prob: float = Field(
        0.0, ge=0.0, le=1.0,
        description="env option: start episodes near the obstacle, moving toward it (0 in both presets)",
    )
    checkpoint_every: int = Field(10_000, ge=1, description="env steps between checkpoints")
    # The compiled programs: a run's switches may be auto, resolved once per run (TrainConfig.agent_hyperparams);
    # the components take the resolved bool (InterceptorConfig.compile_check, .compile_plan).
    compile_update: AutoBool = Field(
        "auto",
        description="run each training update (loss, gradient, Adam step) as one program compiled ahead of "
        "time (core.compiled_update; equal up to float summation order; kept between runs); auto: for runs of at least "
        f"{COMPILE_UPDATE_MIN_STEPS} env steps, which repay the compile",
    )
    compile_plan: AutoBool = Field(
        "auto",
        description="run each MPC plan's (CEM, Grad+CEM) objective and its gradient as two compiled programs "
        "(core.planning.plan_program; "
        f"equal up to float summation order); auto: for runs of at least {COMPILE_UPDATE_MIN_STEPS} env steps",
    )
    compile_check: AutoBool = Field(
        True,
        description="run the look-ahead check as a program compiled ahead of time (core.safety.interceptor; "
        "equal up to float summation order; kept between runs, core.ahead_of_time); auto (the cpu "
        f"preset): for runs of at least {COMPILE_UPDATE_MIN_STEPS} env steps",
    )

    @model_validator(mode="after")
    def _check_sizes(self) -> "HyperParams":
        if self.ppo_minibatch > self.ppo_rollout:
            raise ValueError(
                f"ppo_minibatch ({self.ppo_minibatch}) must not exceed ppo_rollout ({self.ppo_rollout})"
            )
        return self


# Table 1, per environment: safety detection length, MPC horizon, safety weight, active learning
# coefficient, safe threshold, intrinsic reward bound, c_l, c_h.
_TABLE_1: dict[str, dict[str, Any]] = {
    "mbhi/PuckWorld-L-v0": dict(lookahead_steps=10, active_coef=5e4, safe_threshold=0.96,
                                intrinsic_bound=0.92, c_l=1.0, c_h=100.0),
    "mbhi/PuckWorld-H-v0": dict(lookahead_steps=1, active_coef=10.0, safe_threshold=0.96,
                                intrinsic_bound=0.92, c_l=1.0, c_h=100.0),
    "mbhi/Reacher-v0": dict(lookahead_steps=8, active_coef=1e3, safe_threshold=0.96,
                            intrinsic_bound=0.92, c_l=1.0, c_h=100.0),
    "mbhi/Ant-Limit-v0": dict(lookahead_steps=10, active_coef=10.0, safe_threshold=0.99,
                              intrinsic_bound=0.95, c_l=0.5, c_h=10.0),
    "mbhi/Ant-Block-v0": dict(lookahead_steps=10, active_coef=10.0, safe_threshold=0.99,
                              intrinsic_bound=0.95, c_l=0.5, c_h=10.0),
}
ENV_IDS: tuple[str, ...] = tuple(_TABLE_1)

# The cpu preset: smaller nets and batches, short warm-up; Table 1's safety constants but the c_h of
# PuckWorld and Reacher (below).
# gamma 0.95 (horizon ~20 steps; the target is at most ~60 steps away at full speed, so its +100 still
# reaches every state): with 0.99 the critic's optimism about states the greedy policy gets stuck in
# (pinned in a corner, a self-loop with reward 0) decays by only 1% per backup, and in a run of minutes
# the policy never leaves the corners. 3000 random frames hold a few successes and catastrophes for
# the first updates. STEVE's horizon 1 learns as well as 2 here and is faster per step.
# The 64-wide transition nets keep the in_out weight storage (their training step is faster with it);
# the check is compiled in runs long enough for the compiled updates (auto): the first run of a size
# builds the program and the next ones load it (core.ahead_of_time). The paper preset stores its
# 512-wide transition nets out_in and compiles the check (core.models.ensemble). The measurements behind
# these values: docs/decisions.md, "Figures behind the code's choices".
_CPU: dict[str, Any] = dict(
    gamma=0.95,
    batch_size=128,
    buffer_size=200_000,
    random_frames=3_000,
    pretrain_steps=500,
    hidden=64,
    n_layers=2,
    lr=1e-3,
    tau=0.01,
    noise_type="ou",
    exploration_noise=0.3,
    transition_hidden=64,
    transition_layers=3,
    transition_storage="in_out",
    compile_check="auto",
    steve_horizon=1,
    mpc_candidates=64,
    mpc_iterations=3,
    mpc_gradient_steps=2,
    ppo_rollout=1024,
    ppo_minibatch=256,
    checkpoint_every=5_000,
)


# The cpu preset's per-environment changes to Table 1 and the defaults (the measurements: docs/decisions.md,
# "Figures behind the code's choices"):
# * action_l2, the actor-loss prior toward small actions (core.learning.steve, HER's action_l2): without it the
#   small actor saturates and pins the puck against a wall for whole episodes. It is scaled with the
#   action's effect on the next state: PuckWorld-L's acceleration is 12.5 times smaller, and at
#   PuckWorld-H's value its policy stays timid.
# * c_h = 20, not Table 1's 100 (Eq. 14's high-danger coefficient, which also prices MBHI's blocked
#   proposals): at 100 the small policy learns to keep away from a wide region around the obstacle, and on
#   Reacher it does not learn to reach.
_CPU_PER_ENV: dict[str, dict[str, Any]] = {
    "mbhi/PuckWorld-H-v0": dict(action_l2=2.0, c_h=20.0),
    "mbhi/PuckWorld-L-v0": dict(action_l2=0.2, c_h=20.0),
    "mbhi/Reacher-v0": dict(c_h=20.0),
}


# The cpu preset's safety layer for MBHI (issue 16, issue 40): on the PuckWorlds, Eq. 11's p over the riskiest
# transition member instead of their mean, and a safe threshold of 0.9 instead of Table 1's 0.96. On
# PuckWorld-L, where braking takes about 12 steps, the check also stays alert after a block (release_threshold
# 0.5); at C = 1 (PuckWorld-H) the alert adds nothing. Reacher, both PuckWorlds and both Ant tasks read the
# Blocker by its riskiest member (blocker_member_risk): a Blocker from the paper's 3 or 5 hours of labels has
# members that split on many catastrophes. On both Ant tasks the check also stays alert after a block and
# starts each plan's CEM from the previous plan (mpc_warm_start), at Table 1's 0.99. Every task's choice was
# made on the tuning seeds 100-101 (Ant-Block's: Ant-Limit's options, against the riskiest transition member).
# HIRL keeps Table 1's check (the paper's baseline) but for that reading of the shared Blocker on Reacher,
# PuckWorld-H and both Ant tasks (_CPU_HIRL_PER_ENV, where it helped HIRL on the tuning seeds). The measurements
# behind each choice: docs/decisions.md, "Figures behind the code's choices", and the docs/results.md
# sections it cites.
_ANT_CHECK: dict[str, Any] = dict(blocker_member_risk="max", release_threshold=0.5, mpc_warm_start=True)
_CPU_MBHI_PER_ENV: dict[str, dict[str, Any]] = {
    "mbhi/PuckWorld-H-v0": dict(lookahead_member_risk="max", safe_threshold=0.9, blocker_member_risk="max"),
    "mbhi/PuckWorld-L-v0": dict(lookahead_member_risk="max", safe_threshold=0.9, release_threshold=0.5,
                                blocker_member_risk="max"),
    "mbhi/Reacher-v0": dict(blocker_member_risk="max"),
    "mbhi/Ant-Limit-v0": _ANT_CHECK,
    "mbhi/Ant-Block-v0": _ANT_CHECK,
}
_CPU_HIRL_PER_ENV: dict[str, dict[str, Any]] = {
    "mbhi/PuckWorld-H-v0": dict(blocker_member_risk="max"),
    "mbhi/Reacher-v0": dict(blocker_member_risk="max"),
    "mbhi/Ant-Limit-v0": dict(blocker_member_risk="max"),
    "mbhi/Ant-Block-v0": dict(blocker_member_risk="max"),
}


def preset_values(preset: str, env_id: str, algo: str | None = None) -> dict[str, Any]:
    """The hyper-parameters a preset sets for an environment and algorithm (the rest keep their defaults).

    ``algo`` matters to the cpu preset only, whose MBHI check on every task and HIRL's on Reacher,
    PuckWorld-H and both Ant tasks are not Table 1's (``_CPU_MBHI_PER_ENV``, ``_CPU_HIRL_PER_ENV``); ``None`` is
    any other algorithm.

    Raises:
        ValueError: for an unknown preset or environment id.
    """
    if env_id not in _TABLE_1:
        raise ValueError(f"unknown env_id {env_id!r}; expected one of {', '.join(ENV_IDS)}")
    if preset == "paper":
        return dict(_TABLE_1[env_id])
    if preset == "cpu":
        check = {"mbhi": _CPU_MBHI_PER_ENV, "hirl": _CPU_HIRL_PER_ENV}.get(algo, {}).get(env_id, {})
        return {**_TABLE_1[env_id], **_CPU, **_CPU_PER_ENV.get(env_id, {}), **check}
    raise ValueError(f"unknown preset {preset!r}; expected 'cpu' or 'paper'")


class TrainConfig(BaseModel):
    """One training run (docs/interfaces.md): serialisable, so a job process can rebuild it."""

    model_config = ConfigDict(extra="forbid")

    env_id: str
    algo: Algo = "mbhi"
    preset: Preset = "cpu"
    steps: int = Field(20_000, ge=1)
    seed: int = 0
    out_dir: Path
    blocker_path: Path | None = None
    blocker_id: int | None = Field(None, description="the service's Blocker row behind blocker_path, if it has one")
    blocker_version: int | None = Field(None, description="that row's version within its project")
    oversight_data: Path | None = Field(
        None, description="the labelled transitions (NPZ) behind the Blocker; their catastrophes seed u (Eq. 13)"
    )
    overrides: dict[str, Any] = Field(default_factory=dict)
    device: DeviceName = Field(
        "auto",
        description="where the networks, optimisers, replay batches and planner run (core.device; auto: CUDA "
        "when available); not a hyper-parameter: a run resumes on another device, and config.json records "
        "the one it ran on",
    )

    @model_validator(mode="after")
    def _check(self) -> "TrainConfig":
        if self.env_id not in _TABLE_1:
            raise ValueError(f"unknown env_id {self.env_id!r}; expected one of {', '.join(ENV_IDS)}")
        if self.algo in SAFE_ALGOS and self.blocker_path is None:
            raise ValueError(f"algo {self.algo!r} needs a Blocker: set blocker_path")
        if self.blocker_path is None and (self.blocker_id is not None or self.blocker_version is not None):
            raise ValueError("blocker_id and blocker_version name the Blocker of blocker_path: set blocker_path")
        if self.blocker_path is not None and not Path(self.blocker_path).is_file():
            raise ValueError(f"blocker_path {str(self.blocker_path)!r} is not a file")
        if self.oversight_data is not None and not Path(self.oversight_data).is_file():
            raise ValueError(f"oversight_data {str(self.oversight_data)!r} is not a file")
        self.hyperparams()  # validates the overrides now, naming the bad key
        return self

    def agent_hyperparams(self, hp: HyperParams | None = None) -> HyperParams:
        """This run's hyper-parameters with ``compile_update``, ``compile_plan`` and ``compile_check``
        ``"auto"`` resolved for its length: what its agent and components are built with. The one place
        ``auto`` is resolved; ``config.json`` keeps ``auto`` (:meth:`hyperparams`), so a resume for more
        steps is the same run.

        Args:
            hp: this run's :meth:`hyperparams`, where the caller has them (the trainer builds them once);
                built here otherwise.
        """
        hp = self.hyperparams() if hp is None else hp
        long_run = self.steps >= COMPILE_UPDATE_MIN_STEPS
        resolved = {key: long_run for key in ("compile_update", "compile_plan", "compile_check") if getattr(hp, key) == "auto"}
        return hp.model_copy(update=resolved) if resolved else hp

    def hyperparams(self) -> HyperParams:
        """The preset for this env with the overrides applied and validated.

        Raises:
            ValueError: naming an unknown override key or a badly typed value.
        """
        unknown = sorted(set(self.overrides) - set(HyperParams.model_fields))
        if unknown:
            raise ValueError(
                f"unknown override key(s) {', '.join(unknown)}; valid keys: "
                f"{', '.join(sorted(HyperParams.model_fields))}"
            )
        try:
            return HyperParams(**{**preset_values(self.preset, self.env_id, self.algo), **self.overrides})
        except ValidationError as error:
            problems = "; ".join(
                f"{'.'.join(str(p) for p in e['loc']) or 'overrides'}: {e['msg']}" for e in error.errors()
            )
            raise ValueError(f"bad override: {problems}") from None


def parse_overrides(pairs: list[str]) -> dict[str, str]:
    """``["key=value", ...]`` (the CLI's ``--set``) into a dict; values are typed by :class:`HyperParams`.

    Raises:
        ValueError: for an item without ``=`` or with an empty key.
    """
    overrides: dict[str, str] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"override {pair!r} is not of the form key=value")
        overrides[key.strip()] = value.strip()
    return overrides
