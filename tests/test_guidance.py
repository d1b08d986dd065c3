"""Guidance by the shortest-route pilot (``algorithm.guidance``): the pilot replans off
its route, labels collected batches in order, and its term pulls every algorithm's
actor to its actions on the learner's own states."""

import math
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from uavrl.config.recipes import GuidanceSection, RecipeError, load_recipe
from uavrl.evaluation.evaluate import EvaluationRequest, evaluate_policy
from uavrl.learning.algos.base import EXPERT_ACTION_KEY
from uavrl.learning.guidance import PilotLabels
from uavrl.pilots.experts import ShortestRoutePilot, _densify
from uavrl.pilots.planners import shortest_path
from uavrl.world.scenarios import Obstacle, Scenario, Start, Target
from uavrl.world.stack import make_env

ROOT = Path(__file__).resolve().parent.parent


def _scenario():
    # One circle across the start-target line: the route goes round one side of it.
    return Scenario(name="t", size=(300.0, 300.0), obstacles=(Obstacle(center=(100.0, 100.0), radius=25.0),),
                    start=Start(position=(10.0, 10.0), heading_deg=45.0),
                    target=Target(position=(280.0, 280.0), radius=5.0))


def _displaced(td, dx: float, dy: float):
    td = td.clone()
    td["position"] = td["position"] + torch.tensor([dx, dy])
    return td


def test_replans_from_where_the_uav_is_once_it_is_off_its_route():
    env = make_env(_scenario(), batch_size=1, seed=0)
    td = env.reset()
    plain, replanning = ShortestRoutePilot(), ShortestRoutePilot(replan_distance=3.0)
    plain(td.clone())
    replanning(td.clone())
    assert plain.planned == replanning.planned == 1
    # Two units off the route (the route leaves the start for one side of the circle):
    # no replan, both pursue the route they have.
    near = _displaced(td, 0.0, 2.0)
    near["steps"] = near["steps"] + 1
    assert float(replanning(near.clone())["action"]) == pytest.approx(float(plain(near.clone())["action"]), abs=1e-6)
    assert replanning.planned == 1
    # Far to the other side of the line, past the circle's middle: the plain pilot turns
    # back to its old route, the replanning one follows the route from there.
    far = _displaced(td, 60.0, 20.0)
    far["steps"] = far["steps"] + 2
    back, fresh = float(plain(far.clone())["action"]), float(replanning(far.clone())["action"])
    assert replanning.planned == 2 and plain.planned == 1
    fresh_pilot = ShortestRoutePilot()
    start_here = far.clone()
    start_here["steps"] = torch.zeros_like(start_here["steps"])
    assert fresh == pytest.approx(float(fresh_pilot(start_here)["action"]), abs=1e-6)
    assert abs(back - fresh) > 0.1


def test_replan_distance_must_be_positive():
    with pytest.raises(ValueError, match="replan_distance"):
        ShortestRoutePilot(replan_distance=0.0)


@pytest.mark.parametrize("lookahead", [6.0, 12.0])
def test_line_of_sight_labels_a_uav_beside_its_route_as_a_plan_from_there_would(lookahead):
    env = make_env(_scenario(), batch_size=1, seed=0)
    td = env.reset()
    plain = ShortestRoutePilot(lookahead=lookahead, replan_distance=3.0)
    sighted = ShortestRoutePilot(lookahead=lookahead, replan_distance=3.0, line_of_sight=True)
    plain(td.clone())
    sighted(td.clone())
    route = plain._routes[0]
    along = (route[10] - route[0]) / (route[10] - route[0]).norm()
    for side in (1.0, -1.0):
        # Two units beside the route's first leg (within replan_distance), heading along it.
        beside = _displaced(td, *(2.0 * side * torch.stack((-along[1], along[0]))).tolist())
        beside["position"] = beside["position"] - td["position"] + route[20]
        beside["heading"] = torch.atan2(along[1], along[0]).reshape(beside["heading"].shape)
        beside["steps"] = beside["steps"] + 1
        back, sighted_action = float(plain(beside.clone())["action"]), float(sighted(beside.clone())["action"])
        assert plain.planned == sighted.planned == 1  # neither planned again
        fresh = beside.clone()
        fresh["steps"] = torch.zeros_like(fresh["steps"])
        from_here = float(ShortestRoutePilot(lookahead=lookahead)(fresh)["action"])
        # The plain pilot turns hard back onto its route; the sighted one heads for the
        # leg's tangent point, as a route planned from there does (a slight turn).
        assert abs(back) > 0.5 and back * side < 0
        assert sighted_action == pytest.approx(from_here, abs=0.02)
        assert abs(sighted_action) < 0.15


