"""The world env: kinematics, collisions, termination, emergent obstacles, resets, seeding."""

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torchrl.envs.utils import check_env_specs, step_mdp

from uavrl import OBSERVATION_LAYOUT, Obstacle, Scenario, Start, Target, UAVWorldEnv, make_env
from uavrl.world.physics import OUTCOME

PAPER = ["train_open", "train_obstacles", "test_unfamiliar", "test_sudden_threat"]


def straight(heading_deg=0.0, start=(10.0, 150.0), obstacles=(), target=(290.0, 290.0)):
    return Scenario(
        start=Start(position=start, heading_deg=heading_deg),
        target=Target(position=target),
        obstacles=tuple(obstacles),
    )


def fly(env, actions):
    """Step env with a list of [N] actions; returns the list of 'next' tds."""
    td = env.reset()
    out = []
    for a in actions:
        td["action"] = torch.as_tensor(a, dtype=torch.float32).reshape(-1, 1).expand(env.batch_size[0], 1).clone()
        td = env.step(td)
        out.append(td["next"].clone())
        td = step_mdp(td)
    return out


@pytest.mark.parametrize("name", PAPER)
@pytest.mark.parametrize("n", [1, 64])
@pytest.mark.parametrize("form", [int, list])
def test_check_env_specs_world_and_stack(name, n, form):
    batch = n if form is int else [n]  # TorchRL's form, batch_size=[N]
    world = UAVWorldEnv(name, batch_size=batch, seed=0)
    assert world.batch_size == torch.Size([n])
    check_env_specs(world)
    env = make_env(name, batch_size=batch, seed=0)
    assert env.batch_size == torch.Size([n])
    check_env_specs(env)


def test_zero_action_moves_exactly_one_per_step():
    env = UAVWorldEnv(straight(0.0), seed=0)
    steps = fly(env, [0.0] * 5)
    xs = [s["position"][0, 0].item() for s in steps]
    assert xs == [11.0, 12.0, 13.0, 14.0, 15.0]
    assert all(s["position"][0, 1].item() == 150.0 for s in steps)
    env = UAVWorldEnv(straight(30.0), seed=0)
    prev = torch.tensor([10.0, 150.0])
    for s in fly(env, [0.0] * 20):
        assert torch.linalg.vector_norm(s["position"][0] - prev).item() == pytest.approx(1.0, abs=1e-5)
        prev = s["position"][0]


def test_full_turn_is_exactly_15_degrees_and_actions_are_clipped():
    env = UAVWorldEnv(straight(0.0), seed=0)
    s = fly(env, [1.0, 1.0, -1.0, 5.0, -7.0])
    h = [math.degrees(x["heading"][0, 0].item()) for x in s]
    assert h == pytest.approx([15.0, 30.0, 15.0, 30.0, 15.0], abs=1e-4)
    # Turn first, then fly along the new heading.
    p = s[0]["position"][0]
    assert p.tolist() == pytest.approx([10 + math.cos(math.radians(15)), 150 + math.sin(math.radians(15))], abs=1e-5)


def test_crash_into_wall_obstacle_and_success():
    env = UAVWorldEnv(straight(180.0, start=(3.0, 150.0)), seed=0)
    s = fly(env, [0.0] * 3)
    assert [x["done"].item() for x in s] == [False, False, True]
    assert s[2]["outcome"].item() == OUTCOME["crash"] and s[2]["reward"].item() == -100.0
    env = UAVWorldEnv(straight(0.0, obstacles=[Obstacle((30.0, 150.0), 5.0)]), seed=0)
    s = fly(env, [0.0] * 20)
    first = next(i for i, x in enumerate(s) if x["done"].item())
    # x = 25 lies on the boundary (|q - c| = r is not inside); x = 26 is inside.
    assert s[first]["position"][0, 0].item() == 26.0
    assert s[first]["outcome"].item() == OUTCOME["crash"]
    env = UAVWorldEnv(straight(0.0, target=(20.0, 150.0)), seed=0)
    s = fly(env, [0.0] * 10)
    first = next(i for i, x in enumerate(s) if x["done"].item())
    assert s[first]["position"][0, 0].item() == 16.0  # |16 - 20| = 4 < 5
    assert s[first]["outcome"].item() == OUTCOME["success"] and s[first]["reward"].item() == 100.0


def test_range_exceeded_is_termination_at_max_steps():
    env = UAVWorldEnv(straight(90.0, start=(150.0, 150.0)), seed=0)
    s = fly(env, [1.0] * 800)  # circling in place
    assert not any(x["done"].item() for x in s[:-1])
    last = s[-1]
    assert last["terminated"].item() and not last["truncated"].item()
    assert last["outcome"].item() == OUTCOME["range_exceeded"] and last["reward"].item() == -100.0
    assert last["range_used"].item() == 1.0


