"""The gymnasium view: API conformance, same numbers as the batched env, TorchRL wrapping."""

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import uavrl  # noqa: F401 - registers the env
from uavrl import make_env


@pytest.mark.parametrize("scenario", ["train_open", "test_sudden_threat", {"target": {"position": [200, 200]}}])
def test_passes_gymnasium_env_checker(scenario):
    env = gymnasium.make("uavrl/RoutePlanning-v0", scenario=scenario, render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    assert env.spec.max_episode_steps is None


def test_spaces_info_and_outcome():
    env = gymnasium.make("uavrl/RoutePlanning-v0", scenario="test_unfamiliar")
    obs, info = env.reset(seed=0)
    assert env.observation_space.shape == (33,) and env.observation_space.contains(obs)
    assert env.observation_space.low[:4].tolist() == [-1] * 4 and env.observation_space.low[4:].tolist() == [0] * 29
    assert info["position"].tolist() == [10.0, 10.0]
    assert info["heading_deg"] == pytest.approx(45.0, abs=1e-4)
    for _ in range(900):
        obs, reward, terminated, truncated, info = env.step(np.zeros(1, dtype=np.float32))
        assert not truncated and np.isfinite(reward)
        if terminated:
            break
    assert terminated and info["outcome"] == "crash"  # straight into the (80, 80) obstacle
    assert np.linalg.norm(info["position"] - 80) < 30 + 1


def test_same_numbers_as_batched_env():
    genv = gymnasium.make("uavrl/RoutePlanning-v0", scenario="train_obstacles").unwrapped
    obs, _ = genv.reset(seed=5)
    benv = make_env("train_obstacles", batch_size=1, seed=5)
    td = benv.reset()
    np.testing.assert_array_equal(obs, td["observation"][0].numpy())
    rng = np.random.default_rng(0)
    for _ in range(50):
        a = rng.uniform(-1, 1, size=1).astype(np.float32)
        obs, r, term, _, _ = genv.step(a)
        td["action"] = torch.as_tensor(a).reshape(1, 1)
        stepped, td = benv.step_and_maybe_reset(td)
        np.testing.assert_array_equal(obs, stepped["next", "observation"][0].numpy())
        assert r == stepped["next", "reward"].item()
        if term:
            break


def test_render_shows_map():
    env = gymnasium.make("uavrl/RoutePlanning-v0", scenario="test_unfamiliar", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (300, 300, 3) and frame.dtype == np.uint8
    # The (80, 80) obstacle is dark, the target red.
    assert frame[300 - 80, 80].tolist() == [40, 40, 40]
    assert frame[300 - 280, 280].tolist() == [220, 30, 30]


def test_torchrl_gymenv_wraps_it():
    from torchrl.envs import GymEnv
    from torchrl.envs.utils import check_env_specs

    env = GymEnv("uavrl/RoutePlanning-v0", scenario="test_unfamiliar")
    check_env_specs(env)
    assert env.rollout(10)["observation"].shape == (10, 33)
