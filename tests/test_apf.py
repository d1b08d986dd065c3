"""The potential field against hand-computed values (eqs. 11-15)."""

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from uavrl.world.apf import (
    ApfParams,
    attractive_classic,
    attractive_improved,
    repulsive_classic,
    repulsive_improved,
    total_potential,
    wall_distance,
)


def t(*v):
    return torch.tensor(v, dtype=torch.float64)


def test_attractive_improved_is_linear():
    assert attractive_improved(t(100.0)).item() == pytest.approx(100.0)
    assert attractive_improved(t(0.0)).item() == 0.0
    assert attractive_improved(t(3.0), k_att=4.0).item() == pytest.approx(6.0)


def test_attractive_classic_is_quadratic():
    assert attractive_classic(t(100.0)).item() == pytest.approx(10000.0)


def test_repulsive_improved_values():
    assert repulsive_improved(t(0.0)).item() == pytest.approx(0.2 * math.exp(3.6))
    assert repulsive_improved(t(15.0)).item() == pytest.approx(0.2)  # the paper's step at rho0
    assert repulsive_improved(t(15.0001)).item() == 0.0
    assert repulsive_improved(t(10.0)).item() == pytest.approx(0.2 * math.exp(1.2))
    # Inside an obstacle (negative signed distance) it keeps growing.
    assert repulsive_improved(t(-5.0)).item() == pytest.approx(0.2 * math.exp(0.24 * 20))


def test_repulsive_classic_values():
    assert repulsive_classic(t(5.0)).item() == pytest.approx(0.5 * (1 / 5 - 1 / 15) ** 2)
    assert repulsive_classic(t(20.0)).item() == 0.0
    assert math.isfinite(repulsive_classic(t(-3.0)).item())


def test_wall_distance_order_and_sign():
    assert wall_distance(t(10.0, 20.0), (300.0, 200.0)).tolist() == [10.0, 290.0, 20.0, 180.0]
    assert wall_distance(t(-1.0, 5.0), (300.0, 200.0))[0].item() == -1.0


def test_total_potential_hand_computed():
    # Point (10, 10), goal (280, 280), one obstacle at (30, 10) r=5 (boundary 15 away).
    pts = t(10.0, 10.0).reshape(1, 2)
    u = total_potential(
        pts, t(280.0, 280.0), t(30.0, 10.0).reshape(1, 2), t(5.0), torch.tensor([True]), (300.0, 300.0)
    )
    expected = math.dist((10, 10), (280, 280)) + 0.2 + 2 * 0.2 * math.exp(1.2)
    assert u.item() == pytest.approx(expected)


def test_inactive_obstacles_and_walls_off():
    pts = t(10.0, 10.0).reshape(1, 2)
    u = total_potential(
        pts,
        t(10.0, 110.0),
        t(12.0, 10.0).reshape(1, 2),
        t(1.0),
        torch.tensor([False]),
        (300.0, 300.0),
        ApfParams(walls=False),
    )
    assert u.item() == pytest.approx(100.0)


def test_batched_leading_shapes_match_single_points():
    gen = torch.Generator().manual_seed(0)
    pts = torch.rand(3, 4, 7, 2, generator=gen, dtype=torch.float64) * 300
    goal = torch.rand(3, 4, 2, generator=gen, dtype=torch.float64) * 300
    centers = torch.rand(3, 4, 5, 2, generator=gen, dtype=torch.float64) * 300
    radii = torch.rand(3, 4, 5, generator=gen, dtype=torch.float64) * 30 + 5
    active = torch.rand(3, 4, 5, generator=gen) > 0.3
    u = total_potential(pts, goal, centers, radii, active, (300.0, 300.0))
    assert u.shape == (3, 4, 7)
    i, j, p = 2, 1, 4
    one = total_potential(pts[i, j, p : p + 1], goal[i, j], centers[i, j], radii[i, j], active[i, j], (300.0, 300.0))
    assert one.item() == pytest.approx(u[i, j, p].item())


@settings(max_examples=60, deadline=None)
@given(x=st.floats(-50, 350), y=st.floats(-50, 350), r=st.floats(1, 40))
def test_potential_finite_everywhere(x, y, r):
    for params in (ApfParams(), ApfParams(attractive="classic", repulsive="classic")):
        u = total_potential(t(x, y).reshape(1, 2), t(150.0, 150.0), t(x + 0.5, y).reshape(1, 2), t(r), torch.tensor([True]), (300.0, 300.0), params)
        assert torch.isfinite(u).all()


def test_params_validation():
    with pytest.raises(ValueError, match="attractive"):
        ApfParams(attractive="square")
    with pytest.raises(ValueError, match="rho0"):
        ApfParams(rho0=0)
