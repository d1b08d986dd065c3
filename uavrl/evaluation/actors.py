"""Reading the actors that :mod:`uavrl.learning.nets` builds, without training code:
their action bounds, and their deterministic action as plain tensor calls (planning one
route at batch 1, where TensorDict overhead would dominate). Evaluation needs both and
sits below learning, so they live here.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict.nn import TensorDictSequential
from torch import nn
from torchrl.modules import ProbabilisticActor, TanhModule

__all__ = ["action_bounds", "deterministic_action_fn"]


def action_bounds(actor: nn.Module) -> tuple[torch.Tensor, torch.Tensor]:
    """``(low, high)`` of an actor built here (tanh-Gaussian or deterministic tanh)."""
    if isinstance(actor, ProbabilisticActor):
        kw = actor.module[1].distribution_kwargs
        return kw["low"], kw["high"]
    if isinstance(actor, TensorDictSequential) and isinstance(actor[-1], TanhModule):
        return actor[-1].action_low, actor[-1].action_high
    raise TypeError(f"action_bounds: expected an actor of uavrl.learning.nets, got {type(actor).__name__}")


def deterministic_action_fn(actor: nn.Module) -> Callable[[torch.Tensor], torch.Tensor]:
    """``observation -> deterministic action`` as plain tensor calls (no TensorDict), for
    planning one trajectory at batch 1, where TensorDict overhead would dominate.

    Works for the actors built here (tanh-Gaussian: tanh of the mean; deterministic
    tanh); it equals the TensorDict policy under ``ExplorationType.DETERMINISTIC``
    (``tests/test_algos.py``).
    """
    low, high = action_bounds(actor)
    if isinstance(actor, ProbabilisticActor):
        mlp = actor.module[0].module[0]
        dim = low.shape[-1]

        def act(obs: torch.Tensor) -> torch.Tensor:
            loc = mlp(obs)[..., :dim]
            return low + (high - low) * (torch.tanh(loc) + 1) / 2

        return act
    mlp = actor[0].module

    def act_det(obs: torch.Tensor) -> torch.Tensor:
        return low + (high - low) * (torch.tanh(mlp(obs)) + 1) / 2

    return act_det
