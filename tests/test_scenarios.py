"""Scenarios: the paper's four, YAML loading, validation, the generators."""

import dataclasses
import math
import warnings
from pathlib import Path

import pytest
import torch
import yaml
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from uavrl import UAVWorldEnv
from uavrl.world.env import NEVER
from uavrl.world.scenarios import (
    PAPER_SCENARIOS,
    Obstacle,
    RandomObstacles,
    Scenario,
    ScenarioError,
    Start,
    Target,
    generate_scenario,
    get_scenario,
    load_scenario,
    sample_obstacles,
    sample_targets,
    scenario_from_mapping,
)


def test_paper_scenarios():
    assert set(PAPER_SCENARIOS) == {"train_open", "train_obstacles", "test_unfamiliar", "test_sudden_threat"}
    assert get_scenario("train_open").obstacles == ()
    assert get_scenario("train_open").target.random
    t2 = get_scenario("train_obstacles")
    assert sorted(o.center for o in t2.obstacles) == [(100, 100), (100, 200), (200, 100), (200, 200)]
    assert all(o.radius == 30 for o in t2.obstacles)
    s = get_scenario("test_sudden_threat")
    assert s.target.position == (280.0, 280.0) and s.target.radius == 5
    emergent = [o for o in s.obstacles if o.appear_at > 0]
    assert len(emergent) == 1 and emergent[0].center == (175, 175) and emergent[0].radius == 20
    assert emergent[0].appear_at == 210
    assert s.start.position == (10.0, 10.0) and s.start.heading_deg == 45.0
    assert sorted(o.center for o in get_scenario("test_unfamiliar").obstacles) == [
        (80, 80), (115, 175), (175, 115), (220, 220)
    ]


YAML = """
size: [300, 300]
start: {position: [10, 10], heading_deg: 45, jitter: {radius: 2, heading_deg: 5}}
target: {position: [280, 280], radius: 5}
obstacles:
  - {center: [80, 80], radius: 30}
  - {center: [175, 175], radius: 20, appear_at: 210}
"""


def test_load_yaml_mapping_and_file(tmp_path):
    s = scenario_from_mapping(yaml.safe_load(YAML))
    assert s.start.jitter_radius == 2 and s.start.jitter_heading_deg == 5
    assert s.obstacles[1].appear_at == 210
    path = tmp_path / "map.yaml"
    path.write_text(YAML)
    f = load_scenario(path)
    assert f.name == "map" and f.obstacles == s.obstacles
    r = scenario_from_mapping({"target": {"random": True, "radius": 5, "clearance": 10}})
    assert r.target.random and r.target.clearance == 10


@pytest.mark.parametrize(
    "patch, field",
    [
        ({"obstacles": [{"center": [400, 80], "radius": 30}]}, "obstacles[0].center"),
        ({"obstacles": [{"center": [80, 80], "radius": 0}]}, "obstacles[0].radius"),
        ({"obstacles": [{"center": [80, 80], "radius": -3}]}, "obstacles[0].radius"),
        ({"obstacles": [{"center": [12, 12], "radius": 10}]}, "start.position"),
        ({"start": {"position": [0, 10]}}, "start.position"),
        ({"start": {"position": [-5, 10]}}, "start.position"),
        ({"target": {"position": [300, 280]}}, "target.position"),
        ({"target": {"position": [85, 85]}, "obstacles": [{"center": [80, 80], "radius": 30}]}, "target.position"),
        ({"target": {"random": True, "clearance": 200}}, "target"),
        ({"target": {"radius": 0, "position": [200, 200]}}, "target.radius"),
        ({"obstacles": [{"center": [80, 80], "radius": "big"}]}, "obstacles[0].radius"),
        ({"obstacles": [{"center": [80, 80]}]}, "obstacles[0].radius"),
        ({"obstacles": [{"centre": [80, 80], "radius": 3}]}, "obstacles[0].centre"),
        ({"sise": [300, 300]}, "sise"),
        ({"size": [300]}, "size"),
    ],
)
def test_validation_names_the_field(patch, field):
    with pytest.raises(ScenarioError) as err:
        scenario_from_mapping(patch, "maps/bad.yaml")
    assert f"maps/bad.yaml: {field}" in str(err.value)


