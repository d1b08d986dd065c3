"""Evaluation: metrics on hand-made episodes, the batched runner, the batch-1 kernel, yardsticks."""

import math
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from torchrl.envs.utils import step_mdp

from uavrl import Obstacle, Scenario, Start, Target, make_env
from uavrl.evaluation.evaluate import (
    EvaluationRequest,
    episode_metrics,
    evaluate_policy,
    planning_time,
    run_episodes,
    with_start_jitter,
)
from uavrl.learning.policies import load_policy
from uavrl.pilots.planners import APFPlanner, shortest_path, shortest_path_length
from uavrl.world.kernel import WorldKernel
from uavrl.world.physics import OUTCOME


class Straight(torch.nn.Module):
    """A policy that never turns."""

    def forward(self, td):
        td["action"] = torch.zeros(td.batch_size[0], 1)
        return td


def test_metrics_on_hand_made_episodes():
    outcome = torch.tensor([OUTCOME["success"], OUTCOME["success"], OUTCOME["crash"], OUTCOME["range_exceeded"]])
    m = episode_metrics(outcome, torch.tensor([250.0, 270.0, -80.0, -300.0]), torch.tensor([10.0, 20.0, 5.0, 800.0]),
                        torch.tensor([400, 420, 37, 800]))
    assert m["success_rate"] == 0.5 and m["crash_rate"] == 0.25 and m["range_exceeded_rate"] == 0.25
    assert m["return"] == 260.0 and m["smoothness"] == 15.0 and m["smoothness_deg"] == 225.0 and m["length"] == 410.0
    none = episode_metrics(torch.tensor([OUTCOME["crash"]]), torch.zeros(1), torch.zeros(1), torch.ones(1))
    assert none["success_rate"] == 0 and math.isnan(none["return"])


def test_straight_route_known_length_and_zero_turning():
    sc = Scenario(start=Start(position=(10.0, 150.0), heading_deg=0.0), target=Target(position=(110.0, 150.0)))
    m = evaluate_policy(Straight(), sc, EvaluationRequest(episodes=7))
    # x = 10 + k; inside the target (|x - 110| < 5) first at k = 96.
    assert m["success_rate"] == 1.0 and m["length"] == 96.0 and m["smoothness"] == 0.0
    # Potential fall (the cone, and the wall repulsion left behind at x = 10), baseline, arrival.
    expected = (100.0 - 4.0) + 0.2 * math.exp(1.2) - 0.5 * 96 + 100.0
    assert m["return"] == pytest.approx(expected, abs=1e-2)


def test_crash_and_timeout_episodes():
    sc = Scenario(start=Start(position=(10.0, 150.0), heading_deg=180.0), target=Target(position=(200.0, 150.0)))
    m = evaluate_policy(Straight(), sc, EvaluationRequest(episodes=3))
    assert m["crash_rate"] == 1.0 and m["success_rate"] == 0.0

    class Circle(torch.nn.Module):
        def forward(self, td):
            td["action"] = torch.ones(td.batch_size[0], 1)
            return td

    sc = Scenario(start=Start(position=(150.0, 150.0), heading_deg=0.0), target=Target(position=(280.0, 280.0)))
    ep = run_episodes(Circle(), sc, EvaluationRequest(episodes=2))
    assert (ep.outcome == OUTCOME["range_exceeded"]).all() and (ep.steps == 800).all()


def test_rows_finish_at_different_times_and_are_counted_once():
    # Jittered starts: episodes end at different steps; compaction must not mix them up.
    sc = Scenario(start=Start(position=(50.0, 150.0), heading_deg=0.0, jitter_radius=20.0),
                  target=Target(position=(250.0, 150.0), radius=30.0))
    ep = run_episodes(Straight(), sc, EvaluationRequest(episodes=64, seed=3), record_routes=3, compact_below=0.9)
    env = make_env(sc, batch_size=64, seed=3)
    start = env.reset()["position"]
    # Flying straight along +x: the step count is the distance to the target disc.
    for i in range(64):
        x, y = start[i].tolist()
        inside = math.sqrt(max(0.0, 30.0**2 - (y - 150.0) ** 2))
        assert ep.outcome[i] == OUTCOME["success"]
        assert ep.steps[i].item() == math.floor(250.0 - inside - x) + 1
    assert len(ep.routes) == 3 and len(ep.routes[0]) == ep.steps[0].item() + 1


