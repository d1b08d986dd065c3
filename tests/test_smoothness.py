"""CAPS smoothness terms (``algorithm.smoothness``): hand values, gradients only into the
actor, every algorithm's update uses them, and they make the policy smoother."""

from __future__ import annotations

import pytest
import torch
from test_algos import SPEC, _batch, _ppo_rollout, _tiny

from uavrl.config.recipes import RecipeError, load_recipe
from uavrl.evaluation.actors import deterministic_action_fn
from uavrl.learning.algos import make_algorithm

ON = ["algorithm.smoothness.temporal=1.0", "algorithm.smoothness.spatial=0.5"]


def test_terms_are_the_mean_action_differences():
    """CAPS's mean distances between actions (one action number: |.| is the norm)."""
    algo = _tiny("sac_v2", *ON)
    batch = _batch(64)
    act = deterministic_action_fn(algo.actor)
    torch.manual_seed(3)
    total, terms = algo.smoothness_loss(batch)
    torch.manual_seed(3)
    noise = torch.randn_like(batch["observation"]) * 0.05
    a = act(batch["observation"])
    temporal = (a - act(batch["next", "observation"])).abs().mean()
    spatial = (a - act(batch["observation"] + noise)).abs().mean()
    torch.testing.assert_close(terms["loss_smooth_temporal"], temporal)
    torch.testing.assert_close(terms["loss_smooth_spatial"], spatial)
    torch.testing.assert_close(total, 1.0 * temporal + 0.5 * spatial)


def test_compiled_terms_are_the_eager_terms():
    """With ``training.compile`` the terms run through torch.compile (one forward of
    the stacked states) and give the eager values and gradients."""
    import torch._inductor.config as inductor_config

    with inductor_config.patch(fallback_random=True):  # the compiled noise is eager's
        eager, compiled = _tiny("sac_v2", *ON), _tiny("sac_v2", *ON, "training.compile=true")
        compiled.loss.load_state_dict(eager.loss.state_dict())
        batch = _batch(64)
        got = {}
        for name, algo in (("eager", eager), ("compiled", compiled)):
            torch.manual_seed(5)
            total, terms = algo.smoothness_loss(batch)
            algo.loss.zero_grad(set_to_none=True)
            total.backward()
            got[name] = terms, [p.grad for p in algo.actor.parameters()]
        assert hasattr(compiled._smooth_terms, "_torchdynamo_orig_callable")  # torch.compile's wrapper
        assert not hasattr(eager._smooth_terms, "_torchdynamo_orig_callable")
        for key in ("loss_smooth_temporal", "loss_smooth_spatial"):
            torch.testing.assert_close(got["compiled"][0][key], got["eager"][0][key], rtol=1e-4, atol=1e-6)
        for a, b in zip(got["eager"][1], got["compiled"][1], strict=True):
            torch.testing.assert_close(b, a, rtol=1e-3, atol=1e-6)


def test_off_by_default_and_costs_nothing():
    algo = _tiny("sac_v2")
    assert algo.smoothness_loss(_batch(8)) == (0.0, {})
    assert not {"loss_smooth_temporal", "loss_smooth_spatial"} & set(algo.update(_batch(32)))


@pytest.mark.parametrize("name", ["sac", "sac_v2", "td3", "ppo"])
def test_gradient_reaches_the_actor_only(name):
    algo = _tiny(name, *ON)
    total, _ = algo.smoothness_loss(_batch(64))
    algo.loss.zero_grad(set_to_none=True)
    total.backward()

    def touched(p):
        return p.grad is not None and bool(p.grad.abs().sum() > 0)

    actor = {id(p) for p in algo.actor.parameters()}
    assert not [n for n, p in algo.loss.named_parameters() if id(p) not in actor and touched(p)]
    # ... and it reaches what the actor's optimiser steps (the same tensors).
    opt = algo.optimisers.get("actor") or algo.optimisers["all"]
    assert any(touched(p) for group in opt.param_groups for p in group["params"])


@pytest.mark.parametrize("name", ["sac_v2", "td3"])
def test_each_update_reports_the_terms(name):
    algo = _tiny(name, *ON)
    metrics = algo.update(_batch(32))  # TD3: the first update moves the actor
    assert {"loss_smooth_temporal", "loss_smooth_spatial"} <= set(metrics)


def test_ppo_iteration_reports_the_terms():
    algo = _tiny("ppo", *ON, "algorithm.ppo.epochs=1")
    metrics = algo.update_rollout(_ppo_rollout(algo), torch.Generator().manual_seed(0))
    assert {"loss_smooth_temporal", "loss_smooth_spatial"} <= set(metrics)


@pytest.mark.parametrize("name", ["sac_v2", "td3"])
def test_the_temporal_term_makes_consecutive_actions_closer(name):
    """The same updates on the same batches with and without the term: with it, the
    policy's action changes less from one state of a transition to the next."""

    def trained(*overrides: str):
        algo = _tiny(name, "algorithm.td3.policy_delay=1", *overrides)
        for i in range(60):
            torch.manual_seed(i)
            algo.update(_batch(32, seed=i % 4))
        act = deterministic_action_fn(algo.actor)
        b = _batch(512, seed=99)
        with torch.no_grad():
            return (act(b["observation"]) - act(b["next", "observation"])).abs().mean()

    plain, smooth = trained(), trained("algorithm.smoothness.temporal=5.0")
    assert smooth < 0.5 * plain, (float(plain), float(smooth))


@pytest.mark.parametrize("bad", ["temporal=-1", "spatial=-0.1", "temporal=fast"])
def test_bad_values_name_the_key(bad):
    with pytest.raises(RecipeError, match=f"algorithm.smoothness.{bad.split('=')[0]}"):
        load_recipe("recipes/quick.yaml", [f"algorithm.smoothness.{bad}"])


def test_recipe_builds_with_smoothness_on_every_algorithm():
    for name in ("sac", "sac_v2", "td3", "ppo"):
        r = load_recipe("recipes/quick.yaml", [f"algorithm.name={name}", *ON])
        assert make_algorithm(r, SPEC, "cpu").recipe.algorithm.smoothness.enabled
