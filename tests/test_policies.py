"""The shipped policies (policies/*.pt, from the best study's median seed) still fly.

A change of the env, the transforms or the networks that breaks a shipped policy
fails here: SAC must keep >= 99 % on test II with the start jitter, deterministic.
"""

from pathlib import Path

import pytest

from uavrl.evaluation.evaluate import EvaluationRequest, evaluate_policy
from uavrl.learning.policies import load_policy

POLICIES = Path(__file__).resolve().parent.parent / "policies"


@pytest.mark.skipif(not (POLICIES / "sac.pt").is_file(), reason="policies/sac.pt is not shipped in this checkout")
def test_shipped_sac_keeps_99_percent_on_test_ii():
    actor, recipe = load_policy(POLICIES / "sac.pt")
    m = evaluate_policy(actor, "test_sudden_threat", EvaluationRequest(episodes=300, mode="deterministic",
                        jitter_radius=5.0, jitter_heading_deg=10.0, env=recipe.env, seed=123))
    assert m["success_rate"] >= 0.99, m
    assert (POLICIES / "sac.pt").stat().st_size < 10 * 2**20



@pytest.mark.parametrize("name", ["sac", "td3", "ppo"])
def test_a_policy_file_stands_alone_and_old_files_still_load(tmp_path, monkeypatch, name):
    """A policy file with its network's config (``policy``) loads with no env and no
    algorithm built, and acts as the actor rebuilt the old way, through its recipe (as a
    file without that config still loads)."""
    import torch
    from tensordict import TensorDict

    import uavrl.learning.algos
    import uavrl.learning.policies
    from uavrl.learning.nets import actor_config
    from uavrl.records.checkpoint import load_checkpoint, save_checkpoint

    state = load_checkpoint(POLICIES / f"{name}.pt")
    state.pop("policy", None)
    old = tmp_path / "old.pt"
    save_checkpoint(state, old)
    rebuilt, recipe = load_policy(old)  # the old way: recipe, env, algorithm
    obs = torch.randn(64, recipe.env.observation_size, generator=torch.Generator().manual_seed(0))

    def act(actor):
        with torch.no_grad():
            return actor(TensorDict({"observation": obs}, batch_size=[64]))["action" if name == "td3" else "loc"]

    state["policy"] = actor_config(rebuilt, recipe.network, recipe.env.observation_size,
                                   "map-wide")
    new = tmp_path / "new.pt"
    save_checkpoint(state, new)

    def forbidden(*_a, **_k):
        raise AssertionError("built an env or an algorithm to load a policy")

    monkeypatch.setattr(uavrl.learning.policies, "make_algorithm", forbidden)
    monkeypatch.setattr(uavrl.learning.policies, "make_env", forbidden)
    alone, _ = load_policy(new)
    torch.testing.assert_close(act(alone), act(rebuilt), rtol=0, atol=0)
    assert type(alone) is type(rebuilt)
    assert getattr(alone, "exploration_noise", None) == getattr(rebuilt, "exploration_noise", None)