def steer(td, aims, k, gen):
    """A batched waypoint follower with noise: row i flies at ``aims[i, k[i]]`` and moves
    on to the next once within 12. Returns the action ``[N, 1]`` and the new ``k``."""
    pos, heading = td["position"], td["heading"][:, 0]
    rows = torch.arange(pos.shape[0])
    close = torch.linalg.vector_norm(pos - aims[rows, k], dim=-1) < 12.0
    k = (k + close.long()).clamp(max=aims.shape[1] - 1)
    d = aims[rows, k] - pos
    err = torch.remainder(torch.atan2(d[:, 1], d[:, 0]) - heading + math.pi, 2 * math.pi) - math.pi
    noise = 0.3 * (torch.rand(pos.shape[0], generator=gen) * 2 - 1)
    return ((err / math.radians(15.0)).clamp(-1.0, 1.0) + noise).unsqueeze(-1), k


def test_kernel_matches_make_env_through_the_sudden_threat():
    # Round (80, 80), through the gap at (145, 145), then at the emergent circle (175, 175)
    # r 20 (from step 210), each row aiming a little off its centre: the rows meet it at
    # different steps, after it appears, and crash into it or graze it.
    n = 16
    env = make_env("test_sudden_threat", batch_size=n, seed=0)
    calm = make_env("test_unfamiliar", batch_size=n, seed=0)  # the same map without it
    kernel = WorldKernel(env.base_env)
    td, td_calm = env.reset(), calm.reset()
    state = kernel.state_from(td)
    gen = torch.Generator().manual_seed(0)
    offset = torch.linspace(-12.0, 12.0, n).unsqueeze(-1) * torch.tensor([1.0, -1.0])
    aims = torch.stack((torch.tensor([40.0, 120.0]).expand(n, 2), torch.tensor([145.0, 145.0]).expand(n, 2),
                        torch.tensor([175.0, 175.0]) + offset), 1)
    aim = torch.zeros(n, dtype=torch.long)
    live = torch.ones(n, dtype=torch.bool)
    changed, compared_after, ends = set(), 0, []
    for t in range(300):
        # Compare only rows still in their episode; finished rows fly on but mean nothing.
        obs = td["observation"]
        torch.testing.assert_close(kernel.observation(state)[live], obs[live], rtol=0, atol=0)
        differs = (obs != td_calm["observation"]).any(-1) & live
        if t < 210:
            assert not differs.any()  # before it appears the emergent circle changes nothing
        else:
            compared_after += int(live.sum())
            assert td["obstacle_active"][live, 4].all()
            changed.update(differs.nonzero().squeeze(-1).tolist())
        a, aim = steer(td, aims, aim, gen)
        td["action"], td_calm["action"] = a, a.clone()
        td, td_calm = env.step(td), calm.step(td_calm)
        state, reward, outcome = kernel.step(state, a)
        nxt = td["next"]
        torch.testing.assert_close(reward[live], nxt["reward"][live], rtol=0, atol=1e-5)
        assert torch.equal(outcome[live], nxt["outcome"][live])
        ends += [(t + 1, int(o)) for o in nxt["outcome"][live & nxt["done"][:, 0], 0]]
        live = live & ~nxt["done"][:, 0]
        td, td_calm = step_mdp(td), step_mdp(td_calm)
        if not live.any():
            break
    assert compared_after > 20 * n  # rows flew on with it present for many steps
    assert len(changed) == n  # and it showed in every row's observation
    crashes = [t for t, o in ends if o == OUTCOME["crash"]]
    assert crashes and min(crashes) > 210 and len(set(crashes)) > 1


