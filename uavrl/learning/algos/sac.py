"""SAC through TorchRL's ``SACLoss``, in two forms.

- ``sac`` (the paper, Haarnoja et al. 2018): actor, two Q critics, a V critic and
  its target V (``value_network=``). ``delay_qvalue=False``: the Q nets are trained
  against ``r + gamma * V_target(s')`` and the V target uses the online Qs, as in
  the paper's eqs. 2-10. Each Q net trains on its own half of the batch (TorchRL's
  v1 loss), and the temperature is learned as in the 2019 form (docs/training.md).
- ``sac_v2`` (Haarnoja et al. 2019, the common default): no V net; target Q nets,
  learned temperature.

Both: ``algorithm.sac.alpha: auto`` learns the temperature (an ``alpha`` optimiser);
a number fixes it (``SACLoss(fixed_alpha=True)``, no ``alpha`` optimiser).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import TensorSpec
from torchrl.objectives import SACLoss, SoftUpdate

from uavrl.config.recipes import Recipe
from uavrl.learning.algos.base import Algorithm, make_adam
from uavrl.learning.nets import make_q_critic, make_stochastic_actor, make_v_critic


class SAC(Algorithm):
    def __init__(self, recipe: Recipe, action_spec: TensorSpec, device) -> None:
        super().__init__(recipe, device)
        a, net = recipe.algorithm, recipe.network
        obs = recipe.env.observation_size
        self.name = a.name
        paper = a.name == "sac"
        self.actor = make_stochastic_actor(net, action_spec, self.device, observation_size=obs)
        self.policy = self.actor
        self.loss = SACLoss(
            self.actor,
            make_q_critic(net, self.device, observation_size=obs, privileged=recipe.env.critic_keys),
            value_network=make_v_critic(net, self.device, obs, recipe.env.critic_keys) if paper else None,
            num_qvalue_nets=2,
            loss_function="l2",
            alpha_init=a.sac.initial_alpha,
            fixed_alpha=not a.sac.learns_alpha,
            target_entropy=a.sac.target_entropy if a.sac.target_entropy is not None else "auto",
            action_spec=action_spec,
            delay_actor=False,
            delay_qvalue=not paper,
            delay_value=True,
        )
        self.loss.make_value_estimator(gamma=a.gamma)
        self.target_updater = SoftUpdate(self.loss, tau=a.tau)
        critic_params = list(self.loss.qvalue_network_params.flatten_keys().values())
        if paper:
            critic_params += list(self.loss.value_network_params.flatten_keys().values())
        self.optimisers = {
            "actor": make_adam(self.loss.actor_network_params.flatten_keys().values(), a.lr, self.device),
            "critic": make_adam(critic_params, a.lr, self.device),
        }
        if a.sac.learns_alpha:
            self.optimisers["alpha"] = make_adam([self.loss.log_alpha], a.sac.alpha_lr or a.lr, self.device)

    def update(self, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        out = self.compute_loss(batch)
        smooth, smooth_terms = self.smoothness_loss(batch)
        guide, guidance_terms = self.guidance_loss(batch)
        smooth_terms.update(guidance_terms)
        total = out["loss_actor"] + smooth + guide + out["loss_qvalue"] + out.get("loss_value", 0.0)
        if "alpha" in self.optimisers:
            total = total + out["loss_alpha"]
        for o in self.optimisers.values():
            o.zero_grad(set_to_none=True)
        total.backward()
        for o in self.optimisers.values():
            o.step()
        self.target_updater.step()
        self.updates += 1
        metrics = {k: out[k].detach() for k in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy") if k in out}
        if "loss_value" in out:
            metrics["loss_value"] = out["loss_value"].detach()
        metrics.update({k: v.detach() for k, v in smooth_terms.items()})
        return metrics
