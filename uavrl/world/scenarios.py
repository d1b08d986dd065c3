"""Scenarios: the map, the start, the target and the circular threats.

A :class:`Scenario` is plain, frozen data. It can be one of the paper's four
(:data:`PAPER_SCENARIOS`), built in code, loaded from a YAML mapping
(:func:`scenario_from_mapping`, :func:`load_scenario`), or drawn by the seeded
generator (:func:`generate_scenario`). A scenario with ``random_obstacles`` makes
the batched env draw a fresh obstacle layout for every episode, row by row
(domain randomisation); the same sampler (:func:`sample_obstacles`) serves both.

The YAML form (every key but ``size`` is optional)::

    name: my_map
    size: [300, 300]
    start: {position: [10, 10], heading_deg: 45, jitter: {radius: 0, heading_deg: 0}}
    target: {position: [280, 280], radius: 5}   # or {random: true, radius: 5, clearance: 10}
    obstacles:
      - {center: [80, 80], radius: 30}
      - {center: [175, 175], radius: 20, appear_at: 210}
    random_obstacles: {count: 4, radius: [20, 35], clearance: 10, head_on: 0.0}
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import torch
import yaml
from torch import Tensor

__all__ = [
    "ScenarioError",
    "Obstacle",
    "Start",
    "Target",
    "RandomObstacles",
    "Scenario",
    "PAPER_SCENARIOS",
    "TEST_SCENARIOS",
    "VALIDATION_SCENARIOS",
    "is_test_scenario",
    "get_scenario",
    "scenario_names",
    "resolve_scenario",
    "scenario_from_mapping",
    "load_scenario",
    "generate_scenario",
    "sample_obstacles",
    "sample_targets",
]


class ScenarioError(ValueError):
    """A scenario that cannot be flown; the message names the source and the field."""


@dataclass(frozen=True)
class Obstacle:
    """A circular threat. It is in the world from step ``appear_at`` on (0: always)."""

    center: tuple[float, float]
    radius: float
    appear_at: int = 0


@dataclass(frozen=True)
class Start:
    """Start pose; each episode offsets it uniformly within the jitter disc and spread."""

    position: tuple[float, float] = (10.0, 10.0)
    heading_deg: float = 45.0
    jitter_radius: float = 0.0
    jitter_heading_deg: float = 0.0


@dataclass(frozen=True)
class Target:
    """A circular target. ``position=None`` draws a random target every episode.

    Random targets are uniform over the points at least ``clearance`` from every
    obstacle boundary (emergent ones included) and wall, and at least
    ``min_start_distance`` from the start. They are drawn before the random
    obstacles, which keep clear of them.
    """

    position: tuple[float, float] | None = None
    radius: float = 5.0
    clearance: float = 10.0
    min_start_distance: float = 50.0

    @property
    def random(self) -> bool:
        return self.position is None


@dataclass(frozen=True)
class RandomObstacles:
    """A fresh layout of up to ``count`` circles per episode.

    Radii are uniform in ``radius``, centres uniform over the map; a candidate is
    kept when it lies at least ``clearance`` from the walls, from the start (beyond
    its jitter), from the target's disc (``target.radius + target.clearance``),
    from every fixed obstacle (emergent ones included) and from the circles already
    placed. With probability ``head_on``, the first circle is put across the
    straight line from the start to the target (the case a policy trained on random
    targets rarely sees), under the same rules; where no such place obeys them, it
    is drawn like the others. A circle that finds no place is left out.

    With probability ``emergent``, one more circle (beyond ``count``) is an emergent
    threat, as test II's: across the start-target line (fractions
    :data:`EMERGENT_FRACTION`) under the same rules, appearing at the step at which a
    UAV flying that line straight from the start's far edge (its jitter) would be
    ``emergent_lead`` (uniform in the range) from its boundary. No UAV can be inside it
    when it appears: in that many steps none gets nearer than ``emergent_lead``.

    With probability ``pair`` (and ``count`` >= 2), the second circle is first tried
    beside the first, their boundaries ``pair_gap`` apart (uniform in the range), on
    either side of the start-target line's direction at 30-150 degrees from it: the
    narrow passage test II's threat leaves beside a circle the route hugs, which
    uniform draws rarely make.
    """

    count: int
    radius: tuple[float, float] = (20.0, 35.0)
    clearance: float = 10.0
    head_on: float = 0.0
    emergent: float = 0.0
    emergent_lead: tuple[float, float] = (0.0, 20.0)
    pair: float = 0.0
    pair_gap: tuple[float, float] = (10.0, 16.0)

    @property
    def slots(self) -> int:
        """Circles drawn per episode at most: ``count``, and one emergent slot if any."""
        return self.count + int(self.emergent > 0)


@dataclass(frozen=True)
class Scenario:
    """A map: size, start, target, fixed obstacles and optional random ones."""

    name: str = "custom"
    size: tuple[float, float] = (300.0, 300.0)
    start: Start = field(default_factory=Start)
    target: Target = field(default_factory=Target)
    obstacles: tuple[Obstacle, ...] = ()
    random_obstacles: RandomObstacles | None = None

    @property
    def max_obstacles(self) -> int:
        """Padded obstacle count ``K`` of the env's tensors."""
        extra = self.random_obstacles.slots if self.random_obstacles else 0
        return len(self.obstacles) + extra

    def validate(self, source: str = "<scenario>") -> Scenario:
        """Raise :class:`ScenarioError` naming ``source: field`` if the map is unflyable."""
        _validate(self, source)
        return self