def test_kernel_probes_follow_the_step_length():
    env = make_env("test_sudden_threat", batch_size=4, seed=0, world={"step_length": 2.0})
    kernel = WorldKernel(env.base_env)
    assert torch.equal(kernel.offsets, env.transform[0].offsets)
    dist = torch.linalg.vector_norm(kernel.offsets, dim=-1)
    assert dist[:6].tolist() == pytest.approx([0.0, 2.0, 4.0, 6.0, 8.0, 10.0])
    td = env.reset()
    state = kernel.state_from(td)
    for _ in range(20):
        torch.testing.assert_close(kernel.observation(state), td["observation"], rtol=0, atol=0)
        td["action"] = torch.full((4, 1), 0.3)
        td = env.step(td)
        state, reward, _ = kernel.step(state, td["action"])
        torch.testing.assert_close(reward, td["next", "reward"], rtol=0, atol=1e-5)
        td = step_mdp(td)


def test_planning_time_runs_at_batch_1():
    from uavrl.config.recipes import load_recipe
    from uavrl.learning.algos import make_algorithm

    r = load_recipe("recipes/quick.yaml")
    algo = make_algorithm(r, make_env("train_open").action_spec_unbatched, "cpu")
    t = planning_time(algo.actor, "test_unfamiliar", EvaluationRequest(episodes=2))
    assert t["planning_trajectories"] == 2 and t["planning_compiled"] == 0.0
    assert math.isfinite(t["planning_seconds_per_step"]) and 0 <= t["planning_successes"] <= 2


@pytest.mark.parametrize("attraction", ["paper", "geodesic"])
def test_planning_compiled_flies_the_eager_route(monkeypatch, attraction):
    """planning_time(compile=True) really compiles, and the fused step flies the eager route.

    A tiny actor with its random initial weights (its turn depends on the observation,
    unlike a zeroed output layer); the routes are read off the kernel's steps (eager)
    and off the compiled function's outputs. With the geodesic attraction the field is
    an input of the compiled step, taken anew when the emergent circle appears (step 100).
    """
    from uavrl.config.recipes import EnvSection, NetworkSection
    from uavrl.learning.nets import make_stochastic_actor
    from uavrl.world.env import WorldParams

    torch.manual_seed(0)
    spec = make_env("train_open").action_spec_unbatched
    actor = make_stochastic_actor(NetworkSection(actor=[16, 16], critic=[16]), spec, torch.device("cpu"))
    sc = Scenario(start=Start(position=(30.0, 150.0), heading_deg=0.0), target=Target(position=(200.0, 200.0)),
                  obstacles=(Obstacle((260.0, 40.0), 20.0, appear_at=100),))
    section = EnvSection(world=WorldParams(max_steps=300), attraction=attraction)
    eager, fused = [], []
    with monkeypatch.context() as m:
        step = WorldKernel.step

        def recorded(self, s, a, field=None):
            nxt, reward, outcome = step(self, s, a, field)
            eager.append(nxt.position.clone())
            return nxt, reward, outcome

        m.setattr(WorldKernel, "step", recorded)
        e = planning_time(actor, sc, EvaluationRequest(episodes=1, env=section))
    with monkeypatch.context() as m:
        compile_ = torch.compile

        def recording_compile(fn, **kwargs):
            compiled = compile_(fn, **kwargs)

            def run(*args):
                out = compiled(*args)
                fused.append(out[0].clone())
                return out

            return run

        m.setattr(torch, "compile", recording_compile)
        f = planning_time(actor, sc, EvaluationRequest(episodes=1, env=section), compile=True)
    assert e["planning_compiled"] == 0.0 and f["planning_compiled"] == 1.0
    assert e["planning_successes"] == f["planning_successes"]
    route_e, route_f = torch.cat(eager), torch.cat(fused[1:])  # fused[0]: the warm-up call
    assert route_e.shape == route_f.shape == (300, 2)  # the whole route, to range exceeded
    turned = torch.atan2(*(route_e[1:] - route_e[:-1]).T.flip(0))
    assert turned.max() - turned.min() > 1.0  # it curves: the actor acts
    torch.testing.assert_close(route_f, route_e, rtol=0, atol=1e-2)


