"""The algorithms do what their names claim, and the update step's speed options keep its
meaning: each loss reaches only its own networks, targets move at their cadence, PPO's
step count, the deterministic action, the temperature, stochastic evaluation per
algorithm; fused Adam is Adam, a compiled loss computes what the eager one does, bf16
autocast really runs the networks in bf16."""

import pytest
import torch
from tensordict import TensorDict

from uavrl.config.recipes import load_recipe
from uavrl.evaluation.evaluate import EvaluationRequest
from uavrl.learning.algos import make_algorithm
from uavrl.learning.algos.base import make_adam
from uavrl.world.stack import make_env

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


@pytest.mark.long
def test_compiled_loss_computes_what_the_eager_loss_does():
    # Inductor draws its own random numbers unless told to use eager's: with
    # fallback_random the compiled and eager SAC losses see the same samples.
    import torch._inductor.config as inductor_config

    # inductor's config is a module with __getattr__: monkeypatch.setattr would
    # delattr it on undo and break every later compile; its own patch restores it.
    with inductor_config.patch(fallback_random=True):
        caps = "algorithm.smoothness={temporal: 1.0, spatial: 0.5}"
        eager, compiled = _algo("sac-v2", caps), _algo("sac-v2", caps, "training.compile=true")
        compiled.loss.load_state_dict(eager.loss.state_dict())
        batch = _batch(64)
        q_losses = []
        for step in range(2):
            torch.manual_seed(1)
            want = eager.compute_loss(batch.clone())
            torch.manual_seed(1)
            got = compiled.compute_loss(batch.clone())
            q_losses.append(got["loss_qvalue"].item())
            for key in ("loss_actor", "loss_qvalue", "loss_alpha", "entropy"):
                torch.testing.assert_close(got[key], want[key], rtol=1e-4, atol=1e-5)
            # the compiled graph reads the target parameters, not a copy taken when it
            # compiled: move them in place, as SoftUpdate does, and the losses still agree
            with torch.no_grad():
                for algo in (eager, compiled):
                    torch.manual_seed(10 + step)
                    for v in algo.loss.target_qvalue_network_params.values(include_nested=True, leaves_only=True):
                        v.add_(0.3 * torch.randn_like(v))
        assert q_losses[0] != q_losses[1]  # the move changed the targets the loss sees
        assert type(compiled._compiled_loss).__name__ == "OptimizedModule"
        assert eager._compiled_loss is eager.loss
        # CAPS's terms, compiled on their own, equal the eager ones
        torch.manual_seed(2)
        caps_want = eager.smoothness_loss(batch)[1]
        torch.manual_seed(2)
        caps_got = compiled.smoothness_loss(batch)[1]
        assert caps_want.keys() == caps_got.keys() == {"loss_smooth_temporal", "loss_smooth_spatial"}
        for key in caps_want:
            torch.testing.assert_close(caps_got[key], caps_want[key], rtol=1e-4, atol=1e-6)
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


# ---------------------------------------------------------------------------
# What the algorithms do: each loss reaches only its own networks, targets move
# at their cadence, PPO's step count, the deterministic action, the temperature,
# and what "stochastic" evaluation means for each algorithm.

TINY = ["network.actor=[8, 8]", "network.critic=[8, 8]"]


def _tiny(name: str, *overrides: str, recipe: str = "quick"):
    """An algorithm of ``recipes/{recipe}.yaml`` with [8, 8] networks (``name``: algorithm.name)."""
    torch.manual_seed(0)
    r = load_recipe(f"recipes/{recipe}.yaml", [*TINY, f"algorithm.name={name}", "algorithm.batch_size=32", *overrides])
    return make_algorithm(r, SPEC, "cpu")


def _leaves(params) -> list[torch.Tensor]:
    return list(params.flatten_keys().values())


def _groups(algo) -> dict[str, list[torch.Tensor]]:
    """The loss module's parameter groups by name (targets included), each as its leaves."""
    loss, out = algo.loss, {}
    if algo.name == "ppo":
        return {"actor": _leaves(loss.actor_network_params), "critic": _leaves(loss.critic_network_params)}
    for name in ("actor_network_params", "qvalue_network_params", "value_network_params",
                 "target_actor_network_params", "target_qvalue_network_params", "target_value_network_params"):
        params = loss._modules.get(name)
        if params is not None:
            out[name.removesuffix("_network_params")] = _leaves(params)
    if hasattr(loss, "log_alpha"):
        out["log_alpha"] = [loss.log_alpha]
    return out