def test_line_of_sight_pilot_flies_the_maps_without_a_collision():
    es = load_recipe(ROOT / "recipes" / "best-sac.yaml").env
    for scenario in ("test_unfamiliar", "test_sudden_threat", "recipes/maps/random-four.yaml"):
        pilot = ShortestRoutePilot(lookahead=12.0, replan_distance=3.0, line_of_sight=True)
        m = evaluate_policy(pilot, scenario, EvaluationRequest(episodes=16, jitter_radius=5, jitter_heading_deg=10,
                            env=es))
        assert m["success_rate"] == 1.0, scenario


def _mirror_map(shift: float = 0.0):
    # Symmetric about the start-target diagonal when shift is 0 (test I's two routes round
    # (80, 80) are mirror images, equally short); shift moves the circle off it, to the left.
    return [(80.0 - shift, 80.0 + shift, 30.0), (220.0, 220.0, 30.0)]


def test_veer_left_breaks_a_mirror_tie_to_the_left_and_reports_the_true_length():
    start, goal = (10.0, 10.0), (280.0, 280.0)
    left_of_line = lambda p: (goal[0] - start[0]) * (p[1] - start[1]) - (goal[1] - start[1]) * (p[0] - start[0]) > 0  # noqa: E731
    plain, path = shortest_path(start, goal, _mirror_map())
    veered, vpath = shortest_path(start, goal, _mirror_map(), veer_left=5.0)
    assert veered == pytest.approx(plain, abs=1e-9)  # a tie: the same length either side
    assert left_of_line(vpath[1])
    # The mirror image of the left route is the right one, point for point (the circle a
    # hair left of the line: the right route is the shorter by a rounding).
    mirrored = shortest_path(start, goal, _mirror_map(1e-9))[1]
    assert not left_of_line(mirrored[1]) and len(mirrored) == len(vpath)
    assert torch.allclose(torch.tensor(mirrored).flip(-1), torch.tensor(vpath), atol=1e-6)
    # The circle moved left of the line by 2: going right is shorter by ~1.8 < 5, so the
    # search still veers left, and the length is that route's own, legs and arcs.
    length, p2 = shortest_path(start, goal, _mirror_map(2.0), veer_left=5.0)
    right, _ = shortest_path(start, goal, _mirror_map(2.0))
    assert left_of_line(p2[1]) and 0.0 < length - right < 5.0
    dense = torch.tensor(_densify(p2, _mirror_map(2.0), 0.01))
    assert length == pytest.approx(float((dense[1:] - dense[:-1]).norm(dim=-1).sum()), abs=1e-3)
    # Past the charge the shorter side wins.
    far_length, far = shortest_path(start, goal, _mirror_map(10.0), veer_left=5.0)
    assert not left_of_line(far[1]) and far_length == pytest.approx(shortest_path(start, goal, _mirror_map(10.0))[0])


def test_veer_left_is_not_dodged_by_a_hook_round_the_near_side():
    # Just outside one circle, a charge larger than the arc between the two tangent
    # points: heading left and doubling back across the circle's front to pass it on the
    # right is no way round the charge (the right-first route is the one, charged).
    start, goal, circle = (0.0, -34.5), (60.0, 60.0), [(0.0, 0.0, 34.0)]
    plain, path = shortest_path(start, goal, circle)
    veered, vpath = shortest_path(start, goal, circle, veer_left=20.0)
    assert path[1][0] > 0 and veered == pytest.approx(plain, abs=1e-9)
    assert torch.allclose(torch.tensor(vpath), torch.tensor(path))


