"""The geodesic distance field and the ``shaping: geodesic`` reward: hand-computed
lengths, the exact shortest path as a yardstick, and the reward as the env pays it."""

import math
from pathlib import Path

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torchrl.envs.utils import check_env_specs

from uavrl.pilots.planners import shortest_path
from uavrl.world.geodesic import field_lookup, geodesic_field
from uavrl.world.scenarios import generate_scenario, resolve_scenario
from uavrl.world.stack import make_env
from uavrl.world.transforms import GeodesicProgress

SIZE = (300.0, 300.0)
RECIPES = Path(__file__).resolve().parent.parent / "recipes"


def _field(goal, circles, margin=0.0, cells=100):
    c = torch.tensor([[list(x[:2]) for x in circles]] if circles else [[[0.0, 0.0]]])
    r = torch.tensor([[x[2] for x in circles]] if circles else [[1.0]])
    a = torch.ones_like(r, dtype=torch.bool) if circles else torch.zeros(1, 1, dtype=torch.bool)
    return geodesic_field(torch.tensor([goal]), c, r, a, SIZE, cells=cells, margin=margin)


def _at(field, p):
    return float(field_lookup(field, torch.tensor([p], dtype=torch.float32), SIZE))


@settings(max_examples=40, deadline=None)
@given(st.floats(1, 299), st.floats(1, 299))
def test_with_nothing_in_the_way_it_is_the_straight_line(x, y):
    field = _field([200.0, 220.0], [])
    straight = math.hypot(x - 200.0, y - 220.0)
    assert _at(field, [x, y]) == pytest.approx(straight, rel=0.01, abs=0.5)


def test_round_one_circle_it_is_two_tangents_and_the_arc():
    # Start (50, 150), goal (250, 150), a circle of radius 40 at (150, 150) between them:
    # each tangent is sqrt(100^2 - 40^2) long and the arc between the tangent points
    # spans pi - 2 acos(40 / 100).
    exact = 2 * math.sqrt(100**2 - 40**2) + 40 * (math.pi - 2 * math.acos(0.4))  # 216.22
    field = _field([250.0, 150.0], [(150.0, 150.0, 40.0)])
    assert _at(field, [50.0, 150.0]) == pytest.approx(exact, rel=0.01)
    assert _at(field, [50.0, 150.0]) > 200.0 + 10  # not the straight line through it


@pytest.mark.parametrize("seed", range(4))
def test_it_agrees_with_the_exact_shortest_path_on_random_maps(seed):
    s = generate_scenario(seed)
    circles = [(*o.center, o.radius) for o in s.obstacles if o.appear_at == 0]
    exact, _ = shortest_path(s.start.position, s.target.position, circles)
    field = _field(list(s.target.position), circles)
    assert _at(field, list(s.start.position)) == pytest.approx(exact, rel=0.015)


def test_a_maps_field_is_the_same_solved_alone_or_beside_others():
    """What the memo relies on: fields solved in one batch, bit for bit those solved one
    at a time (random maps, and an open one that sees the goal from everywhere)."""
    maps = [generate_scenario(seed) for seed in range(3)]
    k = max(len(s.obstacles) for s in maps)
    goal = torch.tensor([list(s.target.position) for s in maps] + [[150.0, 150.0]])
    centers = torch.zeros(4, k, 2)
    radii = torch.ones(4, k)
    active = torch.zeros(4, k, dtype=torch.bool)
    for i, s in enumerate(maps):
        for j, o in enumerate(s.obstacles):
            centers[i, j], radii[i, j], active[i, j] = torch.tensor(o.center), o.radius, True
    together = geodesic_field(goal, centers, radii, active, SIZE, margin=5.0)
    for i in range(4):
        alone = geodesic_field(goal[i:i + 1], centers[i:i + 1], radii[i:i + 1], active[i:i + 1], SIZE, margin=5.0)
        assert torch.equal(together[i:i + 1], alone), i


def test_a_margin_makes_the_route_keep_clear_and_longer():
    tight = _field([250.0, 150.0], [(150.0, 150.0, 40.0)])
    clear = _field([250.0, 150.0], [(150.0, 150.0, 40.0)], margin=5.0)
    # The shortest route with a margin of 5 goes round a circle of radius 45 instead.
    exact45 = 2 * math.sqrt(100**2 - 45**2) + 45 * (math.pi - 2 * math.acos(0.45))
    assert _at(clear, [50.0, 150.0]) == pytest.approx(exact45, rel=0.01)
    assert _at(clear, [50.0, 150.0]) > _at(tight, [50.0, 150.0])
    # Inside the circle the field is finite, and leaving it pays.
    assert math.isfinite(_at(clear, [150.0, 150.0]))
    assert _at(clear, [150.0, 150.0]) > _at(clear, [150.0, 200.0])