def _reached(groups: dict[str, list[torch.Tensor]]) -> set[str]:
    """The groups with a non-zero gradient somewhere."""
    return {g for g, ps in groups.items() if any(p.grad is not None and bool(p.grad.abs().sum() > 0) for p in ps)}


def _ppo_rollout(algo, n: int = 4, t: int = 25):
    env = make_env("train_open", batch_size=n, seed=0)
    with torch.no_grad():
        return env.rollout(t, algo.policy, break_when_any_done=False)


LOSS_TERMS = {
    "sac": {"loss_actor": {"actor"}, "loss_qvalue": {"qvalue"}, "loss_value": {"value"}, "loss_alpha": {"log_alpha"}},
    "sac_v2": {"loss_actor": {"actor"}, "loss_qvalue": {"qvalue"}, "loss_alpha": {"log_alpha"}},
    "td3": {"loss_actor": {"actor"}, "loss_qvalue": {"qvalue"}},
    "ppo": {"loss_objective": {"actor"}, "loss_critic": {"critic"}},
}


@pytest.mark.parametrize("name", list(LOSS_TERMS))
def test_each_loss_term_reaches_only_its_own_networks(name):
    algo = _tiny(name)
    groups = _groups(algo)
    if name == "ppo":
        rollout = _ppo_rollout(algo)
        with torch.no_grad():
            algo.advantage(rollout)
        batch = rollout.reshape(-1)[:32]
    else:
        batch = _batch(32)
    targets = {g for g in groups if g.startswith("target_")}
    assert targets == {"sac": {"target_value"}, "sac_v2": {"target_qvalue"}, "td3": {"target_actor", "target_qvalue"},
                       "ppo": set()}[name]
    assert all(not p.requires_grad for g in targets for p in groups[g])  # targets are buffers
    out = algo.compute_loss(batch.clone())
    assert set(LOSS_TERMS[name]) <= set(out.keys())
    for term, own in LOSS_TERMS[name].items():
        algo.loss.zero_grad(set_to_none=True)
        for ps in groups.values():
            for p in ps:
                p.grad = None
        out = algo.compute_loss(batch.clone())
        out[term].backward()
        assert _reached(groups) == own, f"{name}.{term}"


def test_paper_sac_trains_each_q_net_on_its_half_of_the_batch():
    # TorchRL's v1 loss splits the batch between the Q nets (docs/training.md).
    algo = _tiny("sac")
    batch = _batch(32)
    grads = []
    for shift in (0.0, 5.0):
        b = batch.clone()
        b["next", "reward"][16:] += shift  # only the second half's targets change
        algo.loss.zero_grad(set_to_none=True)
        q = algo.loss.qvalue_network_params
        for p in _leaves(q):
            p.grad = None
        algo.compute_loss(b)["loss_qvalue"].backward()
        grads.append([p.grad.clone() for p in _leaves(q)])
    for g0, g1 in zip(*grads, strict=True):
        torch.testing.assert_close(g0[0], g1[0])  # Q1 saw rows 0-15 only
        assert not torch.allclose(g0[1], g1[1])  # Q2 saw rows 16-31


def _snapshot(params) -> list[torch.Tensor]:
    return [p.detach().clone() for p in _leaves(params)]


def _changed(before: list[torch.Tensor], params) -> bool:
    return any(not torch.equal(b, a) for b, a in zip(before, _leaves(params), strict=True))


def _assert_soft_update(target_before: list[torch.Tensor], online_after, target_after, tau: float) -> None:
    for t0, o, t1 in zip(target_before, _leaves(online_after), _leaves(target_after), strict=True):
        torch.testing.assert_close(t1, (1 - tau) * t0 + tau * o.detach(), rtol=1e-6, atol=1e-7)
    assert _changed(target_before, target_after)


def test_td3_moves_its_actor_and_targets_every_second_update_only():
    algo = _tiny("td3", "algorithm.tau=0.1")
    loss, tau = algo.loss, 0.1
    assert algo.delay == 2
    for k in range(5):
        before = {n: _snapshot(loss._modules[n]) for n in
                  ("actor_network_params", "qvalue_network_params", "target_actor_network_params", "target_qvalue_network_params")}
        algo.update(_batch(32, seed=k))
        assert algo.updates == k + 1
        assert _changed(before["qvalue_network_params"], loss.qvalue_network_params)  # the critic: every update
        delayed = k % 2 == 0  # updates 0, 2, 4: as Algorithm.update counts them
        assert _changed(before["actor_network_params"], loss.actor_network_params) == delayed, k
        for online, target in (("actor", "target_actor"), ("qvalue", "target_qvalue")):
            t_before, t_params = before[f"{target}_network_params"], loss._modules[f"{target}_network_params"]
            if delayed:
                _assert_soft_update(t_before, loss._modules[f"{online}_network_params"], t_params, tau)
            else:
                assert not _changed(t_before, t_params), (k, target)