def test_veer_left_pilot_turns_left_at_test_i_s_symmetric_start():
    td = make_env("test_unfamiliar", batch_size=1, seed=0).reset()
    assert float(ShortestRoutePilot(veer_left=5.0)(td.clone())["action"]) > 0.5  # positive: left
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="veer_left"):
            ShortestRoutePilot(veer_left=bad)
        with pytest.raises(ValueError, match="veer_left"):
            shortest_path((0, 0), (1, 1), [], veer_left=bad)


@pytest.mark.parametrize("lookahead", [6.0, 12.0])
def test_labels_are_the_pilot_flown_step_by_step_over_the_batch(lookahead):
    env = make_env("recipes/maps/random-four.yaml", batch_size=4, seed=3)
    rollout = env.rollout(60, break_when_any_done=False)  # [4, 60], random-ish (zero) actions
    labels = PilotLabels(GuidanceSection(weight=1.0, lookahead=lookahead), 15.0)
    first, second = rollout[:, :25].clone(), rollout[:, 25:].clone()
    labels(first)
    labels(second)  # the next batch: the pilot's routes carry over
    got = torch.cat((first[EXPERT_ACTION_KEY], second[EXPERT_ACTION_KEY]), 1)
    assert got.shape == (4, 60, 1)
    pilot = ShortestRoutePilot(margin=4.0, lookahead=lookahead, replan_distance=3.0)
    want = torch.stack([pilot(rollout[:, t].clone())["action"] for t in range(60)], 1)
    assert torch.allclose(got, want)
    other = ShortestRoutePilot(margin=4.0, lookahead=18.0 - lookahead, replan_distance=3.0)
    assert not torch.allclose(got, torch.stack([other(rollout[:, t].clone())["action"] for t in range(60)], 1))
    assert float(got.abs().max()) <= 1.0 and float(got.abs().max()) > 0.05  # it steers, within the limit


def _batch(n: int = 64):
    g = torch.Generator().manual_seed(0)
    return TensorDict({
        "observation": torch.rand(n, 33, generator=g),
        "action": torch.rand(n, 1, generator=g) * 2 - 1,
        EXPERT_ACTION_KEY: torch.rand(n, 1, generator=g) * 2 - 1,
        "next": {"observation": torch.rand(n, 33, generator=g), "reward": torch.randn(n, 1, generator=g),
                 "done": torch.zeros(n, 1, dtype=torch.bool), "terminated": torch.zeros(n, 1, dtype=torch.bool)},
    }, batch_size=[n])


def _guided(name: str, weight: float):
    from uavrl.learning.algos import make_algorithm

    torch.manual_seed(0)
    base = "quick-ppo.yaml" if name == "ppo" else "quick.yaml"
    recipe = load_recipe(ROOT / "recipes" / base, [
        f"algorithm.name={name}", "network.actor=[32, 32]", "network.critic=[32, 32]",
        f"algorithm.guidance={{weight: {weight}}}",
    ])
    return make_algorithm(recipe, make_env("train_open").action_spec_unbatched, "cpu")


@pytest.mark.parametrize("name", ["sac_v2", "td3", "ppo"])
def test_guidance_term_is_the_squared_error_to_the_pilot_on_every_transition(name):
    from uavrl.evaluation.actors import deterministic_action_fn

    algo, batch = _guided(name, 3.0), _batch()
    weighted, terms = algo.guidance_loss(batch)
    act = deterministic_action_fn(algo.actor)(batch["observation"])
    expected = (act - batch[EXPERT_ACTION_KEY]).pow(2).sum(-1).mean()
    assert float(terms["loss_guidance"]) == pytest.approx(float(expected), rel=1e-5)
    assert float(weighted) == pytest.approx(3.0 * float(expected), rel=1e-5)
    assert set(terms) == {"loss_guidance"}  # the taken actions are not imitated
    # Off: no term, whatever the batch holds.
    assert _guided(name, 0.0).guidance_loss(batch) == (0.0, {})