# ---------------------------------------------------------------------------
# The paper's four scenarios (paper-spec section 5)

_TEST_I = (
    Obstacle((80.0, 80.0), 30.0),
    Obstacle((220.0, 220.0), 30.0),
    Obstacle((115.0, 175.0), 30.0),
    Obstacle((175.0, 115.0), 30.0),
)

PAPER_SCENARIOS: dict[str, Scenario] = {
    "train_open": Scenario(name="train_open"),
    "train_obstacles": Scenario(
        name="train_obstacles",
        obstacles=tuple(
            Obstacle(c, 30.0) for c in ((100.0, 100.0), (100.0, 200.0), (200.0, 200.0), (200.0, 100.0))
        ),
    ),
    "test_unfamiliar": Scenario(
        name="test_unfamiliar", target=Target(position=(280.0, 280.0)), obstacles=_TEST_I
    ),
    "test_sudden_threat": Scenario(
        name="test_sudden_threat",
        target=Target(position=(280.0, 280.0)),
        obstacles=(*_TEST_I, Obstacle((175.0, 175.0), 20.0, appear_at=210)),
    ),
}


#: The paper's two test maps: for the final table only, never for a choice.
TEST_SCENARIOS = ("test_unfamiliar", "test_sudden_threat")

#: The validation family, where every choice is made (policy selection, the median seed,
#: recipe keys, tuning): test I's start and target, four random circles per episode, one
#: across the start-target line in half of them; ``validation_emergent`` adds an emergent
#: threat across that line in half of them (test II's kind of case). Never the test maps,
#: never the generalisation set (:mod:`uavrl.evaluation.generalisation`).
VALIDATION_SCENARIOS: dict[str, Scenario] = {
    "validation": Scenario(
        name="validation",
        start=Start(position=(10.0, 10.0), heading_deg=45.0),
        target=Target(position=(280.0, 280.0)),
        random_obstacles=RandomObstacles(count=4, radius=(20.0, 35.0), clearance=10.0, head_on=0.5),
    ),
}
VALIDATION_SCENARIOS["validation_emergent"] = replace(
    VALIDATION_SCENARIOS["validation"], name="validation_emergent",
    random_obstacles=replace(VALIDATION_SCENARIOS["validation"].random_obstacles, emergent=0.5))


def scenario_names() -> list[str]:
    return sorted(PAPER_SCENARIOS) + sorted(VALIDATION_SCENARIOS)


def is_test_scenario(scenario: Scenario) -> bool:
    """``scenario`` is one of the test maps: by name, or by its map (start, target, circles)."""
    if scenario.name in TEST_SCENARIOS:
        return True
    same = ("target", "obstacles", "random_obstacles", "size")  # any start jitter: still the test map
    return any(all(getattr(scenario, k) == getattr(PAPER_SCENARIOS[t], k) for k in same)
               and scenario.start.position == PAPER_SCENARIOS[t].start.position for t in TEST_SCENARIOS)


def get_scenario(name: str) -> Scenario:
    """One of the paper's scenarios, or a validation family, by name."""
    try:
        return PAPER_SCENARIOS[name] if name in PAPER_SCENARIOS else VALIDATION_SCENARIOS[name]
    except KeyError:
        raise ScenarioError(
            f"scenario: unknown name {name!r}; expected one of {', '.join(scenario_names())}"
        ) from None


def resolve_scenario(scenario: str | Scenario | Mapping[str, Any], source: str = "<scenario>") -> Scenario:
    """A name, a :class:`Scenario`, a mapping (YAML form) or a path to a YAML file."""
    if isinstance(scenario, Scenario):
        return scenario.validate(source)
    if isinstance(scenario, Mapping):
        return scenario_from_mapping(scenario, source)
    if isinstance(scenario, (str, Path)):
        text = str(scenario)
        if text in PAPER_SCENARIOS:
            return PAPER_SCENARIOS[text]
        if text in VALIDATION_SCENARIOS:
            return VALIDATION_SCENARIOS[text]
        if text.endswith((".yaml", ".yml")):
            return load_scenario(text)
        return get_scenario(text)
    raise ScenarioError(
        f"{source}: expected a scenario name, a Scenario or a mapping, got {type(scenario).__name__}"
    )


# ---------------------------------------------------------------------------
# Parsing the YAML form


