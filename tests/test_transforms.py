"""The APF transforms: hand values, the full stack against the plain reference, and a foreign env."""

import math

import numpy as np
import pytest
import reference
import torch
from conftest import obstacles_of
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from uavrl import Obstacle, RandomObstacles, Scenario, Start, Target, make_env
from uavrl.world.transforms import (
    BodyFrame,
    PotentialFieldNorm,
    PotentialProbes,
    PotentialReward,
    body_frame,
    minmax_normalise,
    nearest_obstacle_point,
    probe_offsets,
    probe_points,
)


def test_probe_order_and_geometry():
    off = probe_offsets()
    assert off.shape == (26, 2)
    assert off[0].tolist() == [0.0, 0.0]
    # heading +y: forward is +y, right (-90 deg) is +x.
    pts = probe_points(torch.tensor([[0.0, 0.0]]), torch.tensor([[math.pi / 2]]), off.float())[0]
    assert pts[1].tolist() == pytest.approx([1.0, 0.0], abs=1e-6)  # -90 deg, distance 1
    assert pts[5].tolist() == pytest.approx([5.0, 0.0], abs=1e-6)  # -90 deg, distance 5
    assert pts[13].tolist() == pytest.approx([0.0, 3.0], abs=1e-6)  # 0 deg, distance 3
    assert pts[25].tolist() == pytest.approx([-5.0, 0.0], abs=1e-5)  # +90 deg (left), distance 5
    assert pts[6].tolist() == pytest.approx([math.sqrt(0.5), math.sqrt(0.5)], abs=1e-6)  # -45 deg


def test_probe_spacing_follows_the_step_length():
    """Probes lie at l, 2l, ..., 5l along each direction (paper-spec section 3), l the
    world's step length, in make_env as in apf_transforms."""
    from uavrl import WorldParams, apf_transforms

    probes = apf_transforms((300.0, 300.0), probe_spacing=2.0)[0]
    assert torch.linalg.vector_norm(probes.offsets, dim=-1)[:6].tolist() == pytest.approx([0, 2, 4, 6, 8, 10])
    sc = Scenario(start=Start(position=(100.0, 150.0), heading_deg=30.0), target=Target(position=(280.0, 280.0)),
                  obstacles=(Obstacle((112.0, 160.0), 4.0),))
    env = make_env(sc, world=WorldParams(step_length=2.0), seed=0)
    td = env.reset()
    q, h = (100.0, 150.0), math.radians(30.0)
    pts = probe_points(td["position"], td["heading"], env.transform[0].offsets)[0]
    ahead = [math.dist(q, p) for p in pts[11:16].tolist()]  # 0 deg: 2, 4, 6, 8, 10 ahead
    assert ahead == pytest.approx([2.0, 4.0, 6.0, 8.0, 10.0], abs=1e-4)
    obstacles = [(112.0, 160.0, 4.0, 0)]
    expected = [reference.potential(p, (280.0, 280.0), obstacles, 0, (300.0, 300.0)) for p in reference.probes(q, h, 2.0)]
    np.testing.assert_allclose(td["probe_potential"][0].numpy(), expected, rtol=1e-5)
    ref_obs = reference.observation(q, h, (280.0, 280.0), obstacles, 0, (300.0, 300.0), spacing=2.0)
    np.testing.assert_allclose(td["observation"][0].numpy(), ref_obs, atol=2e-4)


def test_minmax_normalise():
    u = torch.tensor([[2.0, 4.0, 3.0], [5.0, 5.0, 5.0]])
    assert minmax_normalise(u).tolist() == [[0.0, 1.0, 0.5], [0.0, 0.0, 0.0]]


def test_body_frame_hand_values():
    pos = torch.tensor([[10.0, 10.0]])
    # Heading +x: a point ahead is +y', a point to the left (+y in the world) is -x'.
    h = torch.tensor([[0.0]])
    assert body_frame(torch.tensor([[20.0, 10.0]]), pos, h, 10.0).tolist() == [[0.0, 1.0]]
    assert body_frame(torch.tensor([[10.0, 15.0]]), pos, h, 10.0)[0].tolist() == pytest.approx([-0.5, 0.0])
    # Heading +y: a point at +x is to the right.
    h = torch.tensor([[math.pi / 2]])
    assert body_frame(torch.tensor([[15.0, 10.0]]), pos, h, 10.0)[0].tolist() == pytest.approx([0.5, 0.0], abs=1e-6)


