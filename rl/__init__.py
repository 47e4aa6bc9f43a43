"""The agent: the Gymnasium environment (§4.1) with its trainee sources and reward, DDPG (§4.2, Table I),
training (Algorithm 1, one seed or many), regulation (Algorithm 2) and the analytic optimum.

``rl`` owns torch; its pieces are imported lazily, so that importing ``rl`` (the gymnasium registration)
stays light.
"""

from __future__ import annotations

import importlib

__all__ = ["EngagementEnv", "EnvConfig", "DDPG", "DDPGConfig", "train", "regulate", "optimal_engagement",
           "optimal_constant_authority", "reward_optimum", "reward_optimal_engagement", "MedianEnsemble",
           "GeneralistRecipe"]

_WHERE = {
    "EngagementEnv": "rl.env", "EnvConfig": "rl.env",
    "DDPG": "rl.ddpg", "DDPGConfig": "rl.ddpg",
    "train": "rl.training", "regulate": "rl.training",
    "optimal_engagement": "rl.optimum", "optimal_constant_authority": "rl.optimum",
    "reward_optimum": "rl.optimum", "reward_optimal_engagement": "rl.optimum",
    "MedianEnsemble": "rl.ensemble", "GeneralistRecipe": "rl.reproduce",
}


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'rl' has no attribute {name!r}")


def _register() -> None:
    import gymnasium

    if "dualtrain/Engagement-v0" not in gymnasium.registry:
        gymnasium.register(id="dualtrain/Engagement-v0", entry_point="rl.env:EngagementEnv")


try:  # registering needs only gymnasium, which is light
    _register()
except ImportError:  # pragma: no cover
    pass