@pytest.mark.parametrize("name", ["sac_v2", "td3"])
def test_updates_with_guidance_bring_the_actor_to_the_pilot(name):
    algo, batch = _guided(name, 50.0), _batch()
    before = float(algo.guidance_loss(batch)[1]["loss_guidance"])
    for _ in range(150):
        algo.update(batch)
    assert float(algo.guidance_loss(batch)[1]["loss_guidance"]) < 0.5 * before


def _train(tmp_path, name: str, weight: float):
    from uavrl.learning.train import train

    base = "quick-ppo.yaml" if name == "ppo" else "quick.yaml"
    over = [
        "curriculum=[{scenario: recipes/maps/random-four.yaml, timesteps: 1536}]", "env.num_envs=8",
        "network.actor=[32, 32]", "network.critic=[32, 32]", "training.progress=false", "tracking.enabled=false",
        "evaluation.episodes=2", "evaluation.scenarios=[test_unfamiliar]", f"training.output_dir={tmp_path / str(weight)}",
        f"algorithm.guidance={{weight: {weight}}}", "training.seed=0",
    ]
    over += ["algorithm.ppo.frames_per_batch=256", "algorithm.batch_size=128"] if name == "ppo" else [
        "algorithm.learning_starts=256", "algorithm.updates_per_step=0.5", "algorithm.batch_size=128"]
    return train(load_recipe(ROOT / "recipes" / base, over))


@pytest.mark.long
@pytest.mark.parametrize("name", ["sac_v2", "ppo"])
def test_training_with_guidance_turns_as_the_pilot_would(tmp_path, name):
    """A real (short) run: on states of random flights over maps it never trained on
    (another seed), labelled by the pilot as training labels them, the actor's action
    is far nearer the pilot's with guidance than the same run's without it."""
    from uavrl.evaluation.actors import deterministic_action_fn
    from uavrl.learning.policies import load_policy

    env = make_env("recipes/maps/random-four.yaml", batch_size=16, seed=99)
    torch.manual_seed(5)
    flights = PilotLabels(GuidanceSection(weight=1.0), 15.0)(env.rollout(80, break_when_any_done=False)).reshape(-1)

    def error(weight: float) -> float:
        actor, _ = load_policy(_train(tmp_path, name, weight).output_dir / "model.pt")
        with torch.no_grad():
            act = deterministic_action_fn(actor)(flights["observation"])
        return float((act - flights[EXPERT_ACTION_KEY]).pow(2).mean())

    guided, unguided = error(10.0), error(0.0)
    assert math.isfinite(guided) and guided < 0.75 * unguided  # the same run without the term: 1.0


def test_gain_turns_that_share_of_the_heading_error_each_step():
    # A UAV 2 beside the start of its route, heading along it: the full-gain pilot
    # turns back by the angle to the point it pursues (within the limit), the one at
    # gain g by g times that; the labelling pilot of a recipe with a gain does the same.
    env = make_env(_scenario(), batch_size=1, seed=0)
    td = env.reset()
    full, gentle = ShortestRoutePilot(lookahead=12.0), ShortestRoutePilot(lookahead=12.0, gain=0.3)
    full(td.clone())
    gentle(td.clone())
    beside = _displaced(td, -1.5, 1.5)
    beside["steps"] = beside["steps"] + 1
    a_full, a_gentle = float(full(beside.clone())["action"]), float(gentle(beside.clone())["action"])
    assert 0.05 < abs(a_full) < 1.0  # not saturated: the share is exact
    assert a_gentle == pytest.approx(0.3 * a_full, rel=1e-5)
    labels = PilotLabels(GuidanceSection(weight=1.0, lookahead=12.0, gain=0.3), 15.0)
    assert labels.pilot.gain == 0.3
    both = torch.stack((td, beside), dim=1)  # [1 UAV, 2 steps]
    assert float(labels(both)[EXPERT_ACTION_KEY].reshape(-1)[1]) == pytest.approx(a_gentle, rel=1e-5)
    for bad in (0.0, 1.5, math.inf, math.nan):
        with pytest.raises(ValueError, match="gain"):
            ShortestRoutePilot(gain=bad)