def _td3_update_through_the_forward(algo, batch):
    """TD3's update as it was before it called the loss's terms itself: TD3Loss's
    forward (actor and critic losses) on every update, the actor's used every
    policy_delay-th. The reference the update must equal bit for bit."""
    out = algo.compute_loss(batch)
    update_actor = algo.updates % algo.delay == 0
    for o in algo.optimisers.values():
        o.zero_grad(set_to_none=True)
    smooth = 0.0
    if update_actor:
        smooth = algo.smoothness_loss(batch)[0] + algo.guidance_loss(batch)[0]
        z = algo.actor[0].module(batch["observation"])
        smooth = smooth + algo.preactivation_l2 * (z * z).mean()
    total = out["loss_qvalue"] + (out["loss_actor"] + smooth if update_actor else 0.0)
    total.backward()
    algo.optimisers["critic"].step()
    if update_actor:
        algo.optimisers["actor"].step()
        algo.target_updater.step()
    algo.updates += 1


def test_td3_update_is_the_loss_forward_s_update_bit_for_bit():
    """The update computes the actor loss on the delayed updates only (TD3Loss.actor_loss
    and value_loss called apart); every parameter, target and optimiser state after 7
    updates of best-td3.yaml's algorithm (CAPS, guidance, pre-activation penalty) is
    what the loss's forward on every update gives, exactly."""
    from uavrl.learning.algos.base import EXPERT_ACTION_KEY

    new, old = _algo("best-td3"), _algo("best-td3")
    obs = new.recipe.env.observation_size

    def batch(k):
        g = torch.Generator().manual_seed(100 + k)
        b = _batch(64, seed=k)
        b["observation"], b["next", "observation"] = torch.rand(2, 64, obs, generator=g).unbind(0)
        b[EXPERT_ACTION_KEY] = torch.rand(64, 1, generator=g) * 2 - 1
        return b

    assert new.delay == 2 and new.preactivation_l2 > 0 and new.recipe.algorithm.guidance.weight > 0
    calls = []
    actor_loss = new.loss.actor_loss
    new.loss.actor_loss = lambda td: calls.append(1) or actor_loss(td)  # read by compute_loss_term
    logged = []
    for algo, step in ((new, lambda a, b: logged.append(set(a.update(b)))), (old, _td3_update_through_the_forward)):
        torch.manual_seed(7)
        for k in range(7):
            step(algo, batch(k))
    assert {"loss_qvalue", "loss_actor", "loss_guidance"} <= logged[0] and "loss_actor" not in logged[1]
    assert len(calls) == 4  # updates 0, 2, 4, 6: the actor loss is not computed on the others
    for (name, a), (_, b) in zip(new.loss.state_dict().items(), old.loss.state_dict().items(), strict=True):
        assert torch.equal(a, b), name
    for key in ("actor", "critic"):
        for sa, sb in zip(new.optimisers[key].state.values(), old.optimisers[key].state.values(), strict=True):
            assert all(torch.equal(sa[n], sb[n]) for n in ("exp_avg", "exp_avg_sq")), key


def test_td3_preactivation_penalty_brings_a_saturated_actor_back():
    """With algorithm.td3.preactivation_l2, an actor driven into tanh's flat end (|z| ~ 8,
    action ~ 1, where the Q gradient vanishes) is pulled back; without it, it stays."""
    def saturated(*overrides):
        algo = _tiny("td3", "algorithm.lr=1e-2", *overrides)
        with torch.no_grad():
            algo.actor[0].module[-1].bias.fill_(8.0)
        return algo

    def mean_z(algo):
        with torch.no_grad():
            return algo.actor[0].module(_batch(256, seed=99)["observation"]).mean().item()

    on, off = saturated("algorithm.td3.preactivation_l2=1.0"), saturated()
    assert mean_z(on) > 7 and mean_z(off) > 7
    terms = set()
    for k in range(80):
        terms |= set(on.update(_batch(32, seed=k)))
        off.update(_batch(32, seed=k))
    assert "loss_preactivation" in terms
    assert mean_z(on) < 3 < 7 < mean_z(off)


