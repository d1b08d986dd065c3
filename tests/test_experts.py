"""The shortest-route pilot: straight where nothing is in the way, near the shortest
path round circles, replanning when a threat appears; its demonstrations in training."""

import math
from pathlib import Path

import pytest
import torch

from uavrl.config.recipes import RecipeError, load_recipe
from uavrl.evaluation.evaluate import evaluate_policy, run_episodes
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
    ep = run_episodes(ShortestRoutePilot(margin=4.0), scenario, 50, jitter_radius=5, jitter_heading_deg=10)
    assert bool((ep.outcome == 1).all())
    # test II's threat appears on the route (near (150, 150)) at step 210: only a
    # pilot that plans again when it appears gets round it.
    assert float(ep.steps.float().mean()) < 1.02 * shortest_path_length("test_unfamiliar") + 5
    assert float(ep.turn.mean()) < 12.0  # the whole route turns less than 180°


def test_plans_again_when_a_threat_appears():
    # A circle across the straight line appears at step 40: without replanning the
    # pilot flies on into it.
    s = _scenario([Obstacle(center=(100.0, 100.0), radius=20.0, appear_at=40)])
    m = evaluate_policy(ShortestRoutePilot(), s, 4)
    assert m["success_rate"] == 1.0

    class NoReplan(ShortestRoutePilot):
        def forward(self, td):
            if self._planned_for is not None:
                self._planned_for = td["obstacle_active"].clone()
            return super().forward(td)

    assert evaluate_policy(NoReplan(), s, 4)["success_rate"] == 0.0


def test_demonstrations_go_into_the_replay_buffer_before_the_stage(tmp_path):
    from uavrl.learning.train import train
    from uavrl.records.checkpoint import load_checkpoint

    recipe = load_recipe(ROOT / "recipes" / "quick.yaml", [
        "curriculum=[{scenario: recipes/maps/random-four.yaml, timesteps: 80, demonstrations: 600}]", "env.num_envs=2",
        "network.actor=[16]", "network.critic=[16]", "algorithm.learning_starts=10000",
        "training.progress=false", "tracking.enabled=false", "evaluation.episodes=2",
        "evaluation.scenarios=[test_unfamiliar]", f"training.output_dir={tmp_path}",
    ])
    result = train(recipe)
    assert result.total_frames == 80  # the demonstrations are not the stage's timesteps
    ckpt = load_checkpoint(next(result.output_dir.glob("checkpoint.pt")))
    data = ckpt["buffer"]["_storage"]["_storage"]  # a flat state dict, in write order
    rewards, terminated = data["next.reward"].reshape(-1), data["next.terminated"].reshape(-1)
    assert rewards.shape[0] == 680
    # The first 600 (300 steps of 2 UAVs) are the pilot's: every one of its episodes that ends there arrives
    # (the +100 bonus; a crash would pay -100).
    ends = rewards[:600][terminated[:600]]
    assert ends.numel() >= 1 and bool((ends > 50).all())


def test_bad_demonstration_keys_are_named():
    with pytest.raises(RecipeError, match=r"curriculum\.0\.demonstrations.*>= 0"):
        load_recipe(ROOT / "recipes" / "quick.yaml", ["curriculum.0.demonstrations=-5"])
    with pytest.raises(RecipeError, match=r"curriculum\.0\.expert_margin"):
        load_recipe(ROOT / "recipes" / "quick.yaml", ["curriculum.0.expert_margin=-1"])


def _demo_batch(n: int = 64):
    from tensordict import TensorDict

    g = torch.Generator().manual_seed(0)
    return TensorDict({
        "observation": torch.rand(n, 33, generator=g),
        "action": torch.rand(n, 1, generator=g) * 2 - 1,
        "demonstration": torch.arange(n) % 2 == 0,
        "next": {"observation": torch.rand(n, 33, generator=g), "reward": torch.randn(n, 1, generator=g),
                 "done": torch.zeros(n, 1, dtype=torch.bool), "terminated": torch.zeros(n, 1, dtype=torch.bool)},
    }, batch_size=[n])


def _imitating(name: str, weight: float = 10.0):
    from uavrl.learning.algos import make_algorithm

    torch.manual_seed(0)
    recipe = load_recipe(ROOT / "recipes" / "quick.yaml", [
        f"algorithm.name={name}", "network.actor=[32, 32]", "network.critic=[32, 32]", f"algorithm.imitation={weight}",
        "curriculum.1.demonstrations=100",
    ])
    return make_algorithm(recipe, make_env("train_open").action_spec_unbatched, "cpu")


@pytest.mark.parametrize("name", ["sac_v2", "td3"])
def test_imitation_term_is_the_squared_error_on_the_demonstrations_only(name):
    from uavrl.evaluation.actors import deterministic_action_fn

    algo, batch = _imitating(name), _demo_batch()
    weighted, terms = algo.imitation_loss(batch)
    act = deterministic_action_fn(algo.actor)(batch["observation"])
    demo = batch["demonstration"]
    expected = (act - batch["action"])[demo].pow(2).sum(-1).mean()
    assert float(terms["loss_imitation"]) == pytest.approx(float(expected), rel=1e-5)
    assert float(weighted) == pytest.approx(10.0 * float(expected), rel=1e-5)
    # The agent's own transitions do not count, whatever their actions.
    other = batch.clone()
    other["action"][~demo] = 1.0
    assert float(algo.imitation_loss(other)[1]["loss_imitation"]) == pytest.approx(float(expected), rel=1e-5)


@pytest.mark.parametrize("name", ["sac_v2", "td3"])
def test_updates_with_imitation_bring_the_actor_to_the_expert(name):
    algo, batch = _imitating(name, weight=50.0), _demo_batch()
    before = float(algo.imitation_loss(batch)[1]["loss_imitation"])
    for _ in range(150):
        metrics = algo.update(batch)
    after = float(algo.imitation_loss(batch)[1]["loss_imitation"])
    assert "loss_imitation" in metrics or name == "td3"
    assert after < 0.5 * before


def test_imitation_needs_demonstrations_and_demonstrations_need_a_replay_buffer():
    with pytest.raises(RecipeError, match=r"algorithm\.imitation.*demonstrations > 0"):
        load_recipe(ROOT / "recipes" / "quick.yaml", ["algorithm.imitation=1"])
    with pytest.raises(RecipeError, match=r"curriculum.*PPO"):
        load_recipe(ROOT / "recipes" / "quick-ppo.yaml", ["curriculum.1.demonstrations=100"])
