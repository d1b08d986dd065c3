"""TD3 through TorchRL's ``TD3Loss``: twin critics, target policy smoothing, delayed actor.

``TD3Loss``'s forward computes the actor and critic losses on every call; the delay of
the actor (and of the target updates) is this loop's. So the update calls the loss's
own ``value_loss`` on every update and its ``actor_loss`` only on every
``policy_delay``-th, as TorchRL's sota-implementations/td3 does: the same numbers as
the forward's, bit for bit (the actor loss draws no random numbers), without an
actor and twin-critic forward that half the updates threw away.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.data import TensorSpec
from torchrl.modules import AdditiveGaussianModule
from torchrl.objectives import SoftUpdate, TD3Loss

from uavrl.config.recipes import Recipe
from uavrl.learning.algos.base import Algorithm, make_adam
from uavrl.learning.nets import make_deterministic_actor, make_q_critic


class TD3(Algorithm):
    def __init__(self, recipe: Recipe, action_spec: TensorSpec, device) -> None:
        super().__init__(recipe, device)
        a, net = recipe.algorithm, recipe.network
        self.name = "td3"
        noise = a.td3.exploration_noise
        # The actor carries sigma for stochastic evaluation; the collector's policy adds it.
        self.actor = make_deterministic_actor(
            net, action_spec, self.device, exploration_noise=noise, observation_size=recipe.env.observation_size
        )
        self.policy = TensorDictSequential(
            self.actor,
            AdditiveGaussianModule(
                spec=action_spec, sigma_init=1.0, sigma_end=1.0, annealing_num_steps=1, std=noise, device=self.device
            ),
        )
        self.loss = TD3Loss(
            self.actor,
            make_q_critic(net, self.device, observation_size=recipe.env.observation_size,
                          privileged=recipe.env.critic_keys),
            action_spec=action_spec,
            num_qvalue_nets=2,
            policy_noise=a.td3.policy_noise,
            noise_clip=a.td3.noise_clip,
            loss_function="l2",
            delay_actor=True,
            delay_qvalue=True,
        )
        self.loss.make_value_estimator(gamma=a.gamma)
        self.target_updater = SoftUpdate(self.loss, tau=a.tau)
        self.optimisers = {
            "actor": make_adam(self.loss.actor_network_params.flatten_keys().values(), a.lr, self.device),
            "critic": make_adam(self.loss.qvalue_network_params.flatten_keys().values(), a.lr, self.device),
        }
        self.delay = a.td3.policy_delay
        self.preactivation_l2 = a.td3.preactivation_l2

    def update(self, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        update_actor = self.updates % self.delay == 0
        loss_qvalue, _ = self.compute_loss_term("value_loss", batch)
        loss_actor = self.compute_loss_term("actor_loss", batch)[0] if update_actor else None
        for o in self.optimisers.values():
            o.zero_grad(set_to_none=True)
        smooth, smooth_terms = self.smoothness_loss(batch) if update_actor else (0.0, {})
        if update_actor:
            guide, guidance_terms = self.guidance_loss(batch)
            smooth, smooth_terms = smooth + guide, {**smooth_terms, **guidance_terms}
        if update_actor and self.preactivation_l2 > 0:
            # TD3Loss has no term against a saturated actor; the actor's own MLP (the
            # parameters its optimiser steps) gives z, its output before tanh.
            with self._autocast():
                z = self.actor[0].module(batch["observation"])
                smooth_terms["loss_preactivation"] = (z * z).mean()
            smooth = smooth + self.preactivation_l2 * smooth_terms["loss_preactivation"]
        total = loss_qvalue + (loss_actor + smooth if update_actor else 0.0)
        total.backward()
        self.optimisers["critic"].step()
        if update_actor:
            self.optimisers["actor"].step()
            self.target_updater.step()
        self.updates += 1
        metrics = {"loss_qvalue": loss_qvalue.detach()}
        if update_actor:
            metrics["loss_actor"] = loss_actor.detach()
        metrics.update({k: v.detach() for k, v in smooth_terms.items()})
        return metrics