def test_unknown_name_and_missing_file(tmp_path):
    with pytest.raises(ScenarioError, match="unknown name 'nope'"):
        get_scenario("nope")
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario(tmp_path / "missing.yaml")


def test_generate_scenario_is_seeded_and_valid():
    a, b, c = generate_scenario(3), generate_scenario(3), generate_scenario(4)
    assert a == b and a != c
    assert 1 <= len(a.obstacles) <= 4
    for s in (a, c):
        for o in s.obstacles:
            assert math.dist(o.center, s.start.position) > o.radius
            assert math.dist(o.center, s.target.position) > o.radius + s.target.radius


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), count=st.integers(1, 8), clearance=st.floats(0, 20))
def test_random_layouts_and_targets_obey_the_rules(seed, count, clearance):
    gen = torch.Generator().manual_seed(seed)
    start = torch.tensor([[10.0, 10.0]]).expand(16, 2).clone()
    layout = RandomObstacles(count=count, radius=(10.0, 30.0), clearance=clearance)
    c, r, placed, appear = sample_obstacles(layout, start, 0.0, (300.0, 300.0), gen)
    assert not appear.any()
    for row in range(16):
        live = [(c[row, k], r[row, k]) for k in range(count) if placed[row, k]]
        for k, (ck, rk) in enumerate(live):
            assert 10 - 1e-4 <= rk <= 30 + 1e-4
            assert (ck - rk >= clearance - 1e-3).all() and (ck + rk <= 300 - clearance + 1e-3).all()
            assert torch.dist(ck, start[row]) - rk >= clearance - 1e-3
            for cj, rj in live[:k]:
                assert torch.dist(ck, cj) - rk - rj >= clearance - 1e-3
    target = Target(clearance=10.0)
    goals, drawn = sample_targets(c, r, placed, start, (300.0, 300.0), target, gen)
    assert drawn.all()
    for row in range(16):
        g = goals[row]
        assert (g >= 10 - 1e-4).all() and (g <= 290 + 1e-4).all()
        assert torch.dist(g, start[row]) >= 50
        for k in range(count):
            if placed[row, k]:
                assert torch.dist(g, c[row, k]) - r[row, k] >= 10 - 1e-3


# ---------------------------------------------------------------------------
# Random maps keep every documented rule (docs/environment.md, "Starting state")


def _norm(x):
    return torch.linalg.vector_norm(x, dim=-1)


def broken_rules(td, sc, eps=1e-3):
    """Per rule, how many (row, circle) or (row, circle, circle) cases of a reset break it."""
    k0, lay, t = len(sc.obstacles), sc.random_obstacles, sc.target
    c, r = td["obstacle_center"].double(), td["obstacle_radius"].double()
    exists = td["obstacle_appear_at"] != NEVER
    goal, pos = td["goal"].double(), td["position"].double()
    W, H = sc.size
    out = {}
    if lay is not None:
        rc, rr, placed = c[:, k0:], r[:, k0:], exists[:, k0:]
        g, (lo, hi) = lay.clearance, lay.radius
        x, y = rc[..., 0], rc[..., 1]
        start = torch.tensor(sc.start.position, dtype=torch.float64)
        out["radius in range"] = placed & ((rr < lo - eps) | (rr > hi + eps))
        out["walls"] = placed & ((x - rr < g - eps) | (x + rr > W - g + eps) | (y - rr < g - eps) | (y + rr > H - g + eps))
        out["start beyond its jitter"] = placed & (_norm(rc - start) - rr < sc.start.jitter_radius + g - eps)
        out["the row's start"] = placed & (_norm(rc - pos[:, None]) - rr < g - eps)
        out["target disc"] = placed & (_norm(rc - goal[:, None]) - rr < t.radius + t.clearance + g - eps)
        gap = _norm(rc[:, :, None] - c[:, None, :k0]) - rr[:, :, None] - r[:, None, :k0]
        out["fixed obstacles"] = placed[:, :, None] & (gap < g - eps)
        gap = _norm(rc[:, :, None] - rc[:, None]) - rr[:, :, None] - rr[:, None]
        other = ~torch.eye(rc.shape[1], dtype=torch.bool)
        out["each other"] = placed[:, :, None] & placed[:, None] & other & (gap < g - eps)
    if t.random:
        ct = t.clearance
        out["target walls"] = (goal < ct - eps).any(-1) | (goal[:, 0] > W - ct + eps) | (goal[:, 1] > H - ct + eps)
        out["target from start"] = _norm(goal - pos) < t.min_start_distance - eps
        out["target from obstacles"] = exists & (_norm(goal[:, None] - c) - r < t.clearance - eps)
    return {k: int(v.sum()) for k, v in out.items() if int(v.sum())}