def test_success_and_crash_beat_range_exceeded_on_the_last_step():
    from uavrl import WorldParams

    params = WorldParams(max_steps=10)
    # x = 10 + k: inside the target (|x - 24| < 5) first at k = 10, the last step.
    env = UAVWorldEnv(straight(0.0, target=(24.0, 150.0)), params=params, seed=0)
    s = fly(env, [0.0] * 10)
    assert not s[8]["done"].item() and s[9]["steps"].item() == 10
    assert s[9]["outcome"].item() == OUTCOME["success"] and s[9]["reward"].item() == 100.0
    # Inside a circle first at k = 10 (|x - 24| < 5 at x = 20).
    env = UAVWorldEnv(straight(0.0, obstacles=[Obstacle((24.0, 150.0), 5.0)]), params=params, seed=0)
    s = fly(env, [0.0] * 10)
    assert not s[8]["done"].item() and s[9]["done"].item()
    assert s[9]["outcome"].item() == OUTCOME["crash"] and s[9]["reward"].item() == -100.0
    # On the wall (x = 0) at k = 10.
    env = UAVWorldEnv(straight(180.0, start=(10.0, 150.0)), params=params, seed=0)
    s = fly(env, [0.0] * 10)
    assert not s[8]["done"].item() and s[9]["outcome"].item() == OUTCOME["crash"]
    # All three at once at k = 10: (20, 150) is inside the circle (20, 153) r 3.1 and the
    # target; (19, 150) is in neither.
    sc = straight(0.0, target=(24.0, 150.0), obstacles=[Obstacle((20.0, 153.0), 3.1)])
    s = fly(UAVWorldEnv(sc, params=params, seed=0), [0.0] * 10)
    assert not s[8]["done"].item()
    assert s[9]["outcome"].item() == OUTCOME["crash"] and s[9]["reward"].item() == -100.0
    # Neither: range exceeded.
    s = fly(UAVWorldEnv(straight(0.0), params=params, seed=0), [0.0] * 10)
    assert s[9]["outcome"].item() == OUTCOME["range_exceeded"]


def test_crash_beats_success():
    # A circle overlapping the target: one long step lands inside both.
    from uavrl import WorldParams

    sc = straight(0.0, start=(194.0, 150.0), target=(200.0, 150.0), obstacles=[Obstacle((206.0, 150.0), 3.0)])
    env = UAVWorldEnv(sc, params=WorldParams(step_length=10.0), seed=0)
    s = fly(env, [0.0])
    assert s[0]["position"][0].tolist() == [204.0, 150.0]
    assert s[0]["outcome"].item() == OUTCOME["crash"] and s[0]["reward"].item() == -100.0


def test_emergent_obstacle_appears_at_its_step():
    # x = 10 + k crosses the disc |x - 30| < 5 at k = 16..24, long before step 210.
    sc = straight(0.0, start=(10.0, 150.0), obstacles=[Obstacle((30.0, 150.0), 5.0, appear_at=210)])
    env = UAVWorldEnv(sc, seed=0)
    s = fly(env, [0.0] * 30)
    inside = [abs(x["position"][0, 0].item() - 30.0) < 5.0 for x in s]
    assert sum(inside) == 9 and inside[15] and inside[23]  # it flew through the disc...
    assert not any(x["done"].item() for x in s)  # ...and did not crash
    assert not any(x["obstacle_active"][0, 0].item() for x in s)
    # The same circle present from step 10: the same flight crashes on entering it.
    sc = straight(0.0, start=(10.0, 150.0), obstacles=[Obstacle((30.0, 150.0), 5.0, appear_at=10)])
    s = fly(UAVWorldEnv(sc, seed=0), [0.0] * 30)
    first = next(i for i, x in enumerate(s) if x["done"].item())
    assert first == 15 and s[first]["position"][0, 0].item() == 26.0
    assert s[first]["obstacle_active"][0, 0].item() and s[first]["outcome"].item() == OUTCOME["crash"]
    # Circle around, then be inside when it appears: crash at exactly step 210.
    sc = straight(90.0, start=(100.0, 100.0), obstacles=[Obstacle((100.0, 100.0), 30.0, appear_at=210)])
    env = UAVWorldEnv(sc, seed=0)
    s = fly(env, [1.0] * 215)
    assert s[208]["obstacle_active"].item() is False and not s[208]["done"].item()
    assert s[209]["obstacle_active"].item() is True and s[209]["steps"].item() == 210
    assert s[209]["done"].item() and s[209]["outcome"].item() == OUTCOME["crash"]


