"""A critic with privileged inputs (asymmetric actor-critic): ``env.critic_preview``
gives the critics the route preview the policy does not read; the policy stays local."""

from __future__ import annotations

import pytest
import torch
from test_recipe_keys import ROOT, TINY

from uavrl import make_env
from uavrl.config.provenance import provenance
from uavrl.config.recipes import EnvSection, RecipeError, load_recipe
from uavrl.learning.policies import load_policy
from uavrl.learning.train import train


def test_the_critic_preview_is_the_route_preview_beside_the_observation():
    """The same two numbers a map-wide observation ends with, under a key of its own; the
    observation stays the paper's 33."""
    torch.manual_seed(0)
    local = make_env("train_obstacles", 3, seed=1, critic_preview=24.0).rollout(30, break_when_any_done=False)
    torch.manual_seed(0)
    wide = make_env("train_obstacles", 3, seed=1, attraction="geodesic", route_preview=24.0).rollout(
        30, break_when_any_done=False)
    assert torch.equal(local["position"], wide["position"])
    assert local["observation"].shape[-1] == 33 and local["critic_preview"].shape[-1] == 2
    torch.testing.assert_close(local["critic_preview"], wide["observation"][..., -2:], rtol=0, atol=0)
    torch.testing.assert_close(local["next", "critic_preview"], wide["next", "observation"][..., -2:], rtol=0, atol=0)
    sin, cos = local["critic_preview"].unbind(-1)
    torch.testing.assert_close(sin**2 + cos**2, torch.ones_like(sin))


def test_evaluation_envs_have_no_privileged_input():
    env = make_env("test_unfamiliar", 2, **EnvSection(critic_preview=24.0).env_kwargs(reward=False))
    assert "critic_preview" not in env.observation_spec


@pytest.mark.parametrize("algo", ["sac_v2", "sac", "ppo"])
def test_the_critics_read_the_preview_and_the_policy_flies_on_the_paper_s_inputs(algo, tmp_path, monkeypatch):
    extra = {"sac_v2": [], "sac": ["algorithm.name=sac"],
             "ppo": ["algorithm.name=ppo", "algorithm.ppo={frames_per_batch: 16, epochs: 2}",
                     "algorithm.batch_size=8"]}[algo]
    recipe = load_recipe(ROOT / "recipes" / "quick.yaml", [*TINY, *extra, f"training.output_dir={tmp_path}",
                                                            "env.critic_preview=10"])
    known = provenance(recipe)
    assert known["input_class"] == "local" and "critic" in known["training_help"]
    seen: dict[str, object] = {}
    from uavrl.learning import learners

    original = learners.ReplayLearner.updates

    def spy(self, batch):
        for metrics in original(self, batch):
            seen["sample"] = self.buffer.sample()
            yield metrics

    monkeypatch.setattr(learners.ReplayLearner, "updates", spy)
    result = train(recipe)
    if algo != "ppo":
        sample = seen["sample"]
        assert sample["critic_preview"].shape[-1] == 2 and sample["next", "critic_preview"].shape[-1] == 2
    actor, loaded = load_policy(result.output_dir / "model.pt")
    assert loaded.env.critic_preview == 10
    first = next(m for m in actor.modules() if isinstance(m, torch.nn.Linear))
    assert first.in_features == 33  # the policy reads the paper's observation alone


def test_a_critic_preview_beside_a_route_preview_is_refused(tmp_path):
    with pytest.raises(RecipeError, match="critic_preview"):
        load_recipe(ROOT / "recipes" / "best-sac.yaml", ["env.critic_preview=24"])
    with pytest.raises(RecipeError, match="critic_preview: expected 0 for td3"):
        load_recipe(ROOT / "recipes" / "quick-td3.yaml", ["env.critic_preview=24"])
    with pytest.raises(RecipeError, match="critic_preview: expected a distance in"):
        load_recipe(ROOT / "recipes" / "quick.yaml", ["env.critic_preview=-1"])