def head_on_rows(td, sc, tol=1e-3):
    """``[N]`` bool: the row's first random circle is centred on its start-to-goal line."""
    k0 = len(sc.obstacles)
    c = td["obstacle_center"][:, k0].double()
    placed = td["obstacle_appear_at"][:, k0] != NEVER
    start = torch.tensor(sc.start.position, dtype=torch.float64)
    d, v = td["goal"].double() - start, c - start
    return placed & ((d[:, 0] * v[:, 1] - d[:, 1] * v[:, 0]).abs() / _norm(d) < tol)


def pair_rows(td, sc, eps=1e-3):
    """``[N]`` bool: the row's first two random circles are ``pair_gap`` apart, boundary to boundary."""
    k0, (lo, hi) = len(sc.obstacles), sc.random_obstacles.pair_gap
    c, r = td["obstacle_center"][:, k0:k0 + 2].double(), td["obstacle_radius"][:, k0:k0 + 2].double()
    gap = _norm(c[:, 0] - c[:, 1]) - r[:, 0] - r[:, 1]
    return (gap >= lo - eps) & (gap <= hi + eps)


def resets(sc, n=64, times=2, seed=0):
    env = UAVWorldEnv(sc, batch_size=n, seed=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # crowded maps leave circles out
        return [env.reset() for _ in range(times)]


def paper_like(head_on, target=None):
    return Scenario(
        start=Start(position=(10.0, 10.0), heading_deg=45.0),
        target=target or Target(position=(280.0, 280.0)),
        obstacles=(Obstacle((80.0, 80.0), 30.0), Obstacle((220.0, 220.0), 30.0)),
        random_obstacles=RandomObstacles(count=3, radius=(20.0, 35.0), clearance=10.0, head_on=head_on),
    )


@pytest.mark.parametrize("target", [Target(position=(280.0, 280.0)), Target()], ids=["fixed", "random"])
def test_head_on_keeps_every_rule_on_the_paper_like_map(target):
    # The reviewer's case: 512 rows x 4 resets; today's head-on circles overlapped the
    # fixed ones 926 times and the other random ones 1,928 times.
    sc = paper_like(1.0, target).validate()
    tds = resets(sc, n=512, times=4)
    for td in tds:
        assert broken_rules(td, sc) == {}
    on_line = sum(int(head_on_rows(td, sc).sum()) for td in tds)
    if not target.random:
        assert on_line == 2048  # with this fixed target it never fails (docs/environment.md)
    else:
        assert 0.2 * 2048 < on_line < 0.8 * 2048  # often the random target leaves no room
    assert sum(int(head_on_rows(td, sc).sum()) for td in resets(paper_like(0.0), n=512)) == 0


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(
    seed=st.integers(0, 2**31 - 1),
    size=st.tuples(st.floats(120, 400), st.floats(120, 400)),
    n_fixed=st.integers(0, 4),
    count=st.integers(1, 6),
    low=st.floats(3, 30),
    spread=st.floats(0, 20),
    clearance=st.floats(0, 15),
    head_on=st.sampled_from([0.0, 0.5, 1.0]),
    emergent=st.sampled_from([0.0, 0.5, 1.0]),
    pair=st.sampled_from([0.0, 0.5, 1.0]),
    random_target=st.booleans(),
    jitter=st.floats(0, 6),
)
def test_random_maps_keep_every_rule(seed, size, n_fixed, count, low, spread, clearance, head_on, emergent, pair,
                                     random_target, jitter):
    """Unseen maps (sizes, fixed circles, counts, radii, clearances), head-on included:
    every placed circle keeps every rule against every other thing, pairwise."""
    gen = torch.Generator().manual_seed(seed)
    W, H = size

    def u(lo, hi):
        return lo + (hi - lo) * torch.rand((), generator=gen, dtype=torch.float64).item()

    start = (u(jitter + 2, 0.3 * W), u(jitter + 2, 0.3 * H))
    goal = None if random_target else (u(0.6 * W, W - 6), u(0.6 * H, H - 6))
    fixed = []
    for _ in range(n_fixed):
        o = Obstacle((u(1, W - 1), u(1, H - 1)), u(5, 40), appear_at=int(u(0, 1) < 0.3) * 40)
        if math.dist(o.center, start) > o.radius + jitter + 1 and (goal is None or math.dist(o.center, goal) > o.radius + 1):
            fixed.append(o)
    sc = Scenario(
        size=size,
        start=Start(position=start, heading_deg=u(-180, 180), jitter_radius=jitter, jitter_heading_deg=10.0),
        target=Target(position=goal, clearance=u(0, 12), min_start_distance=u(0, 60)),
        obstacles=tuple(fixed),
        random_obstacles=RandomObstacles(count=count, radius=(low, low + spread), clearance=clearance, head_on=head_on,
                                         emergent=emergent, pair=pair, pair_gap=(clearance, clearance + 6.0)),
    )
    try:
        sc.validate()
    except ScenarioError:
        assume(False)
    for td in resets(sc, seed=seed):
        assert broken_rules(td, sc) == {}


def test_head_on_when_it_fits_and_never_when_off():
    sc = Scenario(
        size=(260.0, 180.0),
        start=Start(position=(20.0, 30.0), heading_deg=0.0, jitter_radius=3.0),
        target=Target(position=(230.0, 150.0)),
        random_obstacles=RandomObstacles(count=4, radius=(15.0, 25.0), clearance=8.0, head_on=1.0),
    ).validate()
    td = resets(sc, n=256, times=1)[0]
    assert broken_rules(td, sc) == {} and head_on_rows(td, sc).all()
    r = td["obstacle_radius"][:, 0]
    assert ((r >= 15.0) & (r <= 25.0)).all()  # the radius never shrinks below its range
    off = dataclasses.replace(sc, random_obstacles=dataclasses.replace(sc.random_obstacles, head_on=0.0))
    assert not head_on_rows(resets(off, n=256, times=1)[0], off).any()


def test_crowded_map_leaves_circles_out_and_says_so_once():
    sc = Scenario(
        target=Target(position=(280.0, 280.0)),
        random_obstacles=RandomObstacles(count=10, radius=(30.0, 40.0), clearance=10.0, head_on=0.5),
    ).validate()
    env = UAVWorldEnv(sc, batch_size=64, seed=0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        tds = [env.reset() for _ in range(3)]
        mask = torch.zeros(64, 1, dtype=torch.bool)
        mask[::3] = True
        tds.append(env.reset(tds[-1].set("_reset", mask)))
    said = [w for w in caught if issubclass(w.category, RuntimeWarning)]
    assert len(said) == 1 and "random_obstacles" in str(said[0].message)
    placed = (tds[0]["obstacle_appear_at"] != NEVER).sum(-1)
    assert (placed < 10).any() and (placed >= 1).all()
    for td in tds:
        assert broken_rules(td, sc) == {}


def test_random_target_in_a_sliver_of_free_space_never_raises():
    # Free targets only in [149.5, 150.5]^2: rejection sampling mostly fails (today it
    # raised ScenarioError at reset); the rows take a free grid point, said once.
    sc = Scenario(target=Target(clearance=149.5)).validate()
    env = UAVWorldEnv(sc, batch_size=8, seed=0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        tds = [env.reset() for _ in range(2)]
    said = [w for w in caught if issubclass(w.category, RuntimeWarning)]
    assert len(said) == 1 and "target" in str(said[0].message)
    for td in tds:
        assert broken_rules(td, sc) == {}
    gen = torch.Generator().manual_seed(0)
    start = torch.full((16, 2), 10.0)
    none = torch.zeros(16, 0, 2)
    goals, drawn = sample_targets(none, none[..., 0], none[..., 0].bool(), start, sc.size, sc.target, gen, 1, 1)
    assert goals.shape == (16, 2) and not drawn.all()


UNPLACEABLE = {
    # A circle of radius 20 needs its centre in [30, 70]^2 and 60 from (50, 50): nowhere.
    "random_obstacles.radius": """
size: [100, 100]
start: {position: [10, 10], heading_deg: 45}
target: {position: [90, 90], radius: 5}
obstacles:
  - {center: [50, 50], radius: 30}
random_obstacles: {count: 2, radius: [20, 25], clearance: 10}
""",
    # Every point 10 inside the walls is within 10 of the big circle or 50 of the start.
    "target": """
size: [100, 100]
start: {position: [10, 10], heading_deg: 45}
target: {random: true, clearance: 10}
obstacles:
  - {center: [60, 60], radius: 50}
""",
}


@pytest.mark.parametrize("field", sorted(UNPLACEABLE))
def test_unplaceable_random_parts_are_refused_at_load(tmp_path, field):
    path = tmp_path / "crowded.yaml"
    path.write_text(UNPLACEABLE[field])
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    assert str(err.value).startswith(f"{path}: {field}: ")
    with pytest.raises(ScenarioError, match=field):
        UAVWorldEnv(str(path))


def test_an_emergent_circle_lies_across_the_line_and_appears_before_any_uav_can_reach_it():
    lay = RandomObstacles(count=3, radius=(20.0, 35.0), clearance=10.0, head_on=0.5, emergent=1.0, emergent_lead=(5.0, 5.0))
    sc = Scenario(start=Start(position=(17.5, 17.5), heading_deg=45.0, jitter_radius=12.0, jitter_heading_deg=20.0),
                  target=Target(radius=5.0, clearance=10.0, min_start_distance=150.0), random_obstacles=lay).validate()
    assert sc.max_obstacles == 4
    td = resets(sc, n=512, times=1)[0]
    assert broken_rules(td, sc) == {}
    appear = td["obstacle_appear_at"]
    assert (appear[:, :3] == 0).all()  # the others are there from the start
    placed = appear[:, 3] != NEVER
    assert placed.float().mean() > 0.6  # the line often has room (the random target can leave none)
    c, r = td["obstacle_center"][:, 3].double(), td["obstacle_radius"][:, 3].double()
    start = torch.tensor(sc.start.position, dtype=torch.float64)
    d, v = td["goal"].double() - start, c - start
    across = (d[:, 0] * v[:, 1] - d[:, 1] * v[:, 0]).abs() / _norm(d) < 1e-3
    assert across[placed].all()
    # Straight from the start's far edge it is 5 (the lead) away when it appears: no path
    # of that many unit steps from any jittered start gets into it.
    reach = _norm(c - start) - 12.0 - r - appear[:, 3].double()
    assert (reach[placed] >= 5.0 - 1e-6).all() and (reach[placed] < 6.0).all()  # the step is floored
    assert (appear[placed, 3] >= 1).all()
    off = dataclasses.replace(sc, random_obstacles=dataclasses.replace(lay, emergent=0.0))
    assert off.max_obstacles == 3


def test_an_emergent_random_circle_is_absent_until_its_step_then_collides():
    from uavrl.world.stack import make_env

    lay = RandomObstacles(count=1, radius=(25.0, 25.0), clearance=5.0, emergent=1.0, emergent_lead=(0.0, 0.0))
    sc = Scenario(start=Start(position=(20.0, 150.0), heading_deg=0.0), target=Target(position=(280.0, 150.0)),
                  random_obstacles=lay).validate()
    env = make_env(sc, batch_size=16, seed=3)
    td = env.reset()
    at = td["obstacle_appear_at"][:, 1].clone()  # each row's own step
    assert (at != NEVER).all()
    ended = torch.zeros(16, dtype=torch.int64)
    for t in range(1, 300):
        td = env.step(td.set("action", torch.zeros(16, 1)))["next"]
        live = ended == 0
        assert torch.equal(td["obstacle_active"][live, 1], t >= at[live])
        ended[live & td["done"].squeeze(-1)] = t
        if bool((ended > 0).all()):
            break
    # Flying straight along the line (lead 0), each UAV flies into it the step after it
    # appears, where the row's other circle is off the line.
    clear = (td["obstacle_center"][:, 0, 1] - 150.0).abs() > td["obstacle_radius"][:, 0] + 1.0
    assert clear.sum() >= 4 and torch.equal(ended[clear], at[clear] + 1)


@pytest.mark.parametrize("path", sorted((Path(__file__).parent.parent / "recipes" / "maps").glob("*.yaml")),
                         ids=lambda p: p.name)
def test_every_shipped_map_loads_and_keeps_every_rule(path):
    sc = load_scenario(path)
    for td in resets(sc, n=128, times=2):
        assert broken_rules(td, sc) == {}


def test_a_pair_puts_the_second_circle_beside_the_first_at_the_gap_asked():
    lay = RandomObstacles(count=4, radius=(20.0, 35.0), clearance=10.0, head_on=0.5, pair=1.0, pair_gap=(10.0, 12.0))
    sc = Scenario(start=Start(position=(17.5, 17.5), heading_deg=45.0, jitter_radius=12.0, jitter_heading_deg=20.0),
                  target=Target(radius=5.0, clearance=10.0, min_start_distance=150.0), random_obstacles=lay).validate()
    td = resets(sc, n=512, times=1)[0]
    assert broken_rules(td, sc) == {}
    beside = pair_rows(td, sc)
    assert beside.float().mean() > 0.8  # where the map leaves room for it
    c = td["obstacle_center"].double()
    # Off the start-target direction by 30-150 degrees, on both sides.
    line = td["goal"].double() - torch.tensor(sc.start.position, dtype=torch.float64)
    v = c[:, 1] - c[:, 0]
    cos = (line * v).sum(-1) / (_norm(line) * _norm(v))
    cross = line[:, 0] * v[:, 1] - line[:, 1] * v[:, 0]
    # (A row whose pair found no room falls back to a uniform draw, which can land 10-12 apart.)
    assert (cos[beside].abs() <= math.cos(math.pi / 6) + 1e-4).float().mean() > 0.99
    assert (cross[beside] > 0).any() and (cross[beside] < 0).any()
    off = dataclasses.replace(sc, random_obstacles=dataclasses.replace(lay, pair=0.0))
    assert pair_rows(resets(off, n=512, times=1)[0], off).float().mean() < 0.1  # uniform draws rarely do


def test_a_pair_gap_below_the_clearance_is_refused_only_where_a_pair_is_drawn(tmp_path):
    path = tmp_path / "m.yaml"
    base = {"name": "m", "target": {"position": [280, 280]}}
    path.write_text(yaml.safe_dump({**base, "random_obstacles": {"count": 2, "clearance": 12}}))
    assert load_scenario(path).random_obstacles.clearance == 12  # the default gap [10, 16] is unused
    path.write_text(yaml.safe_dump({**base, "random_obstacles": {"count": 2, "pair": 0.5, "pair_gap": [5, 20]}}))
    with pytest.raises(ScenarioError, match=r"m.yaml: random_obstacles\.pair_gap: expected \[low, high\] with "
                                            r"clearance \(10\) <= low <= high \(pair: 0.5\)"):
        load_scenario(path)


@pytest.mark.parametrize(("key", "value", "expected"), [
    ("pair", -0.1, "a probability in \\[0, 1\\]"),
    ("pair_gap", [14, 12], "\\[low, high\\] with 0 <= low <= high"),
    ("emergent", 1.5, "a probability in \\[0, 1\\]"),
    ("emergent_lead", [5, 1], "\\[low, high\\] with 0 <= low <= high"),
])
def test_bad_random_obstacle_keys_are_named(tmp_path, key, value, expected):
    path = tmp_path / "m.yaml"
    path.write_text(yaml.safe_dump({"name": "m", "target": {"position": [280, 280]},
                                    "random_obstacles": {"count": 2, key: value}}))
    with pytest.raises(ScenarioError, match=rf"m.yaml: random_obstacles\.{key}: expected {expected}"):
        load_scenario(path)
