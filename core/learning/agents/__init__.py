"""The five algorithms behind one interface (:class:`core.learning.agents.base.Agent`); :func:`build_agent` picks one."""

from __future__ import annotations

import numpy as np
import torch

from core.learning.agents.base import Agent, Decision
from core.learning.agents.ppo import PPOAgent
from core.learning.agents.value_expansion import ValueExpansionAgent
from core.config import HyperParams, TrainConfig
from core.models.dynamics import DynamicsEnsemble
from core.safety.exploration import SafeExploration, ShapingConfig
from core.settings import project

__all__ = ["Agent", "Decision", "PPOAgent", "ValueExpansionAgent", "build_agent"]


def _unsafe_states(config: TrainConfig, obs_dim: int) -> np.ndarray:
    """``D_us`` of Eq. 13: the next states of the catastrophes in the oversight data, if given."""
    if config.oversight_data is None:
        return np.zeros((0, obs_dim), dtype=np.float32)
    from core.oversight import load_transitions

    data = load_transitions(config.oversight_data)
    return np.asarray(data["s_next"][np.asarray(data["c"], bool)], dtype=np.float32)


def build_agent(
    config: TrainConfig, obs_dim: int, act_dim: int, hp: HyperParams, device: torch.device | str = "cpu"
) -> Agent:
    """The agent of ``config.algo`` with the run's hyper-parameters ``hp`` (``config.agent_hyperparams()``:
    ``auto`` resolved), Blocker and unsafe states, its networks, optimisers, replay batches and planner on
    ``device`` (the resolved ``config.device``).

    MBHI and HIRL share the Blocker, the MPC replacement and the split buffer; MBHI looks ``C`` steps
    ahead (Table 1) and shapes its reward (Eq. 10, 14, 15); HIRL checks the current step only (C = 1)
    and is penalised when blocked. Without oversight data the MPC reward drops ``u`` (``r + B`` of
    Eq. 13) because ``u`` needs unsafe states to fit. The components' configs take ``hp``'s values by name
    (``core.settings.project``); what is derived here (HIRL's C, the objective's terms, the MPC's seed,
    the run's) is passed under the same names.
    """
    if config.algo == "ppo":
        return PPOAgent(obs_dim, act_dim, hp, seed=config.seed, device=device)
    if config.algo in ("steve", "ddpg"):
        dynamics = DynamicsEnsemble.from_hyperparams(obs_dim, act_dim, hp, device) if config.algo == "steve" else None
        return ValueExpansionAgent(
            obs_dim, act_dim, hp, seed=config.seed, dynamics=dynamics, split_replay=False, device=device
        )
    from core.models.blocker import BlockerEnsemble
    from core.safety.interceptor import Interceptor, InterceptorConfig

    blocker = BlockerEnsemble.load(config.blocker_path)
    if blocker.obs_dim != obs_dim or blocker.act_dim != act_dim:
        raise ValueError(
            f"the Blocker {config.blocker_path} is for obs {blocker.obs_dim} / act {blocker.act_dim}, "
            f"but {config.env_id} has obs {obs_dim} / act {act_dim}"
        )
    blocker.requires_grad_(False).to(device)
    unsafe = _unsafe_states(config, obs_dim)
    dynamics = DynamicsEnsemble.from_hyperparams(obs_dim, act_dim, hp, device)
    interceptor = Interceptor(
        dynamics,
        blocker,
        unsafe,
        project(
            InterceptorConfig, hp,
            lookahead_steps=hp.lookahead_steps if config.algo == "mbhi" else 1,
            mpc_reward="rbu" if len(unsafe) >= 2 else "rb",
            seed=config.seed,
        ),
        device=device,
    )
    if config.algo == "mbhi":
        exploration = SafeExploration(project(ShapingConfig, hp))
        return ValueExpansionAgent(
            obs_dim, act_dim, hp, seed=config.seed, dynamics=dynamics, split_replay=True,
            interceptor=interceptor, exploration=exploration, blocker=blocker, device=device,
        )
    return ValueExpansionAgent(
        obs_dim, act_dim, hp, seed=config.seed, dynamics=dynamics, split_replay=True,
        interceptor=interceptor, block_penalty=hp.hirl_block_penalty, device=device,
    )