@pytest.mark.parametrize("name", ["sac", "sac_v2"])
def test_sac_targets_move_by_tau_every_update(name):
    algo = _tiny(name, "algorithm.tau=0.1")
    loss = algo.loss
    if name == "sac":  # the paper's form: a V net and its target; no target Qs
        assert loss.value_network_params is not None and loss._modules.get("target_qvalue_network_params") is None
        online, target = "value_network_params", "target_value_network_params"
    else:  # no V net at all; target Qs
        assert loss.value_network_params is None and loss._modules.get("target_value_network_params") is None
        online, target = "qvalue_network_params", "target_qvalue_network_params"
    for k in range(3):
        before = _snapshot(loss._modules[target])
        algo.update(_batch(32, seed=k))
        _assert_soft_update(before, loss._modules[online], loss._modules[target], 0.1)


def test_ppo_iteration_makes_epochs_times_whole_minibatches_steps():
    algo = _tiny("ppo", "algorithm.ppo.epochs=3")
    rollout = _ppo_rollout(algo, 4, 25)  # 100 frames, minibatch 32: 3 whole minibatches, 4 left out
    opt = algo.optimisers["all"]
    steps = []
    real_step = opt.step
    opt.step = lambda *a, **kw: (steps.append(1), real_step(*a, **kw))[1]
    before = _snapshot(algo.loss.actor_network_params)
    metrics = algo.update_rollout(rollout, torch.Generator().manual_seed(0))
    assert len(steps) == 3 * 3 and algo.updates == 9
    assert _changed(before, algo.loss.actor_network_params)
    assert {"loss_objective", "loss_critic"} <= set(metrics)


def _random_weights(actor) -> None:
    """Non-zero, not-too-small weights everywhere (biases included), so that tanh saturates in places."""
    g = torch.Generator().manual_seed(7)
    with torch.no_grad():
        for p in actor.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.7)


@pytest.mark.parametrize("name", ["sac", "sac_v2", "ppo", "td3"])
def test_deterministic_action_fn_equals_the_policy_deterministic_action(name):
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from uavrl.evaluation.actors import deterministic_action_fn

    actor = _tiny(name).actor
    _random_weights(actor)
    obs = torch.randn(512, 33, generator=torch.Generator().manual_seed(1)) * 3
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        want = actor(TensorDict({"observation": obs}, [512]))["action"]
        got = deterministic_action_fn(actor)(obs)
    assert want.abs().max() > 0.9 and want.std() > 0.1  # not a trivial case
    torch.testing.assert_close(got, want, rtol=0, atol=2e-6)


@pytest.mark.parametrize("name", ["sac", "sac_v2"])
def test_a_fixed_alpha_stays_fixed_and_has_no_optimiser(name):
    import math

    algo = _tiny(name, "algorithm.sac.alpha=0.3")
    assert "alpha" not in algo.optimisers and set(algo.optimisers) == {"actor", "critic"}
    assert not algo.loss.log_alpha.requires_grad
    assert algo.loss.log_alpha not in set(algo.loss.parameters())
    for k in range(3):
        m = algo.update(_batch(32, seed=k))
        assert m["alpha"].item() == pytest.approx(0.3, rel=1e-6)
    assert algo.loss.log_alpha.item() == pytest.approx(math.log(0.3), rel=1e-6)


@pytest.mark.parametrize("name", ["sac", "sac_v2"])
def test_auto_alpha_is_learned_from_one(name):
    algo = _tiny(name, "algorithm.sac.alpha=auto", "algorithm.lr=0.01")
    assert "alpha" in algo.optimisers and algo.loss.log_alpha.requires_grad
    assert algo.loss.log_alpha.item() == 0.0
    for k in range(3):
        algo.update(_batch(32, seed=k))
    assert abs(algo.loss.log_alpha.item()) > 1e-3


def _obs_batch(n: int, seed: int = 1) -> TensorDict:
    return TensorDict({"observation": torch.randn(n, 33, generator=torch.Generator().manual_seed(seed))}, [n])