def test_shortest_path_closed_form_one_obstacle():
    d, r = 80.0, 30.0
    s = (150 - d / math.sqrt(2), 150 - d / math.sqrt(2))
    g = (150 + d / math.sqrt(2), 150 + d / math.sqrt(2))
    length, path = shortest_path(s, g, [(150.0, 150.0, r)])
    alpha = math.acos(r / d)
    assert length == pytest.approx(2 * math.sqrt(d * d - r * r) + r * (math.pi - 2 * alpha), rel=1e-9)
    assert path[0] == s and path[-1] == g
    # Clear line of sight: the straight distance.
    assert shortest_path((0, 0), (30, 40), [(100.0, 100.0, 5.0)])[0] == pytest.approx(50.0)
    sc = Scenario(start=Start(position=s, heading_deg=45.0), target=Target(position=g), obstacles=(Obstacle((150.0, 150.0), r),))
    assert shortest_path_length(sc) == pytest.approx(length - 5.0)


def test_the_kernel_observes_the_geodesic_field_as_the_env_does():
    """M_t's batch-1 kernel with env.attraction: geodesic: the same observation and reward
    as make_env's, through the appearance of test II's threat; planning_time compiles
    it with the field as an input (solved from the memo outside the compiled step)."""
    from dataclasses import replace as with_

    from uavrl.config.recipes import EnvSection, load_recipe
    from uavrl.learning.algos import make_algorithm
    from uavrl.world.geodesic import GeodesicFields

    env = make_env("test_sudden_threat", batch_size=[3], seed=0, attraction="geodesic")
    kernel = WorldKernel(env.base_env, geodesic=GeodesicFields(env.base_env.size))
    td = env.reset()
    state = kernel.state_from(td)
    gen = torch.Generator().manual_seed(0)
    for t in range(230):
        assert torch.allclose(kernel.observation(state), td["observation"], atol=1e-5), t
        td["action"] = torch.rand(3, 1, generator=gen) * 0.2 - 0.1
        out = env.step(td)
        state, reward, _ = kernel.step(state, td["action"])
        assert torch.allclose(reward, out["next", "reward"], atol=1e-4), t
        td = step_mdp(out)
    r = load_recipe("recipes/quick.yaml", ["env.attraction=geodesic"])
    algo = make_algorithm(r, make_env("train_open").action_spec_unbatched, "cpu")
    t = planning_time(algo.actor, "test_unfamiliar",
                      EvaluationRequest(episodes=1, env=with_(EnvSection(), attraction="geodesic")), compile=True)
    assert t["planning_trajectories"] == 1 and t["planning_compiled"] == 1.0


def test_apf_planner_one_obstacle_and_local_minimum():
    # Open map: the planner descends the cone straight to the goal.
    sc = Scenario(start=Start(position=(20.0, 150.0), heading_deg=0.0), target=Target(position=(200.0, 150.0)))
    m = evaluate_policy(APFPlanner((300.0, 300.0)), sc, EvaluationRequest(episodes=2))
    assert m["success_rate"] == 1.0 and m["length"] == 176.0 and m["smoothness"] == 0.0
    # One obstacle dead ahead on the start-goal line: by symmetry every candidate pair
    # left/right ties, the planner keeps straight and flies into it (the classic APF failure).
    def one_obstacle(y0):
        return Scenario(start=Start(position=(20.0, y0), heading_deg=0.0), target=Target(position=(280.0, 150.0)),
                        obstacles=(Obstacle((150.0, 150.0), 30.0),))

    head_on = run_episodes(APFPlanner((300.0, 300.0)), one_obstacle(150.0), EvaluationRequest(episodes=1))
    assert head_on.outcome[0] == OUTCOME["crash"]
    # Offset by 10: the repulsion breaks the symmetry and it goes round, no shorter than
    # the closed-form bound and within 10% of it, never inside the circle.
    sc = one_obstacle(140.0)
    ep = run_episodes(APFPlanner((300.0, 300.0)), sc, EvaluationRequest(episodes=1), record_routes=1)
    bound = shortest_path_length(sc)
    assert ep.outcome[0] == OUTCOME["success"]
    assert bound <= ep.steps[0].item() <= 1.1 * bound
    route = torch.as_tensor(ep.routes[0])
    assert (torch.linalg.vector_norm(route - torch.tensor([150.0, 150.0]), dim=-1) >= 30.0).all()


