"""The ``tangent`` geodesic solver: exact routes of tangents and arcs round the circles.

Hand-computed lengths, the exact shortest path as a yardstick, the slope's direction
against the stencil relaxation's, and the env and recipe wiring."""

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torchrl.envs.utils import check_env_specs

from uavrl.pilots.planners import shortest_path
from uavrl.world.geodesic import (
    GeodesicFields,
    field_lookup,
    geodesic_field,
    tangent_distance,
    tangent_field,
)
from uavrl.world.scenarios import generate_scenario, get_scenario
from uavrl.world.stack import make_env

SIZE = (300.0, 300.0)


def _map(circles):
    c = torch.tensor([[list(x[:2]) for x in circles]] if circles else [[[0.0, 0.0]]])
    r = torch.tensor([[x[2] for x in circles]] if circles else [[1.0]])
    a = torch.ones_like(r, dtype=torch.bool) if circles else torch.zeros(1, 1, dtype=torch.bool)
    return c, r, a


def _distance(points, goal, circles, margin=0.0):
    c, r, a = _map(circles)
    return tangent_distance(torch.tensor([points], dtype=torch.float32), torch.tensor([goal]), c, r, a, SIZE,
                            margin=margin)[0]


def test_round_one_circle_it_is_two_tangents_and_the_arc():
    # (50, 150) to (250, 150) round a circle of radius 40 at (150, 150): two tangents of
    # sqrt(100^2 - 40^2) and the arc between their points, pi - 2 acos(0.4) radians.
    exact = 2 * math.sqrt(100**2 - 40**2) + 40 * (math.pi - 2 * math.acos(0.4))  # 216.22
    d = _distance([[50.0, 150.0]], [250.0, 150.0], [(150.0, 150.0, 40.0)])
    assert float(d[0]) == pytest.approx(exact, rel=2e-3)
    # with a margin of 5 it is the same route round a circle of 45
    grown = 2 * math.sqrt(100**2 - 45**2) + 45 * (math.pi - 2 * math.acos(0.45))
    d = _distance([[50.0, 150.0]], [250.0, 150.0], [(150.0, 150.0, 40.0)], margin=5.0)
    assert float(d[0]) == pytest.approx(grown, rel=2e-3)


@settings(max_examples=30, deadline=None)
@given(st.floats(1, 299), st.floats(1, 299))
def test_with_nothing_in_the_way_it_is_the_straight_line(x, y):
    d = _distance([[x, y]], [200.0, 220.0], [])
    assert float(d[0]) == pytest.approx(math.hypot(x - 200.0, y - 220.0), rel=1e-5, abs=1e-3)


@pytest.mark.parametrize("seed", range(4))
def test_it_is_the_exact_shortest_path_on_random_maps(seed):
    s = generate_scenario(seed)
    circles = [(*o.center, o.radius) for o in s.obstacles if o.appear_at == 0]
    exact, _ = shortest_path(s.start.position, s.target.position, circles)
    d = _distance([list(s.start.position)], list(s.target.position), circles)
    # the stencil relaxation is held to 1.5 % of it (tests/test_geodesic.py); this to 0.2 %
    assert float(d[0]) == pytest.approx(exact, rel=2e-3)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000))
def test_never_shorter_than_the_straight_line_and_one_lipschitz_outside_the_margins(seed):
    s = generate_scenario(seed)
    circles = [(*o.center, o.radius) for o in s.obstacles if o.appear_at == 0]
    c, r, a = _map(circles)
    goal = torch.tensor([list(s.target.position)])
    field = tangent_field(goal, c, r, a, SIZE, margin=5.0)[0]
    h = SIZE[0] / (field.shape[0] - 1)
    xs = torch.arange(field.shape[0]) * h
    gx, gy = torch.meshgrid(xs, xs, indexing="ij")
    straight = torch.hypot(gx - goal[0, 0], gy - goal[0, 1])
    assert bool((field >= straight - 1e-3).all())
    # |D(p) - D(q)| <= |p - q| between grid neighbours clear of every grown circle (their
    # margins at most 5)
    clear = torch.ones_like(field, dtype=torch.bool)
    for x, y, rad in circles:
        clear &= torch.hypot(gx - x, gy - y) > rad + 5.0 + 2 * h
    step = (field[1:, :] - field[:-1, :]).abs()
    both = clear[1:, :] & clear[:-1, :]
    assert float(step[both].max()) <= h * (1 + 1e-3)