def test_the_env_pays_the_decrease_of_the_distance_less_r0():
    env = make_env("test_unfamiliar", batch_size=[3], seed=0, shaping="geodesic", reward_baseline=0.5)
    check_env_specs(env)
    circles = [(*o.center, o.radius) for o in resolve_scenario("test_unfamiliar").obstacles]
    field = _field([280.0, 280.0], circles, margin=5.0).expand(3, -1, -1)
    td = env.reset()
    for t in range(40):
        td["action"] = torch.tensor([[1.0], [-0.4], [0.0]]) * (1 if t < 20 else -1)
        out = env.step(td)
        d0 = field_lookup(field, out["position"], SIZE).squeeze(-1)
        d1 = field_lookup(field, out["next", "position"], SIZE).squeeze(-1)
        paid = out["next", "reward"].squeeze(-1)
        flying = ~out["next", "done"].squeeze(-1)
        assert paid[flying].tolist() == pytest.approx((d0 - d1 - 0.5)[flying].tolist(), abs=1e-4)
        td = out["next"].clone()


def test_the_field_follows_a_circle_that_appears_and_a_batch_indexed_apart():
    """Test II's threat appears at step 210: from that step on, the field routes round
    it; the cache serves a batch of other rows (evaluation's compaction) right."""
    reward = GeodesicProgress(SIZE, margin=0.0)
    env = make_env("test_sudden_threat", batch_size=[2], seed=0)
    td = env.reset()
    before = reward.fields(td).clone()
    td["steps"] = torch.full_like(td["steps"], 210)
    active = td["obstacle_active"].clone()
    active[:, -1] = True  # the threat, as the world marks it on its step
    td["obstacle_active"] = active
    after = reward.fields(td)
    inside = [175.0, 175.0]  # the threat's centre (radius 20): dear to leave once it is there
    assert _at(after[:1], inside) > _at(before[:1], inside) + 20.0
    assert bool((after >= before - 1e-4).all())  # a circle more never shortens a route
    one = td[1:]
    assert torch.equal(reward.fields(one), after[1:])


# --- env.attraction: geodesic (the field's attraction round the circles) -------------


def _probes(attraction: str, position, heading_deg: float, scenario="test_unfamiliar"):
    from dataclasses import replace

    from uavrl.world.scenarios import Start

    sc = resolve_scenario(scenario)
    sc = replace(sc, start=Start(position=tuple(position), heading_deg=heading_deg))
    env = make_env(sc, batch_size=[1], seed=0, attraction=attraction, keep_parts=True)
    return env.reset()["probe_potential"][0]


def test_in_open_space_the_geodesic_attraction_is_the_papers():
    """Where the goal is in sight of every probe, the distance round the circles is the
    straight line: the two fields agree (to the grid's bilinear error)."""
    paper = _probes("paper", (250.0, 150.0), 80.0)  # the goal (280, 280) is 45 from (220, 220)'s line
    geo = _probes("geodesic", (250.0, 150.0), 80.0)
    assert geo.tolist() == pytest.approx(paper.tolist(), abs=0.05)


def test_behind_a_circle_the_field_slopes_round_it():
    """At (40, 45), heading 45 deg, test I's first circle (80, 80), r 30, lies ahead and the
    goal (280, 280) straight beyond it. No probe feels repulsion (the circle is 23 away,
    the walls 40). The paper's field falls fastest straight ahead, at the circle; the
    geodesic one falls fastest to the left, along the tangent round the circle's left
    side: from (40, 45) the tangents to the circle grown by the margin 5 leave at
    41.2 +- 41.1 deg, i.e. 37 deg left of the heading or 45 deg right, and left is shorter."""
    far = [5 * k for k in range(1, 6)]  # the 5-unit probe of each direction (-90 ... +90)
    paper = _probes("paper", (40.0, 45.0), 45.0)
    geo = _probes("geodesic", (40.0, 45.0), 45.0)
    assert int(paper[far].argmin()) == 2  # straight ahead
    assert int(geo[far].argmin()) == 3  # 45 deg left
    # and the left probe's drop is about a step times cos(45 - 37 deg) (attraction k_att / 2 = 1)
    assert float(geo[0] - geo[far[3]]) == pytest.approx(5 * math.cos(math.radians(8.0)), abs=0.4)


def test_the_papers_reward_on_the_geodesic_field_pays_the_decrease_of_d():
    """Same route, two envs: the rewards differ by exactly the difference of what the two
    attractions pay (the repulsion is the same), and the geodesic part is D_t - D_{t+1}."""
    envs = [make_env("test_unfamiliar", batch_size=[2], seed=0, attraction=a, keep_parts=True)
            for a in ("paper", "geodesic")]
    for env in envs:
        check_env_specs(env)
    circles = [(*o.center, o.radius) for o in resolve_scenario("test_unfamiliar").obstacles]
    field = _field([280.0, 280.0], circles, margin=5.0).expand(2, -1, -1)
    goal = torch.tensor([280.0, 280.0])
    tds = [env.reset() for env in envs]
    for t in range(30):
        outs = []
        for env, td in zip(envs, tds, strict=True):
            td["action"] = torch.tensor([[0.6], [-0.3]]) * (1 if t < 12 else -1)
            outs.append(env.step(td))
        p0, p1 = outs[0]["position"], outs[0]["next", "position"]
        assert torch.equal(p1, outs[1]["next", "position"])
        line = (p0 - goal).norm(dim=-1) - (p1 - goal).norm(dim=-1)
        geo = field_lookup(field, p0, SIZE).squeeze(-1) - field_lookup(field, p1, SIZE).squeeze(-1)
        diff = outs[1]["next", "reward"].squeeze(-1) - outs[0]["next", "reward"].squeeze(-1)
        assert diff.tolist() == pytest.approx((geo - line).tolist(), abs=1e-3)
        tds = [o["next"].clone() for o in outs]