def test_td3_stochastic_evaluation_adds_its_exploration_noise_clipped_to_the_bounds():
    from uavrl.evaluation.evaluate import evaluation_policy

    actor = _tiny("td3", "algorithm.td3.exploration_noise=0.1").actor
    assert actor.exploration_noise == 0.1
    td = _obs_batch(20_000)
    with torch.no_grad():
        det = evaluation_policy(actor, "deterministic")(td.clone())["action"]
        noisy = evaluation_policy(actor, "stochastic", generator=torch.Generator().manual_seed(0))(td.clone())["action"]
        again = evaluation_policy(actor, "stochastic", generator=torch.Generator().manual_seed(0))(td.clone())["action"]
    torch.testing.assert_close(again, noisy, rtol=0, atol=0)  # seeded: reproducible
    inside = det.abs() < 0.5  # far from the bounds: no clipping at 5 sigma
    assert inside.float().mean() > 0.5
    diff = (noisy - det)[inside]
    assert diff.std().item() == pytest.approx(0.1, rel=0.05)
    assert abs(diff.mean().item()) < 0.005
    # A large sigma: clipped to [-1, 1], with some actions on the bounds.
    with torch.no_grad():
        wide = evaluation_policy(actor, "stochastic", exploration_noise=2.0,
                                 generator=torch.Generator().manual_seed(0))(td.clone())["action"]
    assert wide.min() == -1.0 and wide.max() == 1.0
    assert (wide.abs() == 1.0).float().mean() > 0.3


@pytest.mark.parametrize("name", ["sac", "ppo"])
def test_tanh_gaussian_stochastic_evaluation_samples_the_policy(name):
    from uavrl.evaluation.evaluate import evaluation_policy

    actor = _tiny(name).actor
    td = _obs_batch(20_000)
    with torch.no_grad():
        params = actor.module[0](td.clone())
        loc, scale = params["loc"], params["scale"]
        det = evaluation_policy(actor, "deterministic")(td.clone())["action"]
        sample = evaluation_policy(actor, "stochastic", generator=torch.Generator().manual_seed(0))(td.clone())["action"]
    torch.testing.assert_close(det, torch.tanh(loc), rtol=0, atol=2e-6)
    assert not torch.allclose(sample, det)
    ok = sample.abs() < 0.999  # atanh is exact enough away from the bounds
    eps = ((torch.atanh(sample) - loc) / scale)[ok]
    assert ok.float().mean() > 0.95
    assert eps.mean().item() == pytest.approx(0.0, abs=0.02) and eps.std().item() == pytest.approx(1.0, rel=0.03)


def test_stochastic_episodes_of_td3_differ_from_deterministic_also_from_a_saved_model(tmp_path):
    from uavrl.config.recipes import EnvSection, recipe_to_dict
    from uavrl.evaluation.evaluate import run_episodes
    from uavrl.learning.policies import load_policy
    from uavrl.records.checkpoint import save_checkpoint
    from uavrl.world.env import WorldParams

    algo = _tiny("td3", "algorithm.td3.exploration_noise=0.3")
    # As training saves it (uavrl/learning/train.py): the actor's state, the recipe, the algorithm's name.
    path = tmp_path / "model.pt"
    save_checkpoint({"recipe": recipe_to_dict(algo.recipe), "actor": algo.actor.state_dict(), "algorithm": "td3"}, path)
    actor, recipe = load_policy(path)
    assert recipe.algorithm.td3.exploration_noise == 0.3 and actor.exploration_noise == 0.3
    es = EnvSection(world=WorldParams(max_steps=20))
    runs = {mode: run_episodes(actor, "test_unfamiliar", EvaluationRequest(episodes=16, mode=mode, env=es,
                               seed=3)) for mode in ("deterministic", "stochastic")}
    det, sto = runs["deterministic"], runs["stochastic"]
    assert torch.allclose(det.turn, det.turn[0].expand(16))  # one route, 16 times
    assert not torch.allclose(sto.turn, det.turn) and sto.turn.std() > 0
    again = run_episodes(actor, "test_unfamiliar", EvaluationRequest(episodes=16, mode="stochastic", env=es, seed=3))
    torch.testing.assert_close(again.turn, sto.turn, rtol=0, atol=0)  # the evaluation's seed fixes the noise


@pytest.mark.parametrize("name", ["td3", "sac"])
def test_stochastic_evaluation_runs_on_cuda(name, cuda_device):
    from uavrl.config.recipes import EnvSection
    from uavrl.evaluation.evaluate import run_episodes
    from uavrl.world.env import WorldParams

    spec = make_env("train_open", device=cuda_device).action_spec_unbatched
    algo = make_algorithm(load_recipe("recipes/quick.yaml", [*TINY, f"algorithm.name={name}"]), spec, cuda_device)
    es = EnvSection(world=WorldParams(max_steps=20))
    det, sto, again = (run_episodes(algo.actor, "test_unfamiliar", EvaluationRequest(episodes=16, mode=mode, env=es,
                       device=cuda_device, seed=3))
                       for mode in ("deterministic", "stochastic", "stochastic"))
    assert not torch.allclose(sto.turn, det.turn)
    torch.testing.assert_close(again.turn, sto.turn, rtol=0, atol=0)