def test_its_slope_points_down_the_shortest_route_where_the_stencils_bends():
    """Test I, beyond its first circle: the exact route's heading is the same at every
    point of a straight stretch; the stencil field's slope swings by several degrees."""
    sc = get_scenario("test_unfamiliar")
    c = torch.tensor([[list(o.center) for o in sc.obstacles]])
    r = torch.tensor([[o.radius for o in sc.obstacles]])
    a = torch.ones_like(r, dtype=torch.bool)
    goal = torch.tensor([[280.0, 280.0]])
    pts = torch.stack([torch.tensor([120.0, 60.0]) + t * torch.tensor([15.0, 50.0])
                       for t in torch.linspace(0, 1, 30)]).unsqueeze(0)

    def headings(distance):
        e = 0.05
        dx = distance(pts + torch.tensor([e, 0.0])) - distance(pts - torch.tensor([e, 0.0]))
        dy = distance(pts + torch.tensor([0.0, e])) - distance(pts - torch.tensor([0.0, e]))
        return torch.rad2deg(torch.atan2(-dy, -dx))[0]

    exact = headings(lambda p: tangent_distance(p, goal, c, r, a, SIZE, margin=5.0))
    stencil_field = geodesic_field(goal, c, r, a, SIZE, margin=5.0)
    stencil = headings(lambda p: field_lookup(stencil_field, p, SIZE))
    # consecutive points 1.8 apart: the exact slope turns smoothly, by well under a degree
    assert float(exact.diff().abs().max()) < 1.0
    assert float(stencil.diff().abs().max()) > 3.0


def test_a_gap_narrower_than_two_margins_stays_open():
    # two circles of radius 30 with a gap of 10 between them on the line to the goal:
    # margins shrink to 4.5, so the route goes straight through the gap
    circles = [(150.0, 115.0, 30.0), (150.0, 185.0, 30.0)]
    d = _distance([[50.0, 150.0]], [250.0, 150.0], circles, margin=5.0)
    assert float(d[0]) == pytest.approx(200.0, rel=1e-3)


def test_inside_a_margin_it_is_finite_and_falls_outwards():
    circles = [(150.0, 150.0, 40.0)]
    radial = [[150.0 + x, 150.0] for x in (10.0, 30.0, 39.0, 41.0, 44.0, 45.5)]
    d = _distance(radial, [10.0, 150.0], circles, margin=5.0)
    assert bool(torch.isfinite(d).all())
    # the far side of the circle from the goal: deeper is farther
    assert bool((d.diff() < 0).all()), d


def test_a_batch_is_solved_as_its_maps_alone_and_inactive_circles_are_not_there():
    maps = [generate_scenario(seed) for seed in range(3)]
    k = max(len(s.obstacles) for s in maps) + 1
    goal = torch.tensor([list(s.target.position) for s in maps])
    # a padding slot in every row: a large inactive circle across the middle of the map
    centers, radii = torch.full((3, k, 2), 150.0), torch.full((3, k), 60.0)
    active = torch.zeros(3, k, dtype=torch.bool)
    for i, s in enumerate(maps[:2]):  # the third map is left with none of its circles
        for j, o in enumerate(s.obstacles):
            centers[i, j], radii[i, j], active[i, j] = torch.tensor(o.center), o.radius, True
    together = tangent_field(goal, centers, radii, active, SIZE, margin=5.0, chunk=2)
    for i in range(3):
        alone = tangent_field(goal[i:i + 1], centers[i:i + 1], radii[i:i + 1], active[i:i + 1], SIZE, margin=5.0)
        assert torch.allclose(together[i:i + 1], alone, atol=1e-4), i
    h = SIZE[0] / (together.shape[1] - 1)
    xs = torch.arange(together.shape[1]) * h
    gx, gy = torch.meshgrid(xs, xs, indexing="ij")
    assert torch.allclose(together[2], torch.hypot(gx - goal[2, 0], gy - goal[2, 1]), atol=1e-3)