def test_nearest_obstacle_point_circles_and_walls():
    pos = torch.tensor([[50.0, 100.0]])
    c = torch.tensor([[[80.0, 100.0]]])
    r = torch.tensor([[10.0]])
    on = torch.tensor([[True]])
    # Circle boundary 20 away beats the left wall 50 away.
    assert nearest_obstacle_point(pos, c, r, on, (300.0, 300.0)).tolist() == [[70.0, 100.0]]
    # Absent circle: the nearest wall (x = 0).
    assert nearest_obstacle_point(pos, c, r, ~on, (300.0, 300.0)).tolist() == [[0.0, 100.0]]
    # Nothing at all: the position itself.
    assert nearest_obstacle_point(pos, c, r, ~on, None).tolist() == [[50.0, 100.0]]


def _compare_with_reference(scenario, seed, steps, n=8):
    """Every row of every step against the reference; returns what was compared: the
    number of (row, step) pairs, how many of them had an emergent obstacle present, and
    the distinct maps flown."""
    env = make_env(scenario, batch_size=n, seed=seed)
    size = env.base_env.size
    gen = torch.Generator().manual_seed(seed)
    td = env.reset()
    checked, emergent, maps = 0, 0, set()
    for _ in range(steps):
        td["action"] = torch.rand(n, 1, generator=gen) * 2.4 - 1.2
        stepped, nxt_td = env.step_and_maybe_reset(td)
        nxt = stepped["next"]
        for i in range(n):
            obstacles = obstacles_of(td, i)
            goal = tuple(td["goal"][i].tolist())
            q, h, t = tuple(td["position"][i].tolist()), td["heading"][i].item(), td["steps"][i].item()
            maps.add(tuple(obstacles))
            emergent += any(0 < o[3] <= t for o in obstacles)  # an emergent obstacle present in this state
            # Observation of the current state.
            ref_obs = reference.observation(q, h, goal, obstacles, t, size)
            np.testing.assert_allclose(td["observation"][i].numpy(), ref_obs, atol=2e-4, rtol=1e-4)
            # Physics and reward of the step.
            a = td["action"][i].item()
            q2, h2, t2, outcome, world_r = reference.step(q, h, a, goal, 5.0, obstacles, t, size)
            np.testing.assert_allclose(nxt["position"][i].numpy(), q2, atol=1e-4)
            u_t = reference.potential(q, goal, obstacles, t, size)
            u_t1 = reference.potential(tuple(nxt["position"][i].tolist()), goal, obstacles, t2, size)
            expected = u_t - u_t1 - 0.5 + world_r
            assert nxt["reward"][i].item() == pytest.approx(expected, abs=2e-3), (i, t)
            names = {0: None, 1: "success", 2: "crash", 3: "range_exceeded"}
            assert names[nxt["outcome"][i].item()] == outcome
            checked += 1
        td = nxt_td
    return checked, emergent, len(maps)


@pytest.mark.parametrize("name", ["train_open", "train_obstacles", "test_unfamiliar", "test_sudden_threat"])
def test_stack_matches_reference_on_paper_scenarios(name):
    checked, _, maps = _compare_with_reference(name, seed=1, steps=40)
    assert checked == 320 and maps >= 1


def test_stack_matches_reference_through_the_emergent_obstacle():
    # Start next to the emergent obstacle so that it appears within the rollout.
    sc = Scenario(
        start=Start(position=(150.0, 130.0), heading_deg=90.0, jitter_radius=3.0, jitter_heading_deg=20.0),
        target=Target(position=(280.0, 280.0)),
        obstacles=(Obstacle((80.0, 80.0), 30.0), Obstacle((175.0, 175.0), 20.0, appear_at=12)),
    )
    checked, emergent, _ = _compare_with_reference(sc, seed=2, steps=30)
    assert checked == 240 and emergent >= 8 * 10  # every row, for most steps after step 12


def test_stack_matches_reference_on_unseen_random_maps():
    sc = Scenario(
        size=(400.0, 250.0),
        start=Start(position=(20.0, 30.0), heading_deg=10.0, jitter_radius=5.0),
        target=Target(clearance=8.0),
        random_obstacles=RandomObstacles(count=6, radius=(8.0, 25.0), clearance=5.0, head_on=0.5),
    )
    checked, _, maps = _compare_with_reference(sc, seed=3, steps=40)
    assert checked == 320 and maps >= 8  # each row its own random map (more after resets)


def test_emergent_obstacle_step_pays_for_its_appearance():
    sc = Scenario(
        start=Start(position=(150.0, 140.0), heading_deg=0.0),
        target=Target(position=(280.0, 280.0)),
        obstacles=(Obstacle((150.0, 160.0), 10.0, appear_at=3),),
    )
    env = make_env(sc, seed=0)
    td = env.reset()
    rewards = []
    for _ in range(4):
        td["action"] = torch.zeros(1, 1)
        td = env.step(td)
        rewards.append(td["next", "reward"].item())
        td = step_mdp(td)
    # U_t is the world before the obstacle appeared, U_{t+1} the world with it.
    goal = (280.0, 280.0)
    u2 = math.dist((152.0, 140.0), goal)
    u3 = math.dist((153.0, 140.0), goal) + 0.2 * math.exp(-0.24 * (math.dist((153.0, 140.0), (150.0, 160.0)) - 10 - 15))
    assert rewards[2] == pytest.approx(u2 - u3 - 0.5, abs=1e-3)
    assert rewards[1] == pytest.approx(math.dist((151.0, 140.0), goal) - u2 - 0.5, abs=1e-3)