def test_apf_planner_on_the_geodesic_field_flies_nearer_the_shortest_route():
    """Descending the field whose attraction runs round the circles (env.attraction:
    geodesic), the planner turns for the tangent early instead of when the repulsion is
    felt: a shorter route than on the paper's field, within 4% of the bound."""
    from uavrl.world.geodesic import GeodesicFields

    sc = Scenario(start=Start(position=(20.0, 140.0), heading_deg=0.0), target=Target(position=(280.0, 150.0)),
                  obstacles=(Obstacle((150.0, 150.0), 30.0),))
    bound = shortest_path_length(sc)
    paper = run_episodes(APFPlanner((300.0, 300.0)), sc, EvaluationRequest(episodes=1), record_routes=1)
    geo = run_episodes(APFPlanner((300.0, 300.0), geodesic=GeodesicFields((300.0, 300.0))), sc,
                       EvaluationRequest(episodes=1), record_routes=1)
    assert paper.outcome[0] == geo.outcome[0] == OUTCOME["success"]
    assert bound <= geo.steps[0].item() <= 1.04 * bound
    assert geo.steps[0].item() < paper.steps[0].item()
    route = torch.as_tensor(geo.routes[0])
    assert (torch.linalg.vector_norm(route - torch.tensor([150.0, 150.0]), dim=-1) >= 30.0).all()
    # Head on, where the paper's field sends the planner straight into the circle (the
    # test above): on the geodesic field turning either way beats flying on, so it goes round.
    head_on = replace(sc, start=Start(position=(20.0, 150.0), heading_deg=0.0))
    ep = run_episodes(APFPlanner((300.0, 300.0), geodesic=GeodesicFields((300.0, 300.0))), head_on,
                      EvaluationRequest(episodes=1))
    assert ep.outcome[0] == OUTCOME["success"]
    assert ep.steps[0].item() <= 1.04 * shortest_path_length(head_on)


def test_probe_spacing_in_env_kernel_and_planner():
    """``make_env(probe_spacing=)``: the probes spread along their rays in the env and the
    planning kernel alike; None keeps the step length."""
    from uavrl.world.transforms import PotentialProbes

    env = make_env("test_sudden_threat", batch_size=[5], seed=0, probe_spacing=3.0)
    probes = next(t for t in env.transform if isinstance(t, PotentialProbes))
    assert probes.offsets[1:6, 1].tolist() == pytest.approx([-3.0, -6.0, -9.0, -12.0, -15.0])  # the rightward ray
    kernel = WorldKernel(env.base_env, probe_spacing=3.0)
    td = env.reset()
    state = kernel.state_from(td)
    gen = torch.Generator().manual_seed(0)
    for _ in range(20):
        torch.testing.assert_close(kernel.observation(state), td["observation"], rtol=0, atol=0)
        td["action"] = a = torch.rand(5, 1, generator=gen) * 2 - 1
        td = step_mdp(env.step(td))
        state, _, _ = kernel.step(state, a)
    plain = make_env("test_sudden_threat", batch_size=[5], seed=0)
    assert not torch.equal(plain.reset()["observation"], env.reset()["observation"])


def test_previous_action_in_the_observation_end_to_end():
    """``env.observe_previous_action``: a 34th number in env, kernel, networks, evaluation and planning."""
    from uavrl.config.recipes import load_recipe
    from uavrl.learning.algos import make_algorithm

    env = make_env("test_sudden_threat", batch_size=[5], seed=0, observe_previous_action=True)
    kernel = WorldKernel(env.base_env, observe_previous_action=True)
    td = env.reset()
    state = kernel.state_from(td)
    gen = torch.Generator().manual_seed(0)
    for _ in range(30):
        assert td["observation"].shape == (5, 34)
        torch.testing.assert_close(kernel.observation(state), td["observation"], rtol=0, atol=0)
        a = torch.rand(5, 1, generator=gen) * 2.4 - 1.2  # some beyond the bounds: observed clamped
        td["action"] = a
        td = env.step(td)
        state, _, _ = kernel.step(state, a)
        torch.testing.assert_close(td["next", "observation"][:, 33:], a.clamp(-1, 1))
        td = step_mdp(td)
    r = load_recipe("recipes/quick.yaml", ["env.observe_previous_action=true", "network.actor=[16]", "network.critic=[16]"])
    algo = make_algorithm(r, make_env("train_open").action_spec_unbatched, "cpu")
    assert algo.actor.module[0].module[0][0].in_features == 34
    m = evaluate_policy(algo.actor, "test_unfamiliar", EvaluationRequest(episodes=4, env=r.env))
    assert m["episodes"] == 4
    assert planning_time(algo.actor, "test_unfamiliar", EvaluationRequest(episodes=1, env=r.env))["planning_trajectories"] == 1


