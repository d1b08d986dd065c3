"""Actor and critic builders of the recipe's shape (TorchRL modules)."""

from __future__ import annotations

import torch
from tensordict.nn import (
    InteractionType,
    NormalParamExtractor,
    TensorDictModule,
    TensorDictSequential,
)
from torch import nn
from torchrl.data import Bounded, TensorSpec
from torchrl.modules import MLP, ProbabilisticActor, TanhModule, TanhNormal, ValueOperator

from uavrl.config.recipes import NetworkSection
from uavrl.evaluation.actors import action_bounds
from uavrl.world.stack import OBSERVATION_SIZE

__all__ = [
    "make_stochastic_actor",
    "make_deterministic_actor",
    "make_q_critic",
    "make_v_critic",
    "actor_config",
    "actor_from_config",
]

_ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}


def _mlp(in_features: int, out_features: int, cells: list[int], activation: str, device: torch.device) -> MLP:
    return MLP(
        in_features=in_features,
        out_features=out_features,
        num_cells=list(cells),
        activation_class=_ACTIVATIONS[activation],
        device=device,
    )


def make_stochastic_actor(
    net: NetworkSection, action_spec: TensorSpec, device: torch.device, log_prob: bool = False,
    observation_size: int = OBSERVATION_SIZE,
) -> ProbabilisticActor:
    """A tanh-Gaussian policy: ``observation -> loc, scale -> action`` in the spec's bounds."""
    dim = action_spec.shape[-1]
    body = nn.Sequential(_mlp(observation_size, 2 * dim, net.actor, net.activation, device), NormalParamExtractor(scale_mapping="biased_softplus_1.0"))
    module = TensorDictModule(body, in_keys=["observation"], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={
            "low": action_spec.space.low.reshape(-1, dim)[0].to(device),
            "high": action_spec.space.high.reshape(-1, dim)[0].to(device),
        },
        return_log_prob=log_prob,
        default_interaction_type=InteractionType.RANDOM,
    )


def make_deterministic_actor(
    net: NetworkSection, action_spec: TensorSpec, device: torch.device, exploration_noise: float = 0.0,
    observation_size: int = OBSERVATION_SIZE,
) -> TensorDictSequential:
    """A deterministic tanh policy (TD3).

    ``exploration_noise`` (TD3's sigma) rides along as the actor's attribute of that
    name: stochastic evaluation adds ``N(0, sigma)`` to the action, clipped to the
    bounds (:func:`uavrl.evaluation.evaluate.evaluation_policy`), also for an actor rebuilt
    from a saved recipe. It is not a parameter and not in the state dict.
    """
    dim = action_spec.shape[-1]
    actor = TensorDictSequential(
        TensorDictModule(_mlp(observation_size, dim, net.actor, net.activation, device), in_keys=["observation"], out_keys=["param"]),
        TanhModule(in_keys=["param"], out_keys=["action"], spec=action_spec),
    )
    actor.exploration_noise = float(exploration_noise)
    return actor


def make_q_critic(
    net: NetworkSection, device: torch.device, action_dim: int = 1, observation_size: int = OBSERVATION_SIZE,
    privileged: tuple[tuple[str, int], ...] = (),
) -> ValueOperator:
    """``Q(observation, *privileged, action) -> state_action_value``; ``privileged``: the
    (key, size) of inputs the critic reads beside the observation (``EnvSection.critic_keys``).
    TorchRL's MLP concatenates its inputs."""
    size = observation_size + sum(n for _, n in privileged) + action_dim
    return ValueOperator(_mlp(size, 1, net.critic, net.activation, device),
                         in_keys=["observation", *(k for k, _ in privileged), "action"])


def make_v_critic(net: NetworkSection, device: torch.device, observation_size: int = OBSERVATION_SIZE,
                  privileged: tuple[tuple[str, int], ...] = ()) -> ValueOperator:
    """``V(observation, *privileged) -> state_value``."""
    size = observation_size + sum(n for _, n in privileged)
    return ValueOperator(_mlp(size, 1, net.critic, net.activation, device),
                         in_keys=["observation", *(k for k, _ in privileged)])


def actor_config(actor: nn.Module, net: NetworkSection, observation_size: int, input_class: str) -> dict:
    """What rebuilds ``actor`` with :func:`actor_from_config`, with no env and no
    algorithm: its kind, observation size, action bounds, layers and activation (and
    TD3's exploration noise), saved beside its weights (``policy`` in model.pt and in
    checkpoints), with the input class of what it flies on."""
    low, high = action_bounds(actor)
    stochastic = isinstance(actor, ProbabilisticActor)
    return {"kind": "tanh_normal" if stochastic else "deterministic", "observation_size": int(observation_size),
            "action_low": low.reshape(-1).tolist(), "action_high": high.reshape(-1).tolist(),
            "layers": list(net.actor), "activation": net.activation,
            "log_prob": bool(actor.module[1].return_log_prob) if stochastic else False,
            "exploration_noise": float(getattr(actor, "exploration_noise", 0.0)), "input_class": input_class}


def actor_from_config(config: dict, device: str | torch.device = "cpu") -> nn.Module:
    """The actor :func:`actor_config` describes, with fresh weights (load its state dict)."""
    low = torch.tensor(config["action_low"], dtype=torch.float32)
    high = torch.tensor(config["action_high"], dtype=torch.float32)
    spec = Bounded(low=low, high=high, shape=low.shape, device=device)
    net = NetworkSection(actor=list(config["layers"]), activation=config["activation"])
    dev = torch.device(device)
    if config["kind"] == "tanh_normal":
        return make_stochastic_actor(net, spec, dev, log_prob=config["log_prob"],
                                     observation_size=config["observation_size"])
    if config["kind"] == "deterministic":
        return make_deterministic_actor(net, spec, dev, exploration_noise=config["exploration_noise"],
                                        observation_size=config["observation_size"])
    raise ValueError(f"policy config: kind: expected 'tanh_normal' or 'deterministic', got {config['kind']!r}")