class TinyPointEnv(EnvBase):
    """A foreign env: a holonomic point, not the UAV world. It exposes only the keys
    the transforms name (position, heading, goal, obstacle circles) and a zero reward."""

    def __init__(self, n=3):
        super().__init__(batch_size=torch.Size([n]))
        b = (n,)
        self.observation_spec = Composite(
            pos=Unbounded((*b, 2)),
            yaw=Unbounded((*b, 1)),
            target=Unbounded((*b, 2)),
            rocks=Unbounded((*b, 1, 2)),
            rock_r=Unbounded((*b, 1)),
            rock_on=Bounded(0, 1, (*b, 1), dtype=torch.bool),
            shape=b,
        )
        self.action_spec = Bounded(-1.0, 1.0, (*b, 2))
        self.reward_spec = Unbounded((*b, 1))

    def _obs(self, pos, yaw):
        n = self.batch_size[0]
        return TensorDict(
            pos=pos,
            yaw=yaw,
            target=torch.tensor([[5.0, 5.0]]).expand(n, 2),
            rocks=torch.tensor([[[2.0, 2.0]]]).expand(n, 1, 2),
            rock_r=torch.ones(n, 1),
            rock_on=torch.ones(n, 1, dtype=torch.bool),
            batch_size=self.batch_size,
        )

    def _reset(self, td=None, **kw):
        n = self.batch_size[0]
        out = self._obs(torch.zeros(n, 2), torch.zeros(n, 1))
        out["done"] = torch.zeros(n, 1, dtype=torch.bool)
        out["terminated"] = torch.zeros(n, 1, dtype=torch.bool)
        return out

    def _step(self, td):
        pos = td["pos"] + 0.1 * td["action"]
        out = self._obs(pos, torch.atan2(td["action"][:, 1:], td["action"][:, :1]))
        n = self.batch_size[0]
        out["reward"] = torch.zeros(n, 1)
        out["done"] = torch.zeros(n, 1, dtype=torch.bool)
        out["terminated"] = torch.zeros(n, 1, dtype=torch.bool)
        return out

    def _set_seed(self, seed):
        pass


def test_transforms_work_on_a_foreign_env():
    keys = ("pos", "yaw", "target", "rocks", "rock_r", "rock_on")
    env = TransformedEnv(
        TinyPointEnv(),
        PotentialProbes(map_size=None, in_keys=keys, out_key="u"),
    )
    env.append_transform(PotentialReward(baseline=0.0, potential_key="u"))
    env.append_transform(PotentialFieldNorm(in_key="u", out_key="u_norm"))
    env.append_transform(BodyFrame(10.0, point_key="target", out_key="target_body", position_key="pos", heading_key="yaw"))
    check_env_specs(env)
    td = env.reset()
    td["action"] = torch.tensor([[1.0, 0.0]] * 3)
    out = env.step(td)["next"]
    assert out["u"].shape == (3, 26) and out["u_norm"].shape == (3, 26)
    # Potential at the point's own position: attractive |q - g| plus the rock's repulsion.
    q = (0.1, 0.0)
    u = math.dist(q, (5, 5)) + 0.2 * math.exp(-0.24 * (math.dist(q, (2, 2)) - 1 - 15))
    assert out["u"][0, 0].item() == pytest.approx(u, rel=1e-5)
    u0 = math.dist((0, 0), (5, 5)) + 0.2 * math.exp(-0.24 * (math.dist((0, 0), (2, 2)) - 1 - 15))
    assert out["reward"][0, 0].item() == pytest.approx(u0 - u, abs=1e-4)
    assert out["target_body"][0].tolist() == pytest.approx([-0.5, 0.49], abs=1e-5)  # heading +x: the goal is 4.9 ahead, 5 to the left


def test_turn_penalty_charges_the_commanded_turn():
    plain = make_env("test_unfamiliar", batch_size=4, seed=0)
    penal = make_env("test_unfamiliar", batch_size=4, seed=0, turn_penalty=0.3)
    a = torch.tensor([[0.0], [0.5], [-1.0], [3.0]])
    r = []
    for env in (plain, penal):
        td = env.reset()
        td["action"] = a
        r.append(env.step(td)["next", "reward"])
    assert (r[0] - r[1]).squeeze(-1).tolist() == pytest.approx([0.0, 0.15, 0.3, 0.3], abs=1e-5)


