"""The update step's speed options keep its meaning: fused Adam is Adam, a compiled loss
computes what the eager one does, bf16 autocast really runs the networks in bf16."""

import pytest
import torch
from tensordict import TensorDict

from uavrl.algos import make_algorithm
from uavrl.algos.base import make_adam
from uavrl.recipes import load_recipe
from uavrl.stack import make_env

SPEC = make_env("train_open").action_spec_unbatched
NETS = ["network.actor=[32, 32]", "network.critic=[32, 32]"]


def _batch(n: int, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.rand(n, 33, generator=g),
            "action": torch.rand(n, 1, generator=g) * 2 - 1,
            "next": {
                "observation": torch.rand(n, 33, generator=g),
                "reward": torch.randn(n, 1, generator=g),
                "done": torch.zeros(n, 1, dtype=torch.bool),
                "terminated": torch.zeros(n, 1, dtype=torch.bool),
            },
        },
        batch_size=[n],
    )


def _algo(recipe: str, *overrides: str):
    torch.manual_seed(0)
    return make_algorithm(load_recipe(f"recipes/{recipe}.yaml", [*NETS, *overrides]), SPEC, "cpu")


def test_fused_adam_is_the_same_update_rule_as_default_adam():
    torch.manual_seed(0)
    params = [torch.randn(64, 33, requires_grad=True), torch.randn(64, requires_grad=True)]
    twins = [p.detach().clone().requires_grad_(True) for p in params]
    initial = [p.detach().clone() for p in params]
    fused = make_adam(params, 1e-2, torch.device("cpu"))
    plain = torch.optim.Adam(twins, lr=1e-2)
    assert fused.defaults["fused"] is True and not plain.defaults["fused"]
    for step in range(20):
        g = torch.Generator().manual_seed(step)
        grads = [torch.randn(p.shape, generator=g) for p in params]
        for group, opt in ((params, fused), (twins, plain)):
            for p, gr in zip(group, grads, strict=True):
                p.grad = gr.clone()
            opt.step()
    for p, q, p0 in zip(params, twins, initial, strict=True):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)
        assert (p - p0).abs().max() > 0.05  # 20 steps of lr 1e-2 moved them


@pytest.mark.parametrize("name", ["sac-v2", "td3"])
def test_every_optimiser_of_an_algorithm_is_fused_on_cpu(name):
    algo = _algo(name)
    assert all(o.defaults["fused"] for o in algo.optimisers.values())


def test_compiled_loss_computes_what_the_eager_loss_does(monkeypatch):
    # Inductor draws its own random numbers unless told to use eager's: with
    # fallback_random the compiled and eager SAC losses see the same samples.
    import torch._inductor.config as inductor_config

    monkeypatch.setattr(inductor_config, "fallback_random", True)
    eager, compiled = _algo("sac-v2"), _algo("sac-v2", "training.compile=true")
    compiled.loss.load_state_dict(eager.loss.state_dict())
    batch = _batch(64)
    torch.manual_seed(1)
    want = eager.compute_loss(batch.clone())
    torch.manual_seed(1)
    got = compiled.compute_loss(batch.clone())
    assert type(compiled._compiled_loss).__name__ == "OptimizedModule"
    assert eager._compiled_loss is eager.loss
    for key in ("loss_actor", "loss_qvalue", "loss_alpha", "entropy"):
        torch.testing.assert_close(got[key], want[key], rtol=1e-4, atol=1e-5)
    # and the gradients through the compiled backward match too
    for algo, out in ((eager, want), (compiled, got)):
        algo.loss.zero_grad(set_to_none=True)
        (out["loss_actor"] + out["loss_qvalue"]).backward()
    for (k, a), (_, b) in zip(eager.loss.named_parameters(), compiled.loss.named_parameters(), strict=True):
        if a.grad is not None:
            torch.testing.assert_close(b.grad, a.grad, rtol=1e-3, atol=1e-5, msg=k)


def test_bf16_precision_runs_the_networks_in_bf16_and_stays_close_to_float32():
    f32, bf16 = _algo("sac-v2"), _algo("sac-v2", "training.precision=bf16")
    bf16.loss.load_state_dict(f32.loss.state_dict())
    seen: list[torch.dtype] = []
    linear = next(m for m in bf16.loss.actor_network.modules() if isinstance(m, torch.nn.Linear))
    linear.register_forward_hook(lambda mod, inp, out: seen.append(out.dtype))
    batch = _batch(256)
    torch.manual_seed(1)
    want = f32.compute_loss(batch.clone())
    torch.manual_seed(1)
    got = bf16.compute_loss(batch.clone())
    assert seen and set(seen) == {torch.bfloat16}
    for key in ("loss_qvalue", "loss_actor"):
        assert torch.isfinite(got[key])
        torch.testing.assert_close(got[key].float(), want[key], rtol=0.05, atol=0.05)