@pytest.mark.parametrize("circle, goal", [((150.0, 20.0, 30.0), (150.0, 150.0)), ((290.0, 290.0, 30.0), (150.0, 150.0))])
def test_a_circle_across_the_maps_edge_leaves_every_other_route_exact(circle, goal):
    """The circle's margin runs off the map: its samples there are unusable, and every
    node it does not cut off keeps its distance (within the stencil's 1.5 % of it), not
    the map's largest."""
    c, r, a = _map([circle])
    g = torch.tensor([goal])
    field = tangent_field(g, c, r, a, SIZE, margin=5.0)[0]
    stencil = geodesic_field(g, c, r, a, SIZE, margin=5.0)[0]
    h = SIZE[0] / (field.shape[0] - 1)
    xs = torch.arange(field.shape[0]) * h
    gx, gy = torch.meshgrid(xs, xs, indexing="ij")
    # nodes clear of the margin, and not in the strip between the circle and the map's
    # edge (there the two fields differ by how they treat the margin against the wall)
    gap = torch.hypot(gx - circle[0], gy - circle[1]) - circle[2]
    edge = torch.minimum(torch.minimum(gx, SIZE[0] - gx), torch.minimum(gy, SIZE[1] - gy))
    keep = (gap > 8.0) & ((gap > 2 * circle[2]) | (edge > 15.0))
    assert not bool(torch.isnan(field).any())
    rel = ((field - stencil).abs() / stencil.clamp_min(1.0))[keep]
    assert float(rel.max()) < 0.03


def test_a_goal_near_a_circle_keeps_its_field():
    # The goal 3 from a circle's boundary, inside the margin of 5: the margin shrinks to
    # 2.5 there, so the field still falls to 0 at the goal and is the straight line in view.
    circles = [(100.0, 100.0, 30.0)]
    goal = [133.0, 100.0]
    d = _distance([[133.0, 150.0], [20.0, 100.0]], goal, circles, margin=5.0)
    assert float(d[0]) == pytest.approx(50.0, rel=1e-4)
    exact, _ = shortest_path((20.0, 100.0), tuple(goal), [(100.0, 100.0, 32.5)])
    assert float(d[1]) == pytest.approx(exact, rel=2e-3)
    # a goal inside a circle has no route: inf everywhere, as the stencil's field
    inside = _distance([[20.0, 100.0]], [110.0, 100.0], circles, margin=5.0)
    assert math.isinf(float(inside[0]))


def test_the_env_takes_the_solver():
    env = make_env("test_sudden_threat", batch_size=3, seed=0, attraction="geodesic", geodesic_solver="tangent")
    check_env_specs(env)
    fields = [t.geodesic for t in env.transform if getattr(t, "geodesic", None) is not None]
    assert [f.solver for f in fields] == ["tangent"]
    td = env.reset()
    field, rows = fields[0].maps(td["goal"], td["obstacle_center"], td["obstacle_radius"], td["obstacle_active"])
    expected = tangent_field(td["goal"][:1], td["obstacle_center"][:1], td["obstacle_radius"][:1],
                             td["obstacle_active"][:1], SIZE, margin=5.0)
    assert torch.equal(field[rows[0]], expected[0])
    with pytest.raises(ValueError, match="geodesic_solver: expected one of stencil, tangent, got 'exact'"):
        GeodesicFields(SIZE, solver="exact")
