"""Every recipe key that shapes learning changes what is learned: for each one, a tiny
real training run with the key changed ends with other actor weights than the same run
without the change (the runs are deterministic, so any difference is the key's).

The keys that do not shape the learned weights are told apart below, each family with
the test that holds its behaviour.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import pytest
import torch

from uavrl.config.recipes import Recipe, flatten, load_recipe, recipe_to_dict
from uavrl.learning.train import train

ROOT = Path(__file__).resolve().parent.parent
# Two maps on which every term of the observation and the reward shows within the run's
# 64 timesteps (16 steps of 2 UAVs a stage): the target 8 ahead of the start, a circle
# and the walls in repulsion's range, and a circle round which the geodesic field bends;
# then a circle 4 ahead that every UAV flies into.
ARRIVE = ("{size: [300, 300], start: {position: [10, 10], heading_deg: 45}, target: {position: [16, 16], radius: 2},"
          " obstacles: [{center: [8, 22], radius: 4}, {center: [30, 30], radius: 6}]}")
CRASH = ("{size: [300, 300], start: {position: [40, 150], heading_deg: 0}, target: {position: [250, 150], radius: 5},"
         " obstacles: [{center: [45, 150], radius: 2}]}")
TINY = ["network.actor=[8]", "network.critic=[8]", "env.num_envs=2", "algorithm.batch_size=16",
        "algorithm.learning_starts=8", "algorithm.buffer_size=1000", "algorithm.updates_per_step=1.0",
        f"curriculum=[{{scenario: {ARRIVE}, timesteps: 32}}, {{scenario: {CRASH}, timesteps: 32}}]",
        "training.carry_buffer=false", "training.progress=false", "tracking.enabled=false", "evaluation.scenarios=[]",
        "training.checkpoint_every=100000"]
BASES = {
    "sac_v2": [],
    "sac": ["algorithm.name=sac"],
    "td3": ["algorithm.name=td3"],
    "ppo": ["algorithm.name=ppo", "algorithm.ppo={frames_per_batch: 16, epochs: 2}", "algorithm.batch_size=8"],
    "geodesic": ["env.attraction=geodesic"],
    "classic": ["env.apf.repulsive=classic"],
    "guided": ["algorithm.guidance={weight: 1.0}"],
    "previewed": ["env.attraction=geodesic", "env.route_preview=10",
                  "algorithm.guidance={weight: 1.0, teacher: preview}"],
}
# key -> (base, the changed value)
CHANGES: dict[str, tuple[str, str]] = {
    "env.num_envs": ("sac_v2", "3"),
    "env.apf.k_att": ("sac_v2", "3.0"),
    "env.apf.alpha_rep": ("sac_v2", "0.5"),
    "env.apf.beta_rep": ("sac_v2", "0.5"),
    "env.apf.rho0": ("sac_v2", "5.0"),
    "env.apf.k_rep": ("classic", "3.0"),
    "env.apf.attractive": ("sac_v2", "classic"),
    "env.apf.repulsive": ("sac_v2", "classic"),
    "env.apf.walls": ("sac_v2", "false"),
    "env.world.step_length": ("sac_v2", "1.5"),
    "env.world.turn_limit_deg": ("sac_v2", "25"),
    "env.world.max_steps": ("sac_v2", "6"),
    "env.world.arrival_reward": ("sac_v2", "50"),
    "env.world.failure_reward": ("sac_v2", "-50"),
    "env.reward_baseline": ("sac_v2", "0.2"),
    "env.action_rate_penalty": ("sac_v2", "1.0"),
    "env.shaping": ("sac_v2", "potential"),
    "env.attraction": ("sac_v2", "geodesic"),
    "env.observe_previous_action": ("sac_v2", "true"),
    "env.route_preview": ("geodesic", "10"),
    "env.critic_preview": ("sac_v2", "10"),
    "algorithm.name": ("sac_v2", "td3"),
    "algorithm.lr": ("sac_v2", "3.0e-3"),
    "algorithm.gamma": ("sac_v2", "0.9"),
    "algorithm.batch_size": ("sac_v2", "8"),
    "algorithm.buffer_size": ("sac_v2", "16"),
    "algorithm.learning_starts": ("sac_v2", "24"),
    "algorithm.updates_per_step": ("sac_v2", "0.5"),
    "algorithm.tau": ("sac_v2", "0.5"),
    "algorithm.n_steps": ("sac_v2", "3"),
    "algorithm.sac.alpha": ("sac_v2", "0.2"),
    "algorithm.sac.target_entropy": ("sac_v2", "0.5"),
    "algorithm.sac.alpha_lr": ("sac_v2", "0.05"),
    "algorithm.td3.policy_delay": ("td3", "1"),
    "algorithm.td3.policy_noise": ("td3", "0.5"),
    "algorithm.td3.noise_clip": ("td3", "0.1"),
    "algorithm.td3.exploration_noise": ("td3", "0.5"),
    "algorithm.td3.preactivation_l2": ("td3", "1.0"),
    "algorithm.ppo.frames_per_batch": ("ppo", "8"),
    "algorithm.ppo.epochs": ("ppo", "1"),
    "algorithm.ppo.clip_epsilon": ("ppo", "0.01"),
    "algorithm.ppo.gae_lambda": ("ppo", "0.5"),
    "algorithm.ppo.entropy_coef": ("ppo", "0.1"),
    "algorithm.smoothness.temporal": ("sac_v2", "1.0"),
    "algorithm.smoothness.spatial": ("sac_v2", "1.0"),
    "algorithm.guidance.weight": ("sac_v2", "1.0"),
    "algorithm.guidance.teacher": ("previewed", "pilot"),
    "algorithm.guidance.lookahead": ("guided", "20"),
    "algorithm.guidance.gain": ("guided", "0.3"),
    "network.actor": ("sac_v2", "[6]"),
    "network.critic": ("sac_v2", "[6]"),
    "network.activation": ("sac_v2", "tanh"),
    "curriculum.scenario": ("sac_v2", "train_obstacles"),
    "curriculum.timesteps": ("sac_v2", "40"),
    "training.seed": ("sac_v2", "1"),
    "training.carry_buffer": ("sac_v2", "true"),
    "training.precision": ("sac_v2", "bf16"),
    "training.select.every": ("sac_v2", "16"),
}
# Keys that do not shape the learned weights, and where their behaviour is tested.
ELSEWHERE = {
    "curriculum.name": "a stage's label (test_train: the run's stage tag)",
    "training.select.episodes": "the validation's flights, which choose among the actors (test_selection)",
    "training.select.modes": "the validation's flights, which choose among the actors (test_selection)",
    "training.device": "the device (test_cuda, on a GPU)",
    "training.compile": "the same weights by design (test_smoothness, test_algos: compiled == eager)",
    "training.checkpoint_every": "checkpoint cadence (test_train, test_resume)",
    "training.checkpoint_buffer": "the buffer in checkpoints (test_resume)",
    "training.log_every": "logged points (test_train)",
    "training.output_dir": "where outputs go (test_train)",
    "training.progress": "the progress bar (test_train)",
    "evaluation.scenarios": "the final evaluation (test_evaluation_keys below)",
    "evaluation.episodes": "the final evaluation (test_evaluation_keys below)",
    "evaluation.mode": "the final evaluation (test_evaluation_keys below)",
    "evaluation.jitter_radius": "the final evaluation (test_evaluation_keys below)",
    "evaluation.jitter_heading_deg": "the final evaluation (test_evaluation_keys below)",
    "tracking.enabled": "tracking (test_tracking)",
    "tracking.experiment": "tracking (test_tracking)",
    "tracking.run_name": "tracking (test_tracking)",
    "tracking.tracking_uri": "tracking (test_tracking)",
    "tracking.drain_timeout": "tracking (test_tracking: an unreachable server)",
    "name": "the recipe's name (its run's name, test_train)",
}


def _recipe(tmp_path: Path, base: str, *change: str) -> Recipe:
    return load_recipe(ROOT / "recipes" / "quick.yaml",
                       [*TINY, *BASES[base], f"training.output_dir={tmp_path}", *change])


@cache
def _base_weights(base: str, tmp: str) -> dict[str, torch.Tensor]:
    return _weights(_recipe(Path(tmp) / base, base))


def _weights(recipe: Recipe) -> dict[str, torch.Tensor]:
    result = train(recipe)
    return torch.load(result.output_dir / "model.pt", weights_only=False)["actor"]


def test_every_key_is_either_changed_here_or_held_elsewhere():
    leaves = {k.replace("curriculum.0.", "curriculum.") for k in flatten(recipe_to_dict(Recipe()))
              if not k.startswith("curriculum.") or k.startswith("curriculum.0.")}
    assert leaves == set(CHANGES) | set(ELSEWHERE), (sorted(leaves - set(CHANGES) - set(ELSEWHERE)),
                                                      sorted(set(CHANGES) | set(ELSEWHERE) - leaves))


@pytest.mark.parametrize("key", sorted(CHANGES))
def test_changing_the_key_changes_what_is_learned(key, tmp_path_factory):
    base, value = CHANGES[key]
    tmp = tmp_path_factory.getbasetemp() / "keys"
    before = _base_weights(base, str(tmp))
    dotted = key.replace("curriculum.", "curriculum.0.")
    after = _weights(_recipe(tmp_path_factory.mktemp("changed"), base, f"{dotted}={value}"))
    same = before.keys() == after.keys() and all(
        before[k].shape == after[k].shape and torch.equal(before[k], after[k]) for k in before)
    assert not same, f"{key}={value} left the learned actor as it was"


def test_the_same_run_twice_learns_the_same_weights(tmp_path):
    """What the test above rests on: without a change, the run is repeated exactly."""
    a, b = _weights(_recipe(tmp_path / "a", "sac_v2")), _weights(_recipe(tmp_path / "b", "sac_v2"))
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_evaluation_keys_change_the_final_evaluation(tmp_path):
    def evaluated(*change: str) -> dict:
        recipe = _recipe(tmp_path / str(abs(hash(change))), "sac_v2", "evaluation.scenarios=[test_unfamiliar]",
                         "evaluation.episodes=3", "evaluation.jitter_radius=2", "evaluation.jitter_heading_deg=5",
                         *change)
        return {name: {k: v for k, v in m.items() if "seconds" not in k} for name, m in train(recipe).evaluation.items()}

    base = evaluated()
    for change in ("evaluation.scenarios=[test_sudden_threat]", "evaluation.episodes=5", "evaluation.mode=stochastic",
                   "evaluation.jitter_radius=6", "evaluation.jitter_heading_deg=15"):
        assert evaluated(change) != base, change
