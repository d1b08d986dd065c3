"""What every algorithm offers the training loop."""

from __future__ import annotations

import contextlib
from collections.abc import Iterable
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn

from uavrl.recipes import Recipe

# The keys a transition needs; the rest of the env's tensordict stays out of the buffer.
TRANSITION_KEYS = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
)


def make_adam(params: Iterable[torch.Tensor], lr: float, device: torch.device) -> torch.optim.Adam:
    """Adam, with torch's fused kernel where it has one (CPU, CUDA).

    The same update rule as the default (foreach) Adam, in one pass over each
    parameter instead of several; the update of a plain-torch SAC at 3 x 512 with
    it is in ``benchmarks/update_throughput.py``.
    """
    fused = torch.device(device).type in ("cpu", "cuda")
    return torch.optim.Adam(list(params), lr=lr, fused=fused or None)


class Algorithm:
    """Networks, a TorchRL loss module, optimisers and one update step.

    Attributes the loop uses: ``policy`` (what the collector runs, exploration
    included), ``actor`` (the policy without exploration noise, for evaluation),
    ``loss`` (the loss module: all learned parameters, targets and temperature),
    ``optimisers`` (by name), ``off_policy``.
    """

    name: str
    off_policy: bool = True
    policy: nn.Module
    actor: nn.Module
    loss: nn.Module
    optimisers: dict[str, torch.optim.Optimizer]

    def __init__(self, recipe: Recipe, device: torch.device) -> None:
        self.recipe = recipe
        self.device = torch.device(device)
        self.updates = 0
        bf16 = recipe.training.precision == "bf16"
        self._autocast = (
            (lambda: torch.autocast(self.device.type, dtype=torch.bfloat16)) if bf16 else contextlib.nullcontext
        )
        self._compiled_loss: nn.Module | None = None
        self._mean_action = None  # the actor's deterministic action, for smoothness terms

    def compute_loss(self, batch: TensorDictBase) -> TensorDictBase:
        """The loss module's forward on ``batch``, under the recipe's precision.

        With ``training.compile: true`` the forward (and its backward, through
        AOTAutograd) runs through ``torch.compile``, compiled on the first call: it
        removes TorchRL's per-call Python and TensorDict overhead, which dominates
        the update of small networks (``benchmarks/update_throughput.py``).
        """
        if self._compiled_loss is None:
            self._compiled_loss = torch.compile(self.loss) if self.recipe.training.compile else self.loss
        with self._autocast():
            return self._compiled_loss(batch)

    def smoothness_loss(self, batch: TensorDictBase) -> tuple[torch.Tensor | float, dict[str, torch.Tensor]]:
        """CAPS's temporal and spatial terms on ``batch`` (``algorithm.smoothness``):
        ``(weighted sum to add to the actor's loss, {name: unweighted term})``.

        TorchRL's loss modules have no hook for a regulariser of the policy, so the
        terms are computed here on the actor's deterministic action
        (:func:`uavrl.nets.deterministic_action_fn`, the same parameters the actor
        optimiser steps) and added to the actor loss by each ``update``.
        """
        s = self.recipe.algorithm.smoothness
        if not s.enabled:
            return 0.0, {}
        if self._mean_action is None:
            from uavrl.nets import deterministic_action_fn

            self._mean_action = deterministic_action_fn(self.actor)
        obs = batch["observation"]
        terms: dict[str, torch.Tensor] = {}
        total: torch.Tensor | float = 0.0
        with self._autocast():
            action = self._mean_action(obs)
            if s.temporal > 0:
                nxt = self._mean_action(batch["next", "observation"])
                terms["loss_smooth_temporal"] = torch.linalg.vector_norm(action - nxt, dim=-1).mean()
                total = total + s.temporal * terms["loss_smooth_temporal"]
            if s.spatial > 0:
                noisy = self._mean_action(obs + s.spatial_sigma * torch.randn_like(obs))
                terms["loss_smooth_spatial"] = torch.linalg.vector_norm(action - noisy, dim=-1).mean()
                total = total + s.spatial * terms["loss_smooth_spatial"]
        return total, terms

    def update(self, batch: TensorDictBase) -> dict[str, torch.Tensor]:  # pragma: no cover - abstract
        raise NotImplementedError

    def state_dict(self) -> dict[str, Any]:
        return {
            "loss": self.loss.state_dict(),
            "optimisers": {k: o.state_dict() for k, o in self.optimisers.items()},
            "updates": self.updates,
            "extra": self.extra_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.loss.load_state_dict(state["loss"])
        for k, o in self.optimisers.items():
            o.load_state_dict(state["optimisers"][k])
        self.updates = int(state["updates"])
        self.load_extra_state(state.get("extra", {}))

    def extra_state(self) -> dict[str, Any]:
        return {}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        pass
