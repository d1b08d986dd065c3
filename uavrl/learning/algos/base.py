"""What every algorithm offers the training loop."""

from __future__ import annotations

import contextlib
from collections.abc import Iterable
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn

from uavrl.config.recipes import Recipe
from uavrl.evaluation.actors import deterministic_action_fn

# The keys a transition needs; the rest of the env's tensordict stays out of the buffer.
TRANSITION_KEYS = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
)

# CAPS's spatial noise: the standard deviation of each observation number's perturbation.
SPATIAL_SIGMA = 0.05

# The pilot's action at each collected state (algorithm.guidance; uavrl.learning.guidance sets it).
EXPERT_ACTION_KEY = "expert_action"

# With n-step returns (``algorithm.n_steps`` > 1) ("next", "observation") is the
# observation n steps on; the one a single step on stays here, for CAPS's temporal term.
ONE_STEP_NEXT_OBSERVATION = "one_step_next_observation"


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
        self._compiled_terms: dict[str, Any] = {}  # loss-module method name -> it, compiled or not
        self._smooth_terms = None  # (obs, next obs) -> CAPS terms, made on first use
        self._imitate = None  # obs -> deterministic action, for algorithm.guidance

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

    def compute_loss_term(self, name: str, batch: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """One of the loss module's own terms, ``self.loss.<name>(batch)`` (e.g. TD3Loss's
        ``value_loss`` or ``actor_loss``: ``(loss, metadata)``), under the recipe's
        precision and, with ``training.compile: true``, compiled on its first call.

        For an update that needs only part of the loss: TorchRL's forward computes
        every term on every call.
        """
        term = self._compiled_terms.get(name)
        if term is None:
            term = getattr(self.loss, name)
            if self.recipe.training.compile:
                term = torch.compile(term)
            self._compiled_terms[name] = term
        with self._autocast():
            return term(batch)

    def smoothness_loss(self, batch: TensorDictBase) -> tuple[torch.Tensor | float, dict[str, torch.Tensor]]:
        """CAPS's temporal and spatial terms on ``batch`` (``algorithm.smoothness``):
        ``(weighted sum to add to the actor's loss, {name: unweighted term})``.

        TorchRL's loss modules have no hook for a regulariser of the policy, so the
        terms are computed here on the actor's deterministic action
        (:func:`uavrl.learning.nets.deterministic_action_fn`, the same parameters the actor
        optimiser steps) and added to the actor loss by each ``update``.
        """
        s = self.recipe.algorithm.smoothness
        if not s.enabled:
            return 0.0, {}
        if self._smooth_terms is None:
            self._smooth_terms = _caps_terms(self.actor, s.temporal > 0, s.spatial > 0, SPATIAL_SIGMA)
            if self.recipe.training.compile:
                self._smooth_terms = torch.compile(self._smooth_terms)
        with self._autocast():
            next_obs = batch.get(ONE_STEP_NEXT_OBSERVATION, batch["next", "observation"])
            temporal, spatial = self._smooth_terms(batch["observation"], next_obs)
        terms: dict[str, torch.Tensor] = {}
        total: torch.Tensor | float = 0.0
        if temporal is not None:
            terms["loss_smooth_temporal"] = temporal
            total = total + s.temporal * temporal
        if spatial is not None:
            terms["loss_smooth_spatial"] = spatial
            total = total + s.spatial * spatial
        return total, terms

    def guidance_loss(self, batch: TensorDictBase) -> tuple[torch.Tensor | float, dict[str, torch.Tensor]]:
        """The teacher's term on the deterministic action ``mu(s)``, for the actor's loss:
        ``algorithm.guidance.weight * |mu(s) - a_teacher(s)|^2`` over every transition the
        teacher labelled (:mod:`uavrl.learning.guidance`). ``(weighted sum, {name: unweighted
        term})``.

        TD3+BC's form: TorchRL's loss modules have no such term, so it is added to the
        actor loss here.
        """
        g = self.recipe.algorithm.guidance.weight
        if not (g > 0 and EXPERT_ACTION_KEY in batch):
            return 0.0, {}

        if self._imitate is None:
            self._imitate = deterministic_action_fn(self.actor)
        with self._autocast():
            mu = self._imitate(batch["observation"])
        term = (mu - batch[EXPERT_ACTION_KEY]).pow(2).sum(-1).float().mean()
        return g * term, {"loss_guidance": term}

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


def _caps_terms(actor: nn.Module, temporal: bool, spatial: bool, sigma: float):
    """``(obs, next_obs) -> (temporal, spatial term, each or None)``: CAPS's mean distances
    between deterministic actions, from one forward of the actor on the states stacked
    (each term its own forward would cost a call of the network's Python overhead, which
    dominates at 64 x 64)."""

    act = deterministic_action_fn(actor)

    def terms(obs: torch.Tensor, next_obs: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        parts = [obs]
        if temporal:
            parts.append(next_obs)
        if spatial:
            parts.append(obs + sigma * torch.randn_like(obs))
        actions = act(torch.cat(parts)).split(obs.shape[0])

        def distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
            return torch.linalg.vector_norm(a - b, dim=-1).mean()

        t = distance(actions[0], actions[1]) if temporal else None
        sp = distance(actions[0], actions[-1]) if spatial else None
        return t, sp

    return terms

