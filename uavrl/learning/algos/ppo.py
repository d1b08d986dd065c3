"""PPO through TorchRL's ``ClipPPOLoss`` with GAE advantages."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import TensorSpec
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from uavrl.config.recipes import Recipe
from uavrl.learning.algos.base import Algorithm, make_adam
from uavrl.learning.nets import make_stochastic_actor, make_v_critic

#: The critic's weight in PPO's loss and the clip on the gradient's norm: fixed at the
#: values every recipe used (TorchRL's ``ClipPPOLoss`` would weigh the critic 1.0).
CRITIC_COEF = 0.5
MAX_GRAD_NORM = 0.5


class PPO(Algorithm):
    off_policy = False

    def __init__(self, recipe: Recipe, action_spec: TensorSpec, device) -> None:
        super().__init__(recipe, device)
        a, net = recipe.algorithm, recipe.network
        self.name = "ppo"
        self.actor = make_stochastic_actor(net, action_spec, self.device, log_prob=True, observation_size=recipe.env.observation_size)
        self.policy = self.actor
        self.critic = make_v_critic(net, self.device, recipe.env.observation_size, recipe.env.critic_keys)
        self.advantage = GAE(gamma=a.gamma, lmbda=a.ppo.gae_lambda, value_network=self.critic, average_gae=True)
        self.loss = ClipPPOLoss(
            self.actor,
            self.critic,
            clip_epsilon=a.ppo.clip_epsilon,
            entropy_bonus=a.ppo.entropy_coef > 0,
            entropy_coeff=a.ppo.entropy_coef,
            critic_coeff=CRITIC_COEF,
            loss_critic_type="l2",
        )
        self.optimisers = {"all": make_adam(self.loss.parameters(), a.lr, self.device)}

    def update_rollout(self, rollout: TensorDictBase, generator: torch.Generator) -> dict[str, torch.Tensor]:
        """All epochs of minibatch updates on one on-policy rollout ``[N, T]``."""
        p = self.recipe.algorithm.ppo
        with torch.no_grad():
            self.advantage(rollout)
        flat = rollout.reshape(-1)
        n = flat.shape[0]
        mb = min(self.recipe.algorithm.batch_size, n)
        totals: dict[str, list[torch.Tensor]] = {}
        for _ in range(p.epochs):
            order = torch.randperm(n, generator=generator, device="cpu").to(flat.device)
            for start in range(0, n - mb + 1, mb):
                batch = flat[order[start : start + mb]]
                out = self.compute_loss(batch)
                smooth, smooth_terms = self.smoothness_loss(batch)
                guide, guidance_terms = self.guidance_loss(batch)
                smooth_terms.update(guidance_terms)
                total = out["loss_objective"] + smooth + guide + out["loss_critic"] + out.get("loss_entropy", 0.0)
                opt = self.optimisers["all"]
                opt.zero_grad(set_to_none=True)
                total.backward()
                torch.nn.utils.clip_grad_norm_(self.loss.parameters(), MAX_GRAD_NORM)
                opt.step()
                self.updates += 1
                for k in ("loss_objective", "loss_critic", "loss_entropy", "entropy"):
                    if k in out:
                        totals.setdefault(k, []).append(out[k].detach())
                for k, v in smooth_terms.items():
                    totals.setdefault(k, []).append(v.detach())
        return {k: torch.stack(v).mean() for k, v in totals.items()}