def _fail(source: str, key: str, expected: str, got: Any) -> ScenarioError:
    return ScenarioError(f"{source}: {key}: expected {expected}, got {got!r}")


def _check_keys(mapping: Any, allowed: set[str], source: str, key: str) -> Mapping[str, Any]:
    if not isinstance(mapping, Mapping):
        raise _fail(source, key or "scenario", "a mapping", mapping)
    unknown = sorted(set(mapping) - allowed)
    if unknown:
        where = f"{key}.{unknown[0]}" if key else str(unknown[0])
        raise ScenarioError(
            f"{source}: {where}: unknown key; expected one of {', '.join(sorted(allowed))}"
        )
    return mapping


def _number(value: Any, source: str, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise _fail(source, key, "a finite number", value)
    return float(value)


def _integer(value: Any, source: str, key: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise _fail(source, key, "an integer", value)
    return int(value)


def _pair(value: Any, source: str, key: str) -> tuple[float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise _fail(source, key, "a pair [x, y]", value)
    return (_number(value[0], source, f"{key}[0]"), _number(value[1], source, f"{key}[1]"))


def scenario_from_mapping(data: Mapping[str, Any], source: str = "<scenario>") -> Scenario:
    """Build and validate a scenario from its YAML form (see the module docstring)."""
    data = _check_keys(
        data, {"name", "size", "start", "target", "obstacles", "random_obstacles"}, source, ""
    )
    name = data.get("name", Path(source).stem if source.endswith((".yaml", ".yml")) else "custom")
    if not isinstance(name, str):
        raise _fail(source, "name", "a string", name)
    size = _pair(data.get("size", [300, 300]), source, "size")

    start = Start()
    if "start" in data:
        s = _check_keys(data["start"], {"position", "heading_deg", "jitter"}, source, "start")
        jitter = _check_keys(s.get("jitter", {}), {"radius", "heading_deg"}, source, "start.jitter")
        start = Start(
            position=_pair(s.get("position", list(start.position)), source, "start.position"),
            heading_deg=_number(s.get("heading_deg", start.heading_deg), source, "start.heading_deg"),
            jitter_radius=_number(jitter.get("radius", 0.0), source, "start.jitter.radius"),
            jitter_heading_deg=_number(
                jitter.get("heading_deg", 0.0), source, "start.jitter.heading_deg"
            ),
        )

    target = Target()
    if "target" in data:
        t = _check_keys(
            data["target"],
            {"position", "random", "radius", "clearance", "min_start_distance"},
            source,
            "target",
        )
        random = t.get("random", "position" not in t)
        if not isinstance(random, bool):
            raise _fail(source, "target.random", "true or false", random)
        if random and "position" in t:
            raise ScenarioError(f"{source}: target: give either position or random: true, not both")
        if not random and "position" not in t:
            raise ScenarioError(f"{source}: target.position: required unless random: true")
        target = Target(
            position=None if random else _pair(t["position"], source, "target.position"),
            radius=_number(t.get("radius", target.radius), source, "target.radius"),
            clearance=_number(t.get("clearance", target.clearance), source, "target.clearance"),
            min_start_distance=_number(
                t.get("min_start_distance", target.min_start_distance),
                source,
                "target.min_start_distance",
            ),
        )

    obstacles = []
    raw = data.get("obstacles", []) or []
    if not isinstance(raw, list):
        raise _fail(source, "obstacles", "a list of {center, radius, appear_at}", raw)
    for i, o in enumerate(raw):
        key = f"obstacles[{i}]"
        o = _check_keys(o, {"center", "radius", "appear_at"}, source, key)
        for required in ("center", "radius"):
            if required not in o:
                raise ScenarioError(f"{source}: {key}.{required}: required")
        obstacles.append(
            Obstacle(
                center=_pair(o["center"], source, f"{key}.center"),
                radius=_number(o["radius"], source, f"{key}.radius"),
                appear_at=_integer(o.get("appear_at", 0), source, f"{key}.appear_at"),
            )
        )

    random_obstacles = None
    if data.get("random_obstacles") is not None:
        r = _check_keys(
            data["random_obstacles"],
            {"count", "radius", "clearance", "head_on", "emergent", "emergent_lead", "pair", "pair_gap"},
            source,
            "random_obstacles",
        )
        if "count" not in r:
            raise ScenarioError(f"{source}: random_obstacles.count: required")
        random_obstacles = RandomObstacles(
            count=_integer(r["count"], source, "random_obstacles.count"),
            radius=_pair(r.get("radius", [20, 35]), source, "random_obstacles.radius"),
            clearance=_number(r.get("clearance", 10.0), source, "random_obstacles.clearance"),
            head_on=_number(r.get("head_on", 0.0), source, "random_obstacles.head_on"),
            emergent=_number(r.get("emergent", 0.0), source, "random_obstacles.emergent"),
            emergent_lead=_pair(r.get("emergent_lead", [0, 20]), source, "random_obstacles.emergent_lead"),
            pair=_number(r.get("pair", 0.0), source, "random_obstacles.pair"),
            pair_gap=_pair(r.get("pair_gap", [10, 16]), source, "random_obstacles.pair_gap"),
        )

    scenario = Scenario(
        name=name,
        size=size,
        start=start,
        target=target,
        obstacles=tuple(obstacles),
        random_obstacles=random_obstacles,
    )
    return scenario.validate(source)


def load_scenario(path: str | Path) -> Scenario:
    """Load a scenario from a YAML file."""
    path = Path(path)
    if not path.is_file():
        raise ScenarioError(f"{path}: no such scenario file")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{path}: not valid YAML: {exc}") from None
    return scenario_from_mapping(data or {}, str(path))


# ---------------------------------------------------------------------------
# Validation


def _inside_map(point: tuple[float, float], size: tuple[float, float], margin: float = 0.0) -> bool:
    x, y = point
    return margin < x < size[0] - margin and margin < y < size[1] - margin


def _validate(s: Scenario, source: str) -> None:
    if s.size[0] <= 0 or s.size[1] <= 0:
        raise _fail(source, "size", "two lengths > 0", list(s.size))
    if s.start.jitter_radius < 0:
        raise _fail(source, "start.jitter.radius", "a number >= 0", s.start.jitter_radius)
    if s.start.jitter_heading_deg < 0:
        raise _fail(source, "start.jitter.heading_deg", "a number >= 0", s.start.jitter_heading_deg)
    if not _inside_map(s.start.position, s.size, s.start.jitter_radius):
        raise ScenarioError(
            f"{source}: start.position: {list(s.start.position)} (jitter radius "
            f"{s.start.jitter_radius}) must lie inside the map, off the walls of {list(s.size)}"
        )
    if s.target.radius <= 0:
        raise _fail(source, "target.radius", "a number > 0", s.target.radius)
    if s.target.clearance < 0:
        raise _fail(source, "target.clearance", "a number >= 0", s.target.clearance)
    if s.target.min_start_distance < 0:
        raise _fail(source, "target.min_start_distance", "a number >= 0", s.target.min_start_distance)
    for i, o in enumerate(s.obstacles):
        key = f"obstacles[{i}]"
        if o.radius <= 0:
            raise _fail(source, f"{key}.radius", "a number > 0", o.radius)
        if o.appear_at < 0:
            raise _fail(source, f"{key}.appear_at", "a step >= 0", o.appear_at)
        if not _inside_map(o.center, s.size):
            raise ScenarioError(
                f"{source}: {key}.center: {list(o.center)} lies outside the map {list(s.size)}"
            )
        if o.appear_at == 0:
            gap = math.dist(o.center, s.start.position) - o.radius - s.start.jitter_radius
            if gap <= 0:
                raise ScenarioError(
                    f"{source}: start.position: {list(s.start.position)} lies inside {key} "
                    f"(center {list(o.center)}, radius {o.radius})"
                )
        if s.target.position is not None and math.dist(o.center, s.target.position) < o.radius:
            raise ScenarioError(
                f"{source}: target.position: {list(s.target.position)} lies inside {key} "
                f"(center {list(o.center)}, radius {o.radius})"
            )
    if s.target.position is not None and not _inside_map(s.target.position, s.size):
        raise ScenarioError(
            f"{source}: target.position: {list(s.target.position)} lies on or beyond a wall "
            f"of the map {list(s.size)}"
        )
    r = s.random_obstacles
    if r is not None:
        if r.count < 1:
            raise _fail(source, "random_obstacles.count", "an integer >= 1", r.count)
        if not 0 < r.radius[0] <= r.radius[1]:
            raise _fail(source, "random_obstacles.radius", "[low, high] with 0 < low <= high", list(r.radius))
        if r.clearance < 0:
            raise _fail(source, "random_obstacles.clearance", "a number >= 0", r.clearance)
        if not 0.0 <= r.head_on <= 1.0:
            raise _fail(source, "random_obstacles.head_on", "a probability in [0, 1]", r.head_on)
        if not 0.0 <= r.emergent <= 1.0:
            raise _fail(source, "random_obstacles.emergent", "a probability in [0, 1]", r.emergent)
        if not 0 <= r.emergent_lead[0] <= r.emergent_lead[1]:
            raise _fail(source, "random_obstacles.emergent_lead", "[low, high] with 0 <= low <= high",
                        list(r.emergent_lead))
        if not 0.0 <= r.pair <= 1.0:
            raise _fail(source, "random_obstacles.pair", "a probability in [0, 1]", r.pair)
        if not 0 <= r.pair_gap[0] <= r.pair_gap[1]:
            raise _fail(source, "random_obstacles.pair_gap", "[low, high] with 0 <= low <= high", list(r.pair_gap))
        if r.pair > 0 and r.pair_gap[0] < r.clearance:  # circles keep the clearance from each other
            raise _fail(source, "random_obstacles.pair_gap",
                        f"[low, high] with clearance ({r.clearance:g}) <= low <= high (pair: {r.pair:g})",
                        list(r.pair_gap))
        if 2 * (r.radius[0] + r.clearance) >= min(s.size):
            raise ScenarioError(
                f"{source}: random_obstacles.radius: {list(r.radius)} with clearance {r.clearance} "
                f"leaves no room in the map {list(s.size)}"
            )
        largest, spacing = _largest_random_circle(s)
        # The grid can miss the best centre by at most half a cell's diagonal.
        if largest + spacing * math.sqrt(0.5) < r.radius[0]:
            raise ScenarioError(
                f"{source}: random_obstacles.radius: no circle of radius {r.radius[0]} with clearance "
                f"{r.clearance} fits anywhere in this map, clear of the walls, the start, the target "
                f"and the fixed obstacles (the largest that fits has radius {max(largest, 0.0):.1f})"
            )
    if s.target.random and _free_target_points(s, 0.0, 1).shape[0] == 0:
        raise ScenarioError(
            f"{source}: target: random target with clearance {s.target.clearance} and "
            f"min_start_distance {s.target.min_start_distance} (start jitter radius "
            f"{s.start.jitter_radius}) has no free space in this map"
        )


#: Points per axis of the grids that check a map's free space at load time.
_GRID_MIN, _GRID_MAX = 201, 1201
_GRID_CHUNK = 1 << 16


def _grid(size: tuple[float, float]) -> tuple[Tensor, float]:
    """A grid over the map (spacing 1, 201 to 1201 points an axis): ``[P, 2]`` float64, spacing."""
    nx = min(_GRID_MAX, max(_GRID_MIN, int(size[0]) + 1))
    ny = min(_GRID_MAX, max(_GRID_MIN, int(size[1]) + 1))
    xs = torch.linspace(0.0, size[0], nx, dtype=torch.float64)
    ys = torch.linspace(0.0, size[1], ny, dtype=torch.float64)
    grid = torch.stack(torch.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)
    return grid, max(size[0] / (nx - 1), size[1] / (ny - 1))


def _fixed_circles(s: Scenario) -> tuple[Tensor, Tensor]:
    centers = torch.tensor([o.center for o in s.obstacles], dtype=torch.float64).reshape(-1, 2)
    radii = torch.tensor([o.radius for o in s.obstacles], dtype=torch.float64)
    return centers, radii


@functools.lru_cache(maxsize=64)
def _free_target_points(s: Scenario, margin: float = 0.0, max_points: int | None = None) -> Tensor:
    """Grid points (float64 ``[P, 2]``) where a random target obeys its rules from any jittered start.

    The obstacles are the fixed ones (emergent included). ``margin`` tightens every
    rule (so that the points stay valid in float32); ``max_points`` thins the set
    evenly (keep it small: results are cached per scenario; do not modify them).
    """
    grid, _ = _grid(s.size)
    centers, radii = _fixed_circles(s)
    present = torch.ones_like(radii, dtype=torch.bool)
    start = torch.tensor(s.start.position, dtype=torch.float64)
    rule = replace(
        s.target,
        clearance=s.target.clearance + margin,
        min_start_distance=s.target.min_start_distance + s.start.jitter_radius + margin,
    )
    keep = torch.cat(
        [_target_ok(chunk, centers, radii, present, s.size, start, rule) for chunk in grid.split(_GRID_CHUNK)]
    )
    points = grid[keep]
    if max_points is not None and points.shape[0] > max_points:
        points = points[torch.linspace(0, points.shape[0] - 1, max_points).long()]
    return points


@functools.lru_cache(maxsize=64)
def _largest_random_circle(s: Scenario) -> tuple[float, float]:
    """The largest radius a random circle can have at some grid point, and the grid spacing.

    Its rules: ``clearance`` from the walls, from the start beyond its jitter, from
    every fixed obstacle and from a fixed target's disc (``radius + clearance``).
    """
    r = s.random_obstacles
    assert r is not None
    grid, spacing = _grid(s.size)
    centers, radii = _fixed_circles(s)
    start = torch.tensor(s.start.position, dtype=torch.float64)
    goal = None if s.target.random else torch.tensor(s.target.position, dtype=torch.float64)
    best = -math.inf
    for p in grid.split(_GRID_CHUNK):
        x, y = p[:, 0], p[:, 1]
        room = torch.minimum(torch.minimum(x, s.size[0] - x), torch.minimum(y, s.size[1] - y))
        room = torch.minimum(room, _norm(p - start) - s.start.jitter_radius)
        if centers.shape[0] > 0:
            room = torch.minimum(room, (_norm(p.unsqueeze(-2) - centers) - radii).amin(-1))
        if goal is not None:
            room = torch.minimum(room, _norm(p - goal) - s.target.radius - s.target.clearance)
        best = max(best, float(room.max()) - r.clearance)
    return best, spacing


# ---------------------------------------------------------------------------
# Batched samplers shared by the generator and the env's per-episode draws

#: Where on the start-to-goal line a head-on circle's centre may lie (fractions).
HEAD_ON_FRACTION = (0.35, 0.65)
#: Where on the start-to-goal line an emergent circle's centre may lie (fractions).
EMERGENT_FRACTION = (0.55, 0.8)


def _uniform(shape: tuple[int, ...], low: Tensor | float, high: Tensor | float, gen: torch.Generator, like: Tensor) -> Tensor:
    u = torch.rand(shape, generator=gen, device=like.device, dtype=like.dtype)
    return low + (high - low) * u


def _norm(x: Tensor) -> Tensor:
    return torch.linalg.vector_norm(x, dim=-1)


def _target_margin(
    points: Tensor,
    centers: Tensor,
    radii: Tensor,
    present: Tensor,
    size: tuple[float, float],
    start: Tensor,
    target: Target,
) -> Tensor:
    """How far ``points [..., M, 2]`` are inside the random-target rules (>= 0: they obey them).

    The smallest slack of: ``clearance`` from each wall, ``min_start_distance``
    from ``start [..., 2]``, ``clearance`` from each present circle
    (``centers [..., K, 2]``, ``radii [..., K]``, ``present [..., K]``).
    """
    c = target.clearance
    x, y = points[..., 0], points[..., 1]
    margin = torch.minimum(torch.minimum(x, size[0] - x), torch.minimum(y, size[1] - y)) - c
    margin = torch.minimum(margin, _norm(points - start.unsqueeze(-2)) - target.min_start_distance)
    if centers.shape[-2] > 0:
        gap = _norm(points.unsqueeze(-2) - centers.unsqueeze(-3)) - radii.unsqueeze(-2) - c
        gap = gap.masked_fill(~present.unsqueeze(-2), math.inf)
        margin = torch.minimum(margin, gap.amin(-1))
    return margin


def _target_ok(*args: Any) -> Tensor:
    """Which points obey the random-target rules (the arguments of :func:`_target_margin`)."""
    return _target_margin(*args) >= 0


def sample_targets(
    centers: Tensor,
    radii: Tensor,
    present: Tensor,
    start: Tensor,
    size: tuple[float, float],
    target: Target,
    generator: torch.Generator,
    candidates: int = 64,
    max_rounds: int = 200,
) -> tuple[Tensor, Tensor]:
    """One uniform random target per row (``centers [n, K, 2]``, ``start [n, 2]``).

    Rejection sampling, ``candidates`` per row and round, all rows at once. Returns
    ``(goals [n, 2], drawn [n])``. It never raises: a row with no valid draw in
    ``max_rounds * candidates`` gets the best candidate it saw (the largest rule
    margin, which breaks a rule) and ``drawn`` False, for the caller to replace
    (the env takes a free grid point).
    """
    n = start.shape[0]
    dev = start.device
    out = torch.zeros_like(start)
    best = torch.full((n,), -math.inf, dtype=start.dtype, device=dev)
    todo = torch.ones(n, dtype=torch.bool, device=dev)
    for _ in range(max_rounds):
        idx = todo.nonzero().squeeze(-1)
        if idx.numel() == 0:
            break
        m = idx.numel()
        pts = torch.stack(
            (
                _uniform((m, candidates), 0.0, size[0], generator, start),
                _uniform((m, candidates), 0.0, size[1], generator, start),
            ),
            -1,
        )
        margin = _target_margin(pts, centers[idx], radii[idx], present[idx], size, start[idx], target)
        ok = margin >= 0
        found = ok.any(-1)
        # The first valid candidate keeps the draw uniform; failing rows remember
        # their best candidate so far.
        top, arg = margin.max(-1)
        pick = torch.where(found, ok.to(torch.int8).argmax(-1), arg)
        score = torch.where(found, math.inf, top)
        better = score > best[idx]
        rows = idx[better]
        out[rows] = pts[torch.arange(m, device=dev), pick][better]
        best[rows] = score[better]
        todo[idx[found]] = False
    return out, ~todo


def sample_obstacles(
    layout: RandomObstacles,
    start: Tensor,
    start_keepout: float,
    size: tuple[float, float],
    generator: torch.Generator,
    fixed_centers: Tensor | None = None,
    fixed_radii: Tensor | None = None,
    goal: Tensor | None = None,
    goal_keepout: float = 0.0,
    candidates: int = 32,
    head_on_candidates: int = 16,
    step_length: float = 1.0,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Draw up to ``layout.slots`` circles per row: ``centers [n, C, 2], radii [n, C],
    placed [n, C], appear_at [n, C]`` (int64 steps; 0 for all but the emergent slot).

    Every placed circle has its radius in ``layout.radius`` and keeps
    ``layout.clearance`` from the walls, from ``start [n, 2]`` beyond
    ``start_keepout`` (the start's jitter radius), from every fixed circle
    (``fixed_centers [K, 2]``, ``fixed_radii [K]``, emergent ones included), from
    the circles placed before it and, with a ``goal`` (``[2]`` or ``[n, 2]``), from
    the disc of radius ``goal_keepout`` around it.

    With a ``goal`` and ``layout.head_on > 0``, slot 0 of a row is, with probability
    ``head_on``, first tried across the start-to-goal line: ``head_on_candidates``
    centres on the line (fractions :data:`HEAD_ON_FRACTION`) with radii in range;
    the first that obeys every rule is kept, and where none does the slot is drawn
    like the others. With ``layout.emergent > 0`` and a ``goal``, the last slot is,
    with that probability, an emergent circle across the line (fractions
    :data:`EMERGENT_FRACTION`; drawn before the others), appearing ``(|c - start| - start_keepout - r - lead) /
    step_length`` steps in (at least 1); otherwise it stays empty. With a ``goal`` and
    ``layout.pair > 0``, slot 1 is, with that probability, first tried beside slot 0
    (``head_on_candidates`` centres ``r0 + r1 + gap`` from its centre, ``gap`` in
    ``layout.pair_gap``, at 30-150 degrees either side of the start-to-goal direction). The loop runs over the ``C``
    slots (a handful), each drawing its candidates for every row at once; a slot
    with no valid candidate stays empty (``placed`` false).
    """
    n, C = start.shape[0], layout.slots
    like = start
    dev = like.device
    centers = torch.zeros(n, C, 2, dtype=like.dtype, device=dev)
    radii = torch.zeros(n, C, dtype=like.dtype, device=dev)
    placed = torch.zeros(n, C, dtype=torch.bool, device=dev)
    lo, hi = layout.radius
    gap = layout.clearance
    rows = torch.arange(n, device=dev)
    goal_n = None if goal is None else goal.to(device=dev, dtype=like.dtype).expand(n, 2)
    has_fixed = fixed_centers is not None and fixed_centers.numel() > 0

    def valid(cand: Tensor, r: Tensor, k: int) -> Tensor:
        """Which candidates (``cand [n, M, 2]``, ``r [n, M]``) obey every rule in slot ``k``."""
        x, y = cand[..., 0], cand[..., 1]
        ok = (x - r >= gap) & (x + r <= size[0] - gap) & (y - r >= gap) & (y + r <= size[1] - gap)
        ok = ok & (_norm(cand - start.unsqueeze(-2)) - r >= start_keepout + gap)
        # Clear of every circle placed so far (slots not drawn yet are not placed).
        d = _norm(cand.unsqueeze(-2) - centers[:, None])
        ok = ok & ((d - r.unsqueeze(-1) - radii[:, None] >= gap) | ~placed[:, None]).all(-1)
        if has_fixed:
            d = _norm(cand.unsqueeze(-2) - fixed_centers.to(like.dtype))
            ok = ok & (d - r.unsqueeze(-1) - fixed_radii.to(like.dtype) >= gap).all(-1)
        if goal_n is not None:
            ok = ok & (_norm(cand - goal_n.unsqueeze(-2)) - r >= goal_keepout + gap)
        return ok

    def on_line(fraction: tuple[float, float]) -> Tensor:
        """``head_on_candidates`` centres per row on its start-to-goal line, ``[n, M, 2]``."""
        frac = _uniform((n, head_on_candidates), *fraction, generator, like)
        return start.unsqueeze(-2) + frac.unsqueeze(-1) * (goal_n - start).unsqueeze(-2)

    def next_to_first() -> tuple[Tensor, Tensor]:
        """``head_on_candidates`` circles per row beside slot 0, ``layout.pair_gap`` from it:
        centres ``[n, M, 2]``, radii ``[n, M]``."""
        m = head_on_candidates
        r = _uniform((n, m), lo, hi, generator, like)
        dist = radii[:, :1] + r + _uniform((n, m), *layout.pair_gap, generator, like)
        line = goal_n - start
        side = torch.where(torch.rand(n, m, generator=generator, device=dev, dtype=like.dtype) < 0.5, -1.0, 1.0)
        angle = torch.atan2(line[:, 1:], line[:, :1]) + side * _uniform((n, m), math.pi / 6, 5 * math.pi / 6,
                                                                          generator, like)
        return centers[:, :1] + dist.unsqueeze(-1) * torch.stack((angle.cos(), angle.sin()), -1), r

    head_on = goal_n is not None and layout.head_on > 0 and head_on_candidates > 0
    pair = goal_n is not None and layout.pair > 0 and layout.count >= 2 and head_on_candidates > 0
    appear = torch.zeros(n, C, dtype=torch.int64, device=dev)
    # The emergent slot (the last) is drawn first, so that the line has room for it.
    for k in ([layout.count] if layout.emergent > 0 else []) + list(range(layout.count)):
        if k == layout.count:  # the emergent slot
            if goal_n is None:
                continue
            pick = torch.rand(n, generator=generator, device=dev, dtype=like.dtype) < layout.emergent
            cand = on_line(EMERGENT_FRACTION)
            r = _uniform((n, head_on_candidates), lo, hi, generator, like)
            ok = valid(cand, r, k) & pick.unsqueeze(-1)
            first = ok.to(torch.int8).argmax(-1)
            centers[:, k], radii[:, k], placed[:, k] = cand[rows, first], r[rows, first], ok.any(-1)
            lead = _uniform((n,), *layout.emergent_lead, generator, like)
            gap_then = _norm(centers[:, k] - start) - start_keepout - radii[:, k] - lead
            appear[:, k] = torch.floor(gap_then / step_length).clamp(min=1).to(torch.int64)
            continue
        r = _uniform((n, candidates), lo, hi, generator, like)
        cx = _uniform((n, candidates), 0.0, 1.0, generator, like) * (size[0] - 2 * (r + gap)) + r + gap
        cy = _uniform((n, candidates), 0.0, 1.0, generator, like) * (size[1] - 2 * (r + gap)) + r + gap
        cand = torch.stack((cx, cy), -1)
        if k == 0 and head_on:
            pick = torch.rand(n, generator=generator, device=dev, dtype=like.dtype) < layout.head_on
            cand = torch.cat((on_line(HEAD_ON_FRACTION), cand), -2)
            r = torch.cat((_uniform((n, head_on_candidates), lo, hi, generator, like), r), -1)
            ok = valid(cand, r, k)
            ok[:, :head_on_candidates] &= pick.unsqueeze(-1)
        elif k == 1 and pair:
            pick = (torch.rand(n, generator=generator, device=dev, dtype=like.dtype) < layout.pair) & placed[:, 0]
            beside, r_beside = next_to_first()
            cand, r = torch.cat((beside, cand), -2), torch.cat((r_beside, r), -1)
            ok = valid(cand, r, k)
            ok[:, :head_on_candidates] &= pick.unsqueeze(-1)
        else:
            ok = valid(cand, r, k)
        found = ok.any(-1)
        first = ok.to(torch.int8).argmax(-1)
        centers[:, k] = cand[rows, first]
        radii[:, k] = r[rows, first]
        placed[:, k] = found
    return centers, radii, placed, appear


def generate_scenario(
    seed: int,
    count: int = 4,
    radius: tuple[float, float] = (20.0, 35.0),
    clearance: float = 10.0,
    size: tuple[float, float] = (300.0, 300.0),
    start_region: tuple[tuple[float, float], tuple[float, float]] = ((5.0, 5.0), (30.0, 30.0)),
    target_region: tuple[tuple[float, float], tuple[float, float]] | None = ((250.0, 250.0), (295.0, 295.0)),
    target_radius: float = 5.0,
    name: str | None = None,
) -> Scenario:
    """A seeded random map: start drawn in ``start_region`` heading for the target,
    obstacles by :func:`sample_obstacles`, target fixed in ``target_region`` (or
    random per episode when ``target_region`` is None)."""
    gen = torch.Generator().manual_seed(seed)
    like = torch.zeros(1, 2, dtype=torch.float64)
    (sx0, sy0), (sx1, sy1) = start_region
    start = torch.stack(
        (_uniform((1,), sx0, sx1, gen, like), _uniform((1,), sy0, sy1, gen, like)), -1
    )
    centers, radii, placed, _ = sample_obstacles(
        RandomObstacles(count, radius, clearance), start, 0.0, size, gen
    )
    target = Target(radius=target_radius, clearance=clearance)
    if target_region is not None:
        (tx0, ty0), (tx1, ty1) = target_region
        box = Target(radius=target_radius, clearance=clearance, min_start_distance=0.0)
        for _ in range(1000):
            pt = torch.stack((_uniform((1,), tx0, tx1, gen, like), _uniform((1,), ty0, ty1, gen, like)), -1)
            if bool(_target_ok(pt.unsqueeze(0), centers, radii, placed, size, start, box).all()):
                target = replace(box, position=(float(pt[0, 0]), float(pt[0, 1])))
                break
        else:
            raise ScenarioError(f"generate_scenario(seed={seed}): no free target in target_region")
    sx, sy = float(start[0, 0]), float(start[0, 1])
    aim = target.position or (size[0] / 2, size[1] / 2)
    heading = math.degrees(math.atan2(aim[1] - sy, aim[0] - sx))
    obstacles = tuple(
        Obstacle((float(c[0]), float(c[1])), float(r))
        for c, r, p in zip(centers[0], radii[0], placed[0], strict=True)
        if bool(p)
    )
    scenario = Scenario(
        name=name or f"random_{seed}",
        size=size,
        start=Start(position=(sx, sy), heading_deg=heading),
        target=target,
        obstacles=obstacles,
    )
    return scenario.validate(f"generate_scenario(seed={seed})")
