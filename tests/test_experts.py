"""The shortest-route pilot: straight where nothing is in the way, near the shortest
path round circles, replanning when a threat appears."""

import math
from pathlib import Path

import pytest
import torch

from uavrl.evaluation.evaluate import EvaluationRequest, evaluate_policy, run_episodes
from uavrl.pilots.experts import ShortestRoutePilot, _densify
from uavrl.pilots.planners import shortest_path_length
from uavrl.world.scenarios import Obstacle, Scenario, Start, Target
from uavrl.world.stack import make_env

ROOT = Path(__file__).resolve().parent.parent


def _scenario(obstacles=(), heading=45.0):
    return Scenario(name="t", size=(300.0, 300.0), obstacles=tuple(obstacles),
                    start=Start(position=(10.0, 10.0), heading_deg=heading),
                    target=Target(position=(280.0, 280.0), radius=5.0))


def test_straight_at_a_goal_in_the_open_is_no_turn():
    env = make_env(_scenario(), batch_size=3, seed=0)
    td = ShortestRoutePilot()(env.reset())
    assert torch.allclose(td["action"], torch.zeros(3, 1), atol=1e-5)


def test_the_turn_is_the_heading_error_over_the_limit_and_saturates():
    # Heading 45° + 6°: the goal lies 6° to the right, 0.4 of the 15° limit; at 90° off, -1.
    pilot = ShortestRoutePilot()
    for heading, expected in ((51.0, -0.4), (39.0, 0.4), (135.0, -1.0)):
        td = pilot(make_env(_scenario(heading=heading), batch_size=1, seed=0).reset())
        assert float(td["action"]) == pytest.approx(expected, abs=2e-3)


def test_densified_arc_stays_on_its_circle():
    c = (50.0, 0.0, 10.0)
    pts = _densify([(60.0, 0.0), (50.0, 10.0)], [c], 1.0)
    assert pts[-1] == pytest.approx((50.0, 10.0))
    assert all(abs(math.dist(p, c[:2]) - 10.0) < 1e-9 for p in pts)
    assert len(pts) - 1 == math.ceil(math.pi / 2 * 10)  # a quarter circle at spacing 1


@pytest.mark.parametrize("scenario", ["test_unfamiliar", "test_sudden_threat"])
def test_flies_the_test_maps_within_two_percent_of_the_shortest_path(scenario):
    ep = run_episodes(ShortestRoutePilot(margin=4.0), scenario, EvaluationRequest(episodes=50, jitter_radius=5,
                      jitter_heading_deg=10))
    assert bool((ep.outcome == 1).all())
    # test II's threat appears on the route (near (150, 150)) at step 210: only a
    # pilot that plans again when it appears gets round it.
    assert float(ep.steps.float().mean()) < 1.02 * shortest_path_length("test_unfamiliar") + 5
    assert float(ep.turn.mean()) < 12.0  # the whole route turns less than 180°


def test_plans_again_when_a_threat_appears():
    # A circle across the straight line appears at step 40: without replanning the
    # pilot flies on into it.
    s = _scenario([Obstacle(center=(100.0, 100.0), radius=20.0, appear_at=40)])
    m = evaluate_policy(ShortestRoutePilot(), s, EvaluationRequest(episodes=4))
    assert m["success_rate"] == 1.0

    class NoReplan(ShortestRoutePilot):
        def forward(self, td):
            if self._planned_for is not None:
                self._planned_for = td["obstacle_active"].clone()
            return super().forward(td)

    assert evaluate_policy(NoReplan(), s, EvaluationRequest(episodes=4))["success_rate"] == 0.0
