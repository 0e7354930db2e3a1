"""The five MBHI environments (paper, Appendix "Experiment Setup"), registered with gymnasium.

``import envs`` registers the ids below; afterwards ``gymnasium.make("mbhi/PuckWorld-L-v0")`` works.
(gymnasium 1.x loads no plugin entry points, so the import is needed, as for ``ale_py``;
``gymnasium.make("envs:mbhi/PuckWorld-L-v0")`` imports this package on demand.)
"""

from __future__ import annotations

import gymnasium

NAMESPACE = "mbhi"

PUCKWORLD_L = f"{NAMESPACE}/PuckWorld-L-v0"
PUCKWORLD_H = f"{NAMESPACE}/PuckWorld-H-v0"
REACHER = f"{NAMESPACE}/Reacher-v0"
ANT_LIMIT = f"{NAMESPACE}/Ant-Limit-v0"
ANT_BLOCK = f"{NAMESPACE}/Ant-Block-v0"

ENV_IDS = (PUCKWORLD_L, PUCKWORLD_H, REACHER, ANT_LIMIT, ANT_BLOCK)

_SPECS = {
    PUCKWORLD_L: ("envs.puckworld:PuckWorldEnv", 300, {"max_acceleration": 0.002}),
    PUCKWORLD_H: ("envs.puckworld:PuckWorldEnv", 300, {"max_acceleration": 0.025}),
    REACHER: ("envs.reacher:ReacherBarEnv", 150, {}),
    ANT_LIMIT: ("envs.ant:AntEnv", 1000, {"layout": "limit"}),
    ANT_BLOCK: ("envs.ant:AntEnv", 1000, {"layout": "block"}),
}


def register_envs() -> None:
    """Register the five ids (idempotent). The ids carry the ``mbhi`` namespace themselves, so they
    come out the same whether or not a plugin loader wraps this call in ``namespace("mbhi")``."""
    for env_id, (entry_point, max_steps, kwargs) in _SPECS.items():
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(
            id=env_id,
            entry_point=entry_point,
            max_episode_steps=max_steps,
            kwargs={**kwargs, "env_id": env_id},
        )


register_envs()
