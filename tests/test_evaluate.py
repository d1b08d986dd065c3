"""Evaluation: metrics on hand-made episodes, the batched runner, the batch-1 kernel, yardsticks."""

import math

import pytest
import torch
from torchrl.envs.utils import step_mdp

from uavrl import Obstacle, Scenario, Start, Target, make_env
from uavrl.evaluate import episode_metrics, evaluate_policy, planning_time, run_episodes
from uavrl.kernel import WorldKernel
from uavrl.physics import OUTCOME
from uavrl.planners import APFPlanner, shortest_path, shortest_path_length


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
    m = evaluate_policy(Straight(), sc, episodes=7)
    # x = 10 + k; inside the target (|x - 110| < 5) first at k = 96.
    assert m["success_rate"] == 1.0 and m["length"] == 96.0 and m["smoothness"] == 0.0
    # Potential fall (the cone, and the wall repulsion left behind at x = 10), baseline, arrival.
    expected = (100.0 - 4.0) + 0.2 * math.exp(1.2) - 0.5 * 96 + 100.0
    assert m["return"] == pytest.approx(expected, abs=1e-2)


def test_crash_and_timeout_episodes():
    sc = Scenario(start=Start(position=(10.0, 150.0), heading_deg=180.0), target=Target(position=(200.0, 150.0)))
    m = evaluate_policy(Straight(), sc, episodes=3)
    assert m["crash_rate"] == 1.0 and m["success_rate"] == 0.0

    class Circle(torch.nn.Module):
        def forward(self, td):
            td["action"] = torch.ones(td.batch_size[0], 1)
            return td

    sc = Scenario(start=Start(position=(150.0, 150.0), heading_deg=0.0), target=Target(position=(280.0, 280.0)))
    ep = run_episodes(Circle(), sc, episodes=2)
    assert (ep.outcome == OUTCOME["range_exceeded"]).all() and (ep.steps == 800).all()


def test_rows_finish_at_different_times_and_are_counted_once():
    # Jittered starts: episodes end at different steps; compaction must not mix them up.
    sc = Scenario(start=Start(position=(50.0, 150.0), heading_deg=0.0, jitter_radius=20.0),
                  target=Target(position=(250.0, 150.0), radius=30.0))
    ep = run_episodes(Straight(), sc, episodes=64, seed=3, record_routes=3, compact_below=0.9)
    env = make_env(sc, batch_size=64, seed=3)
    start = env.reset()["position"]
    # Flying straight along +x: the step count is the distance to the target disc.
    for i in range(64):
        x, y = start[i].tolist()
        inside = math.sqrt(max(0.0, 30.0**2 - (y - 150.0) ** 2))
        assert ep.outcome[i] == OUTCOME["success"]
        assert ep.steps[i].item() == math.floor(250.0 - inside - x) + 1
    assert len(ep.routes) == 3 and len(ep.routes[0]) == ep.steps[0].item() + 1


def test_kernel_matches_make_env():
    env = make_env("test_sudden_threat", batch_size=16, seed=0)
    kernel = WorldKernel(env.base_env)
    td = env.reset()
    state = kernel.state_from(td)
    gen = torch.Generator().manual_seed(0)
    for _ in range(230):
        torch.testing.assert_close(kernel.observation(state), td["observation"], rtol=0, atol=0)
        a = torch.rand(16, 1, generator=gen) * 2 - 1
        td["action"] = a
        td = env.step(td)
        state, reward, outcome = kernel.step(state, a)
        torch.testing.assert_close(reward, td["next", "reward"], rtol=0, atol=1e-5)
        assert torch.equal(outcome, td["next", "outcome"])
        td = step_mdp(td)


def Straightish(actor):
    """The actor with its output layer zeroed: it flies straight (tanh(0) = 0)."""
    mlp = actor.module[0].module[0]
    last = [m for m in mlp.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.zero_()
    return actor


def test_planning_time_runs_at_batch_1():
    from uavrl.algos import make_algorithm
    from uavrl.recipes import load_recipe

    r = load_recipe("recipes/quick.yaml")
    algo = make_algorithm(r, make_env("train_open").action_spec_unbatched, "cpu")
    t = planning_time(algo.actor, "test_unfamiliar", trajectories=2)
    assert t["planning_seconds_per_step"] > 0 and t["planning_trajectories"] == 2
    # The fused (torch.compile) step flies the same trajectory.
    sc = Scenario(start=Start(position=(10.0, 150.0), heading_deg=0.0), target=Target(position=(60.0, 150.0)))
    eager = planning_time(Straightish(algo.actor), sc, trajectories=1)
    fused = planning_time(Straightish(algo.actor), sc, trajectories=1, compile=True)
    assert eager["planning_successes"] == fused["planning_successes"] == 1
    assert fused["planning_compile_seconds"] > 0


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


def test_apf_planner_one_obstacle_and_local_minimum():
    # Open map: the planner descends the cone straight to the goal.
    sc = Scenario(start=Start(position=(20.0, 150.0), heading_deg=0.0), target=Target(position=(200.0, 150.0)))
    m = evaluate_policy(APFPlanner((300.0, 300.0)), sc, episodes=2)
    assert m["success_rate"] == 1.0 and m["length"] == 176.0 and m["smoothness"] == 0.0
    # One obstacle dead ahead on the start-goal line: by symmetry every candidate pair
    # left/right ties, the planner keeps straight and flies into it (the classic APF failure).
    def one_obstacle(y0):
        return Scenario(start=Start(position=(20.0, y0), heading_deg=0.0), target=Target(position=(280.0, 150.0)),
                        obstacles=(Obstacle((150.0, 150.0), 30.0),))

    head_on = run_episodes(APFPlanner((300.0, 300.0)), one_obstacle(150.0), episodes=1)
    assert head_on.outcome[0] == OUTCOME["crash"]
    # Offset by 10: the repulsion breaks the symmetry and it goes round, no shorter than
    # the closed-form bound and within 10% of it, never inside the circle.
    sc = one_obstacle(140.0)
    ep = run_episodes(APFPlanner((300.0, 300.0)), sc, episodes=1, record_routes=1)
    bound = shortest_path_length(sc)
    assert ep.outcome[0] == OUTCOME["success"]
    assert bound <= ep.steps[0].item() <= 1.1 * bound
    route = torch.as_tensor(ep.routes[0])
    assert (torch.linalg.vector_norm(route - torch.tensor([150.0, 150.0]), dim=-1) >= 30.0).all()
