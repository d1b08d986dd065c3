"""One file per algorithm: its networks, TorchRL loss module, optimisers and update step."""

from __future__ import annotations

from torchrl.data import TensorSpec

from uavrl.config.recipes import Recipe
from uavrl.learning.algos.base import Algorithm
from uavrl.learning.algos.ppo import PPO
from uavrl.learning.algos.sac import SAC
from uavrl.learning.algos.td3 import TD3

__all__ = ["Algorithm", "make_algorithm"]


def make_algorithm(recipe: Recipe, action_spec: TensorSpec, device) -> Algorithm:
    name = recipe.algorithm.name
    if name in ("sac", "sac_v2"):
        return SAC(recipe, action_spec, device)
    if name == "td3":
        return TD3(recipe, action_spec, device)
    if name == "ppo":
        return PPO(recipe, action_spec, device)
    raise ValueError(f"algorithm.name: unknown algorithm {name!r}")  # pragma: no cover - recipes validate
