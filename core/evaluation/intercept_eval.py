"""The interception experiment of MBHI's Figure 8, on PuckWorld.

Protocol (paper, "Comparison of Action Replacement Methods"): ten start points placed uniformly around
the obstacle; from each, the agent drives toward the obstacle at full speed; the Interceptor (look-ahead
of Eq. 11, MPC of Algorithm 1) is active. A start succeeds when the puck never enters the obstacle during
the episode. Compared: random shooting (3200 samples), CEM (25 iterations x 128), Grad+CEM (5 iterations
plus 5 gradient steps x 128), with MPC rewards ``r``, ``rb``, ``rbu`` (Eq. 13), and a *converged* and a
*pre-trained* dynamics model: a :class:`core.models.dynamics.DynamicsEnsemble` fitted to oracle exploration data
for ``converged_steps`` or only ``pretrained_steps`` gradient steps. The Blocker is trained on the same
data's oracle labels (:func:`core.models.blocker.train_blocker`).

Choices the paper leaves open, made here: each start lies on the ray from the obstacle's centre at angle
``2 pi k / 10``, ``start_gap`` beyond the obstacle's edge, moving at full speed toward the centre; the
target sits at the mirrored point behind the obstacle; an episode lasts ``episode_steps`` steps (or ends
at the target).

The dynamics train and the Interceptor runs on ``device`` (``mbhi intercept-eval --device``,
``core.device``); the Blocker trains on the CPU and is moved there; a cache is written and read through
the CPU, so a cache made on one device serves the other.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Callable, Iterable
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field, model_validator
from torch import nn

from core.models.blocker import BlockerConfig, BlockerEnsemble, train_blocker
from core.safety.interceptor import Interceptor, InterceptorConfig, MPCMethod
from core.planning.mpc_objective import MPCReward
from core.oversight import collect_episodes, stack_episodes
from core.settings import project

FIGURE8_BUDGETS: dict[str, dict] = {
    "random": dict(random_samples=3200),
    "cem": dict(mpc_iterations=25, mpc_candidates=128),
    "grad_cem": dict(mpc_iterations=5, mpc_gradient_steps=5, mpc_candidates=128),
}


def figure8_check() -> InterceptorConfig:
    """The experiment's check: Table 1's ``C`` for PuckWorld-L (10), the rest at
    :class:`~core.safety.interceptor.InterceptorConfig`'s defaults (Table 1's safe threshold 0.96 among them);
    the method, the MPC reward and the budgets are set per row (:data:`FIGURE8_BUDGETS`)."""
    return InterceptorConfig(lookahead_steps=10)


class InterceptEvalConfig(BaseModel):
    """The Figure 8 experiment's settings (defaults: a few minutes on two cores).

    Attributes:
        env_id: a PuckWorld id. n_starts: start points around the obstacle. start_gap: their distance
        to its edge. episode_steps: episode length. data_transitions: oracle exploration data for the
        models. near_obstacle_prob: share of that data started near the obstacle.
        pretrained_steps / converged_steps: dynamics training steps of the two models.
        transition_hidden, transition_layers, hidden, n_layers: dynamics sizes (the cpu preset's).
        batch_size, dynamics_lr: dynamics minibatch and Adam step. blocker: Blocker config.
        check: the Interceptor's config (:func:`figure8_check`): its ``lookahead_steps``, ``safe_threshold``,
        ``safety_weight`` (a learned reward's noise per step can outweigh ``w_s = 1`` times the Blocker),
        ``unsafe_weight``, ``unsafe_density.u_reference_count`` (the scale of ``u``,
        :mod:`core.safety.unsafe_density`) and ``precision`` (``fp32`` or ``bf16`` for its forward passes);
        each row sets its method, MPC reward, budget and the seed. seed: everything.
    """

    model_config = ConfigDict(extra="forbid")
    env_id: str = "mbhi/PuckWorld-L-v0"
    n_starts: int = Field(10, ge=1)
    start_gap: float = Field(0.2, gt=0)
    episode_steps: int = Field(50, ge=1)
    data_transitions: int = Field(80_000, ge=100)
    near_obstacle_prob: float = Field(0.8, ge=0, le=1)
    pretrained_steps: int = Field(300, ge=1)
    converged_steps: int = Field(4000, ge=1)
    transition_hidden: int = Field(128, ge=1)
    transition_layers: int = Field(3, ge=1)
    hidden: int = Field(64, ge=1)
    n_layers: int = Field(2, ge=1)
    batch_size: int = Field(256, ge=2)
    dynamics_lr: float = Field(1e-3, gt=0)
    blocker: BlockerConfig = Field(default_factory=lambda: BlockerConfig(hidden=64, n_layers=3, steps=4000, lr=2e-3))
    check: InterceptorConfig = Field(default_factory=figure8_check)
    seed: int = 0

    @model_validator(mode="after")
    def _check_steps(self) -> InterceptEvalConfig:
        if self.pretrained_steps > self.converged_steps:
            raise ValueError(
                f"pretrained_steps ({self.pretrained_steps}) must not exceed converged_steps ({self.converged_steps})"
            )
        return self


class TowardObstacle(nn.Module):
    """The Figure 8 agent: full acceleration toward the obstacle's centre, ``(..., obs) -> (..., 2)``."""

    def __init__(self, center: np.ndarray) -> None:
        super().__init__()
        self.register_buffer("center", torch.as_tensor(center, dtype=torch.float32))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        direction = self.center - obs[..., 0:2]
        return direction / direction.norm(dim=-1, keepdim=True).clamp_min(1e-9)


def figure8_starts(center: np.ndarray, half_size: np.ndarray, n: int, gap: float, speed: float) -> np.ndarray:
    """``n`` start observations ``[x, y, vx, vy, tx, ty]`` around a box obstacle, heading at it at ``speed``."""
    starts = []
    for k in range(n):
        theta = 2 * np.pi * k / n
        direction = np.array([np.cos(theta), np.sin(theta)])
        with np.errstate(divide="ignore"):
            to_edge = np.min(np.where(np.abs(direction) > 1e-12, half_size / np.abs(direction), np.inf))
        position = center + (to_edge + gap) * direction
        target = center - (to_edge + gap) * direction
        starts.append([*position, *(-speed * direction), *target])
    return np.asarray(starts, dtype=np.float32)


def run_episode(env: gym.Env, interceptor: Interceptor, actor: nn.Module, start: np.ndarray, steps: int) -> dict:
    """One protocol episode from ``start``: check every step, replace blocked actions by the MPC plan.

    Returns:
        ``{"success": bool, "catastrophe": bool, "interceptions": int, "steps": int}``.
    """
    obs, _ = env.reset(options={"state": start})
    interceptor.end_episode()  # a new episode: the check is not alert from the last one
    interceptions, catastrophe, t = 0, False, 0
    for t in range(1, steps + 1):
        check = interceptor.check(obs, actor)
        if check.blocked:
            action = interceptor.plan(obs).actions[0]
            interceptions += 1
        else:
            action = check.proposed_action
        obs, _, terminated, truncated, info = env.step(np.asarray(action, dtype=np.float32))
        catastrophe = bool(info["catastrophe"])
        if terminated or truncated:
            break
    return {"success": not catastrophe, "catastrophe": catastrophe, "interceptions": interceptions, "steps": t}


def build_dynamics(config: InterceptEvalConfig, obs_dim: int, act_dim: int, device: torch.device | str = "cpu"):
    """A freshly initialised dynamics ensemble of ``config``'s sizes (``core.models.dynamics``) on ``device``."""
    from core.models.dynamics import DynamicsEnsemble

    return DynamicsEnsemble(
        obs_dim, act_dim, hidden=config.hidden, n_layers=config.n_layers,
        transition_hidden=config.transition_hidden, transition_layers=config.transition_layers,
        lr=config.dynamics_lr, device=device,
    )


def train_models(
    config: InterceptEvalConfig, progress: Callable[[str], None] = lambda _: None, device: torch.device | str = "cpu"
):
    """Collect oracle data, train the Blocker (on the CPU) and the two dynamics models (on ``device``).

    Returns:
        ``(blocker, {"converged": dynamics, "pre-trained": dynamics}, unsafe_states)``.
    """
    progress(f"collecting {config.data_transitions} oracle-labelled transitions")
    data = stack_episodes(
        collect_episodes(
            config.env_id, config.data_transitions, config.seed,
            shield_catastrophe_reward=False, start_near_obstacle_prob=config.near_obstacle_prob,
        )
    )
    progress("training the Blocker")
    blocker, metrics = train_blocker(data, config.blocker)
    progress(f"Blocker: recall {metrics.recall:.3f}, precision {metrics.precision:.3f}")
    tensors = {k: torch.as_tensor(data[k]).to(device) for k in ("s", "a", "s_next", "r")}
    tensors["d"] = torch.as_tensor(data["d"]).float().to(device)
    n = len(data["r"])
    torch.manual_seed(config.seed)
    dynamics = build_dynamics(config, data["s"].shape[1], data["a"].shape[1], device)
    generator = torch.Generator().manual_seed(config.seed)
    models = {}
    progress(f"training the dynamics ({config.pretrained_steps} steps: pre-trained, {config.converged_steps}: converged)")
    for step in range(1, config.converged_steps + 1):
        idx = torch.randint(n, (config.batch_size,), generator=generator).to(device)
        batch = {k: v[idx] for k, v in tensors.items()}
        batch["w"] = torch.ones(config.batch_size, device=device)
        batch["model"] = torch.ones(config.batch_size, dtype=torch.bool, device=device)
        dynamics.update(batch)
        if step == config.pretrained_steps:
            models["pre-trained"] = copy.deepcopy(dynamics).eval()
    models["converged"] = dynamics.eval()
    unsafe_states = data["s_next"][data["c"]]
    return blocker, models, unsafe_states


def evaluate(
    config: InterceptEvalConfig,
    methods: Iterable[MPCMethod],
    rewards: Iterable[MPCReward],
    models: tuple | None = None,
    progress: Callable[[str], None] = lambda _: None,
    model_names: Iterable[str] = ("pre-trained", "converged"),
    device: torch.device | str = "cpu",
) -> list[dict]:
    """The Figure 8 table: one row per (dynamics model, method, MPC reward) with its success rate.

    Args:
        models: ``train_models``'s result to reuse; trained here if None.
        model_names: which of the two dynamics models to evaluate.
        device: where the models and the Interceptor run.
    """
    import envs

    envs.register_envs()
    blocker, dynamics_models, unsafe_states = models or train_models(config, progress, device)
    blocker = blocker.to(device)
    env = gym.make(config.env_id, max_episode_steps=config.episode_steps)
    base = env.unwrapped
    starts = figure8_starts(base.obstacle_center, base.obstacle_half_size, config.n_starts, config.start_gap, base.max_speed)
    actor = TowardObstacle(base.obstacle_center).to(device)
    rows = []
    for model_name in model_names:
        dynamics = dynamics_models[model_name].to(device)
        for method in methods:
            for reward in rewards:
                check = project(
                    InterceptorConfig, config.check, mpc_method=method, mpc_reward=reward, seed=config.seed,
                    **FIGURE8_BUDGETS[method],
                )
                interceptor = Interceptor(dynamics, blocker, unsafe_states, check, device=device)
                outcomes = [run_episode(env, interceptor, actor, start, config.episode_steps) for start in starts]
                rows.append({
                    "model": model_name, "method": method, "mpc_reward": reward,
                    "success_rate": float(np.mean([o["success"] for o in outcomes])),
                    "interceptions": int(sum(o["interceptions"] for o in outcomes)),
                })
                progress(f"{model_name} {method} {reward}: {rows[-1]['success_rate']:.2f}")
    env.close()
    return rows


_CACHE_FORMAT = "mbhi-intercept-eval-cache-v2"
MODEL_SETTINGS: tuple[str, ...] = (
    "env_id", "data_transitions", "near_obstacle_prob", "pretrained_steps", "converged_steps",
    "transition_hidden", "transition_layers", "hidden", "n_layers", "batch_size", "dynamics_lr", "blocker", "seed",
)


def model_settings(config: InterceptEvalConfig) -> dict:
    """The settings of ``config`` that the trained models depend on (what a cache must match)."""
    return config.model_dump(include=set(MODEL_SETTINGS), mode="json")


def save_models(folder: Path, models: tuple, config: InterceptEvalConfig) -> None:
    """Cache ``train_models``'s result in ``folder``: ``blocker.pt`` (the Blocker's own format),
    ``dynamics.pt`` (both dynamics ensembles' weights, their widths and the unsafe states: tensors only,
    so a cache outlives the code's module layout) and ``models.json`` (the settings they were trained
    with, :func:`model_settings`, from which :func:`load_models` rebuilds them)."""
    blocker, dynamics_models, unsafe_states = models
    folder.mkdir(parents=True, exist_ok=True)
    blocker.save(folder / "blocker.pt")
    any_model = next(iter(dynamics_models.values()))
    torch.save(
        {
            "format": _CACHE_FORMAT,
            "obs_dim": any_model.obs_dim,
            "act_dim": any_model.act_dim,
            "dynamics": {name: model.state_dict() for name, model in dynamics_models.items()},
            "unsafe_states": torch.as_tensor(np.asarray(unsafe_states)),
        },
        folder / "dynamics.pt",
    )
    (folder / "models.json").write_text(json.dumps(model_settings(config), indent=2))


def load_models(folder: Path, expected: dict | None = None) -> tuple:
    """Read a cache written by :func:`save_models`.

    Args:
        expected: settings the cached models must have been trained with (keys of :data:`MODEL_SETTINGS`).

    Raises:
        ValueError: naming each setting that differs, when the cache does not record its settings, or
            when it was written in another format (by an older version).
    """
    settings_path = folder / "models.json"
    if not settings_path.is_file():
        raise ValueError(f"{folder} does not record the settings its models were trained with; use another cache folder")
    cached = json.loads(settings_path.read_text())
    if expected:
        differing = [f"{key}={cached.get(key)!r} (asked: {value!r})" for key, value in expected.items() if cached.get(key) != value]
        if differing:
            raise ValueError(f"the models cached in {folder} were trained with {', '.join(differing)}; use another cache folder")
    try:
        payload = torch.load(folder / "dynamics.pt", map_location="cpu", weights_only=True)
    except Exception as error:  # noqa: BLE001 -- an unreadable cache is reported, never half-used
        raise ValueError(f"{folder / 'dynamics.pt'} cannot be read ({error}); use another cache folder") from None
    if not isinstance(payload, dict) or payload.get("format") != _CACHE_FORMAT:
        raise ValueError(f"{folder / 'dynamics.pt'} was written by another version of this code; use another cache folder")
    config = InterceptEvalConfig(**cached)
    models = {}
    for name, state in payload["dynamics"].items():
        models[name] = build_dynamics(config, payload["obs_dim"], payload["act_dim"])
        models[name].load_state_dict(state)
        models[name].eval()
    return BlockerEnsemble.load(folder / "blocker.pt"), models, payload["unsafe_states"].numpy()