def test_the_pilot_at_a_low_gain_still_flies_both_test_maps():
    # The teacher's own routes at gain 0.3: the
    # turn back onto the route is spread over steps, the route is the same.
    for scenario in ("test_unfamiliar", "test_sudden_threat"):
        m = evaluate_policy(ShortestRoutePilot(lookahead=12.0, replan_distance=3.0, gain=0.3), scenario,
                            EvaluationRequest(episodes=8, jitter_radius=5.0, jitter_heading_deg=10.0))
        assert m["success_rate"] == 1.0, scenario
        assert m["length"] < 400 and m["smoothness"] < 12, (scenario, m)


def test_a_wide_margin_narrows_to_half_a_gap_between_circles():
    # Test II's threat leaves gaps of 10 between circles: a pilot keeping 8 from every
    # circle would find them closed and fly round everything (41% success, 439 long,
    # before the margin narrowed); a circle with a neighbour that near keeps half the
    # gap (4.5) all round, the others 8.
    m = evaluate_policy(ShortestRoutePilot(margin=8.0, lookahead=12.0, replan_distance=3.0), "test_sudden_threat",
                        EvaluationRequest(episodes=8, jitter_radius=5.0, jitter_heading_deg=10.0))
    assert m["success_rate"] == 1.0 and m["length"] < 405, m
    # Two circles 10 apart: the route planned between them keeps 4.5 from each.
    pilot = ShortestRoutePilot(margin=8.0)
    td = TensorDict({"position": torch.tensor([[150.0, 10.0]]), "heading": torch.tensor([[math.pi / 2]]),
                     "goal": torch.tensor([[150.0, 290.0]]), "steps": torch.zeros(1, 1, dtype=torch.long),
                     "obstacle_center": torch.tensor([[[115.0, 150.0], [185.0, 150.0]]]),
                     "obstacle_radius": torch.tensor([[30.0, 30.0]]),
                     "obstacle_active": torch.tensor([[True, True]])}, batch_size=[1])
    pilot(td)
    assert pilot._grown.tolist() == [[34.5, 34.5]]
    route = pilot._routes[0]
    assert float(route[:, 0].sub(150.0).abs().max()) < 1e-4  # straight through the gap's middle
    # An inactive neighbour (a threat not yet there) narrows nothing; an overlapping
    # pair (no passage) keeps the full margin, so the route goes round both with it.
    inactive = td.clone()
    inactive["obstacle_active"] = torch.tensor([[True, False]])
    pilot = ShortestRoutePilot(margin=8.0)
    pilot(inactive)
    assert pilot._grown[0, 0].item() == 38.0
    overlapping = td.clone()
    overlapping["obstacle_center"] = torch.tensor([[[130.0, 150.0], [170.0, 150.0]]])  # 20 apart: overlapping
    pilot = ShortestRoutePilot(margin=8.0)
    pilot(overlapping)
    assert pilot._grown.tolist() == [[38.0, 38.0]]
    gap_of_2 = td.clone()
    gap_of_2["obstacle_center"] = torch.tensor([[[119.0, 150.0], [181.0, 150.0]]])  # 2 apart: no passage either
    pilot = ShortestRoutePilot(margin=8.0)
    pilot(gap_of_2)
    assert pilot._grown.tolist() == [[38.0, 38.0]]


def test_bad_guidance_values_are_named():
    for key, value in (("weight", -1), ("lookahead", 0), ("gain", 0), ("gain", 1.5), ("gain", ".nan")):
        with pytest.raises(RecipeError, match=rf"algorithm\.guidance\.{key}"):
            load_recipe(ROOT / "recipes" / "quick.yaml", [f"algorithm.guidance.{key}={value}"])