def test_partial_reset_keeps_other_rows():
    env = make_env("test_unfamiliar", batch_size=4, seed=0)
    td = env.reset()
    td["action"] = torch.zeros(4, 1)
    for _ in range(3):
        _, td = env.step_and_maybe_reset(td)
        td["action"] = torch.zeros(4, 1)
    before = td.clone()
    reset = torch.tensor([[True], [False], [True], [False]])
    td.set("_reset", reset)
    out = env.reset(td)
    assert out["steps"].squeeze(-1).tolist() == [0, 3, 0, 3]
    for k in ("position", "heading", "observation", "probe_potential"):
        assert torch.equal(out[k][1], before[k][1]) and torch.equal(out[k][3], before[k][3])
    fresh = env.reset()
    assert torch.allclose(out["observation"][0], fresh["observation"][0])


def test_same_seed_same_rollout_bit_for_bit():
    def roll(seed):
        env = make_env("train_obstacles", batch_size=16, seed=seed)
        torch.manual_seed(123)
        return env.rollout(300, break_when_any_done=False)

    a, b, c = roll(7), roll(7), roll(8)
    for key in ("observation", "goal"):
        assert torch.equal(a[key], b[key])
    assert torch.equal(a["next", "reward"], b["next", "reward"])
    assert not torch.equal(a["goal"], c["goal"])


@settings(max_examples=20, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    count=st.integers(0, 6),
    jitter=st.floats(0, 8),
    heading=st.floats(-180, 180),
    emergent=st.booleans(),
)
def test_invariants_over_random_scenarios_and_actions(seed, count, jitter, heading, emergent):
    from uavrl import RandomObstacles

    obstacles = (Obstacle((150.0, 150.0), 15.0, appear_at=20),) if emergent else ()
    sc = Scenario(
        start=Start(position=(40.0, 40.0), heading_deg=heading, jitter_radius=jitter, jitter_heading_deg=10.0),
        target=Target(),
        obstacles=obstacles,
        random_obstacles=RandomObstacles(count=count, head_on=0.3) if count else None,
    )
    env = make_env(sc, batch_size=32, seed=seed)
    gen = torch.Generator().manual_seed(seed)
    td = env.reset()
    low, high = env.observation_spec["observation"].space.low, env.observation_spec["observation"].space.high
    for _ in range(60):
        heading_before = td["heading"].clone()
        td["action"] = torch.rand(32, 1, generator=gen) * 4 - 2
        stepped, td_next = env.step_and_maybe_reset(td)
        nxt = stepped["next"]
        obs = nxt["observation"]
        assert ((obs >= low) & (obs <= high)).all()
        assert torch.isfinite(nxt["reward"]).all()
        live = ~nxt["done"].squeeze(-1)
        pos = nxt["position"][live]
        assert ((pos > 0) & (pos < 300)).all()
        turn = torch.remainder(nxt["heading"] - heading_before + math.pi, 2 * math.pi) - math.pi
        assert (turn.abs() <= math.radians(15) + 1e-5).all()
        td = td_next


def test_observation_layout_and_bounds():
    env = make_env("test_unfamiliar", batch_size=2, seed=0)
    spec = env.observation_spec["observation"]
    assert spec.shape == (2, 33)
    low, high = spec.space.low[0], spec.space.high[0]
    for _, sl, lo, hi in OBSERVATION_LAYOUT:
        assert (low[sl] == lo).all() and (high[sl] == hi).all()
    assert sum(sl.stop - sl.start for _, sl, *_ in OBSERVATION_LAYOUT) == 33


@pytest.mark.parametrize("batch", [4, [4], (4,), torch.Size([4]), np.int64(4)])
def test_batch_size_int_or_torchrl_form(batch):
    assert UAVWorldEnv("train_open", batch_size=batch, seed=0).batch_size == torch.Size([4])
    env = make_env("test_unfamiliar", batch_size=batch, seed=0)
    assert env.reset()["observation"].shape == (4, 33)


def test_batch_size_readme_example():
    env = make_env("test_unfamiliar", batch_size=[4096], seed=0)
    assert env.batch_size == torch.Size([4096]) and env.reset()["observation"].shape == (4096, 33)


@pytest.mark.parametrize(
    "batch", [0, -1, [0], [-3], [2, 3], (2, 3), torch.Size([2, 3]), [], 1.5, [1.5], 4.0, True, [True], "4", None]
)
def test_bad_batch_size(batch):
    with pytest.raises(ValueError, match=r"batch_size: expected an integer >= 1, got "):
        UAVWorldEnv("train_open", batch_size=batch)
    with pytest.raises(ValueError, match=r"batch_size: expected an integer >= 1, got "):
        make_env("train_open", batch_size=batch)


@pytest.mark.cuda
def test_env_on_cuda(cuda_device):
    env = make_env("test_sudden_threat", batch_size=64, device=cuda_device, seed=0)
    check_env_specs(env)
    r = env.rollout(50, break_when_any_done=False)
    assert r["observation"].device.type == "cuda"