def test_a_fixed_start_flown_deterministically_is_one_episode_counted_n_times():
    """Rows that all start in the same state, flown without noise, are copies of one
    episode: ``run_episodes`` flies one and counts it N times, with the same results as
    flying all N (here a trained policy through test II's sudden threat)."""
    actor, recipe = load_policy(Path(__file__).resolve().parent.parent / "policies" / "sac.pt")
    request = EvaluationRequest(episodes=4, env=recipe.env, seed=5)
    once = run_episodes(actor, "test_sudden_threat", request, record_routes=2)
    every = run_episodes(actor, "test_sudden_threat", request, record_routes=2, fly_copies_once=False)
    assert once.flown == 1 and every.flown == 4
    assert torch.equal(once.outcome, every.outcome) and torch.equal(once.steps, every.steps)
    # A batch of 1 and one of 4 round the network's sums differently, at float32's last digits.
    torch.testing.assert_close(once.returns, every.returns, rtol=1e-5, atol=1e-3)
    torch.testing.assert_close(once.turn, every.turn, rtol=1e-5, atol=1e-4)
    assert (once.outcome == OUTCOME["success"]).all() and once.steps[0] > 300  # the whole route, past the threat
    assert all(len(r) == once.steps[0] + 1 and abs(r - every.routes[0]).max() < 1e-3 for r in once.routes)
    # Jittered starts, or a sampled policy: the rows differ, every one is flown.
    assert run_episodes(actor, "test_sudden_threat", EvaluationRequest(episodes=3, mode="deterministic",
                        jitter_radius=5.0, jitter_heading_deg=10.0, env=recipe.env, seed=5)).flown == 3
    assert run_episodes(actor, "test_sudden_threat", EvaluationRequest(episodes=3, mode="stochastic", env=recipe.env,
                        seed=5)).flown == 3


def test_m_r_is_the_papers_return_whatever_the_field_the_policy_flies():
    """run_episodes scores every episode with the paper's reward: on the paper's field it is
    the env's own summed reward (crashes included); on the geodesic field, whose reward
    differs, the same flights score the same M_r."""
    from uavrl.config.recipes import EnvSection
    from uavrl.pilots.planners import APFPlanner
    from uavrl.world.scenarios import resolve_scenario

    sc = with_start_jitter(resolve_scenario("test_sudden_threat"), 5.0, 10.0)
    env = make_env(sc, batch_size=32, seed=3)
    planner = APFPlanner(sc.size)
    td, total = env.reset(), torch.zeros(32, dtype=torch.float64)
    live = torch.ones(32, dtype=torch.bool)
    for _ in range(env.base_env.params.max_steps + 1):
        td = env.step(planner(td))
        total += td["next", "reward"].squeeze(-1).double() * live
        live &= ~td["next", "done"].squeeze(-1)
        if not live.any():
            break
        td = step_mdp(td)
    ep = run_episodes(APFPlanner(sc.size), sc, EvaluationRequest(episodes=32, jitter_radius=0.0, seed=3))
    assert {int(o) for o in ep.outcome} >= {1, 2}  # successes and crashes both scored
    assert torch.allclose(ep.returns.double(), total, atol=1e-3)
    geodesic = run_episodes(APFPlanner(sc.size), sc, EvaluationRequest(episodes=32,
                            env=EnvSection(attraction="geodesic"), seed=3))
    assert torch.equal(geodesic.outcome, ep.outcome) and torch.allclose(geodesic.returns, ep.returns, atol=1e-3)