def _two_steps(env, actions):
    """Rewards of two steps with the given actions (rows of one batch)."""
    td = env.reset()
    rewards = []
    for a in actions:
        td["action"] = a
        td = env.step(td)
        rewards.append(td["next", "reward"].squeeze(-1))
        td = step_mdp(td)
    return rewards, td


def test_action_rate_penalty_charges_the_change_of_turn_not_the_turn():
    plain = make_env("test_unfamiliar", batch_size=[3], seed=0)
    penal = make_env("test_unfamiliar", batch_size=[3], seed=0, action_rate_penalty=0.5)
    check_env_specs(penal)
    actions = [torch.tensor([[0.5], [-0.2], [1.0]]), torch.tensor([[0.5], [0.3], [2.0]])]
    (p1, p2), _ = _two_steps(plain, actions)
    (q1, q2), td = _two_steps(penal, actions)
    # First step: a_{t-1} = 0 after the reset; second: |0.5-0.5|, |0.3+0.2|, |1-1| (clamped to the bounds).
    assert (p1 - q1).tolist() == pytest.approx([0.25, 0.1, 0.5], abs=1e-5)
    assert (p2 - q2).tolist() == pytest.approx([0.0, 0.25, 0.0], abs=1e-5)
    assert td["prev_action"].squeeze(-1).tolist() == pytest.approx([0.5, 0.3, 1.0])
    assert td["observation"].shape == (3, 33)  # the observation stays the paper's
    # A reset starts the previous action again from 0.
    assert penal.reset()["prev_action"].abs().sum() == 0


def test_squared_action_rate_penalty_charges_chatter_more_than_a_ramp():
    plain = make_env("test_unfamiliar", batch_size=[3], seed=0)
    penal = make_env("test_unfamiliar", batch_size=[3], seed=0, action_rate_penalty=2.0, action_rate_power=2.0)
    check_env_specs(penal)
    # UAV 0 ramps (0.2, 0.4), UAV 1 chatters (0.7, -0.7), UAV 2 holds (1, clamped 2 -> 1).
    actions = [torch.tensor([[0.2], [0.7], [1.0]]), torch.tensor([[0.4], [-0.7], [2.0]])]
    (p1, p2), _ = _two_steps(plain, actions)
    (q1, q2), _ = _two_steps(penal, actions)
    # 2 * (a_t - a_{t-1})^2: from 0 after the reset, then 0.2^2, 1.4^2 and 0.
    assert (p1 - q1).tolist() == pytest.approx([0.08, 0.98, 2.0], abs=1e-5)
    assert (p2 - q2).tolist() == pytest.approx([0.08, 3.92, 0.0], abs=1e-5)
    with pytest.raises(ValueError, match="power"):
        make_env("test_unfamiliar", batch_size=[1], action_rate_penalty=1.0, action_rate_power=0.5)


def test_potential_shaping_is_gamma_discounted_and_zero_at_termination():
    gamma = 0.9
    env = make_env("test_unfamiliar", batch_size=[2], seed=0, shaping="potential", shaping_gamma=gamma, keep_parts=True)
    plain = make_env("test_unfamiliar", batch_size=[2], seed=0, keep_parts=True)
    check_env_specs(env)
    td = env.reset()
    td["action"] = torch.tensor([[0.3], [-1.0]])
    out = env.step(td)
    u0, u1 = out["probe_potential"][:, 0], out["next", "probe_potential"][:, 0]
    assert out["next", "reward"].squeeze(-1).tolist() == pytest.approx((u0 - gamma * u1 - 0.5).tolist(), rel=1e-5)
    td = plain.reset()
    td["action"] = torch.tensor([[0.3], [-1.0]])
    paper = plain.step(td)["next", "reward"].squeeze(-1)
    assert paper.tolist() == pytest.approx((u0 - u1 - 0.5).tolist(), rel=1e-5)
    # Phi of a terminal state is 0: the last reward is U_t - R_0 (plus the world's R_ar / R_de).
    from uavrl.world.transforms import PotentialShaping

    now = TensorDict({"probe_potential": torch.full((2, 26), 120.0)}, [2])
    nxt = TensorDict(
        {"probe_potential": torch.full((2, 26), 100.0), "terminated": torch.tensor([[True], [False]]), "reward": torch.zeros(2, 1)},
        [2],
    )
    r = PotentialShaping(gamma)._step(now, nxt)["reward"].squeeze(-1)
    assert r.tolist() == pytest.approx([120.0 - 0.5, 120.0 - 90.0 - 0.5])
    with pytest.raises(ValueError, match="gamma"):
        PotentialShaping(0.0)
