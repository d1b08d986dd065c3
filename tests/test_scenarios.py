"""Scenarios: the paper's four, YAML loading, validation, the generators."""

import math

import pytest
import torch
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from uavrl.scenarios import (
    PAPER_SCENARIOS,
    RandomObstacles,
    ScenarioError,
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
    c, r, placed = sample_obstacles(layout, start, 0.0, (300.0, 300.0), gen)
    for row in range(16):
        live = [(c[row, k], r[row, k]) for k in range(count) if placed[row, k]]
        for k, (ck, rk) in enumerate(live):
            assert 10 - 1e-4 <= rk <= 30 + 1e-4
            assert (ck - rk >= clearance - 1e-3).all() and (ck + rk <= 300 - clearance + 1e-3).all()
            assert torch.dist(ck, start[row]) - rk >= clearance - 1e-3
            for cj, rj in live[:k]:
                assert torch.dist(ck, cj) - rk - rj >= clearance - 1e-3
    target = Target(clearance=10.0)
    goals = sample_targets(c, r, placed, start, (300.0, 300.0), target, gen)
    for row in range(16):
        g = goals[row]
        assert (g >= 10 - 1e-4).all() and (g <= 290 + 1e-4).all()
        assert torch.dist(g, start[row]) >= 50
        for k in range(count):
            if placed[row, k]:
                assert torch.dist(g, c[row, k]) - r[row, k] >= 10 - 1e-3