def test_the_memo_solves_each_map_once():
    """A batch of many UAVs on one map solves one field; its shrinking sub-batches (the
    evaluation's compaction) solve nothing; a partial reset on random maps solves only
    the new maps."""
    from uavrl.world.geodesic import GeodesicFields

    env = make_env("test_unfamiliar", batch_size=[64], seed=0, attraction="geodesic")
    memo = env.transform[0].geodesic
    assert isinstance(memo, GeodesicFields)
    td = env.reset()
    assert memo.solved == 1
    sub = make_env("test_unfamiliar", batch_size=[5], seed=0, attraction="geodesic", geodesic=memo)
    assert sub.transform[0].geodesic is memo
    sub.reset()
    assert memo.solved == 1
    env.rollout(5, tensordict=td, auto_reset=False)
    assert memo.solved == 1
    rnd = make_env(generate_scenario(3), batch_size=[4], seed=0, attraction="geodesic")
    rnd.reset()
    assert rnd.transform[0].geodesic.solved == 1  # one map for all four rows
    # maps drawn per episode: four maps, then a reset of one row draws and solves one more
    per_episode = make_env(str(RECIPES / "maps" / "random-four.yaml"), batch_size=[4], seed=0, attraction="geodesic")
    td = per_episode.reset()
    memo = per_episode.transform[0].geodesic
    assert memo.solved == 4
    td["_reset"] = torch.tensor([[True], [False], [False], [False]])
    per_episode.reset(td)
    assert memo.solved == 5


def test_a_full_memo_forgets_the_least_recently_used_maps_never_those_in_use():
    from uavrl.world.geodesic import GeodesicFields

    goal = torch.tensor([[250.0, 250.0]] * 3)
    centers = torch.tensor([[[100.0 + 30 * i, 120.0]] for i in range(3)])
    radii = torch.full((3, 1), 20.0)
    active = torch.ones(3, 1, dtype=torch.bool)
    memo = GeodesicFields(SIZE, memo=3)
    memo.maps(goal, centers, radii, active)  # full: three maps
    active[2] = False  # row 2's circle is gone: a fourth map, with the first two still in use
    fields, rows = memo.maps(goal, centers, radii, active)
    fresh = GeodesicFields(SIZE).fields(goal, centers, radii, active)
    assert torch.equal(fields[rows], fresh) and memo.solved == 4 and len(memo._memo) == 3
    memo.maps(goal[:1], centers[:1], radii[:1], active[:1])  # row 0's map, in the memo: nothing solved
    assert memo.solved == 4


def test_fields_of_another_map_or_margin_are_refused():
    from uavrl.world.geodesic import GeodesicFields

    with pytest.raises(ValueError, match=r"geodesic: fields of a \(300.0, 300.0\) map with margin 2.0 by the 'stencil' "
                                         r"solver, but this env's map is \(300.0, 300.0\), its geodesic_margin 5.0"):
        make_env("test_unfamiliar", attraction="geodesic", geodesic=GeodesicFields(SIZE, margin=2.0))
    with pytest.raises(ValueError, match=r"by the 'stencil' solver, .* and its geodesic_solver 'tangent'"):
        make_env("test_unfamiliar", attraction="geodesic", geodesic=GeodesicFields(SIZE), geodesic_solver="tangent")
    with pytest.raises(ValueError, match=r"fields of a \(200.0, 300.0\) map"):
        make_env("test_unfamiliar", attraction="geodesic", geodesic=GeodesicFields((200.0, 300.0)))


def test_attraction_is_checked():
    with pytest.raises(ValueError, match=r"attraction: expected one of \['paper', 'geodesic'\], got 'road'"):
        make_env("test_unfamiliar", attraction="road")


def test_recipe_keys_reach_the_training_and_evaluation_envs():
    """env.attraction from a recipe: the training env's probes and the evaluation's env
    both attract round the circles (grown by the default margin, 5)."""
    from uavrl.config.recipes import load_recipe
    from uavrl.learning.train import make_train_env

    r = load_recipe(RECIPES / "best-sac.yaml", ["env.attraction=geodesic"])
    train_env = make_train_env(r, r.curriculum[1], seed=0)
    probes = next(t for t in train_env.transform if hasattr(t, "geodesic"))
    assert probes.geodesic is not None and probes.geodesic.margin == 5.0
    ev = make_env("test_unfamiliar", batch_size=[1], seed=0, keep_parts=True, **r.env.env_kwargs(reward=False))
    assert ev.transform[1].geodesic.margin == 5.0
    assert float(ev.reset()["probe_potential"][0, 0]) == pytest.approx(float(_probes("geodesic", (10.0, 10.0), 45.0)[0]))
