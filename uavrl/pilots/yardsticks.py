"""The classical planners a user would try first, flown beside every learned policy.

Each is a deterministic policy over the env's state (it reads positions and circles,
not the observation), evaluated with the same metrics, starts, episodes, maps and
scoring reward as the learners (:func:`uavrl.evaluation.evaluate.evaluate_scenarios`):

- ``apf``: greedy descent of the paper's field under the turn limit (input class
  ``local``: what the paper's observation holds);
- ``field-pursuit``: pure pursuit of the point ``distance`` down the geodesic field,
  half the angle a step (``map-wide``: exactly what ``env.route_preview`` shows a
  policy, at each preview distance a recipe uses);
- ``shortest-route``: the shortest route round the circles (grown by 4), pursued under
  the turn limit (``map-wide``: it reads the whole map);
- ``apf-geodesic``: greedy descent of the geodesic field (``map-wide``).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from torch import nn

from uavrl.config.provenance import PLANNER_CLASSES
from uavrl.config.recipes import EnvSection
from uavrl.pilots.experts import ShortestRoutePilot
from uavrl.pilots.planners import APFPlanner, FieldPursuit
from uavrl.world.apf import ApfParams
from uavrl.world.geodesic import GeodesicFields

__all__ = ["Yardstick", "PLANNERS", "yardsticks_for", "planner_env"]

#: The planners by their ``uavrl evaluate --planner`` name.
PLANNERS = tuple(PLANNER_CLASSES)
#: Field pursuit's distance where no recipe previews the route.
DEFAULT_PURSUIT_DISTANCE = 24.0


@dataclass(frozen=True)
class Yardstick:
    """One classical planner: ``kind`` (one of :data:`PLANNERS`) and, for field pursuit,
    the distance down the field of the point it pursues."""

    kind: str
    distance: float = DEFAULT_PURSUIT_DISTANCE

    def __post_init__(self) -> None:
        if self.kind not in PLANNERS:
            raise ValueError(f"planner: expected one of {', '.join(PLANNERS)}, got {self.kind!r}")
        if not self.distance > 0:
            raise ValueError(f"pursuit distance: expected a distance > 0, got {self.distance!r}")

    @property
    def label(self) -> str:
        return {"apf": "APF planner (paper's field)", "apf-geodesic": "APF planner (geodesic field)",
                "field-pursuit": f"field pursuit {self.distance:g} (geodesic field)",
                "shortest-route": "shortest-route pilot"}[self.kind]

    @property
    def key(self) -> str:
        """A name for MLflow metric keys: ``apf``, ``field-pursuit-24``, ``shortest-route``."""
        return f"{self.kind}-{self.distance:g}" if self.kind == "field-pursuit" else self.kind

    @property
    def input_class(self) -> str:
        return PLANNER_CLASSES[self.kind]

    def build(self, map_size: tuple[float, float], world=None) -> nn.Module:
        """The planner for maps of ``map_size`` and the vehicle of ``world`` (a
        :class:`uavrl.world.env.WorldParams`; the paper's by default)."""

        turn, step = (15.0, 1.0) if world is None else (world.turn_limit_deg, world.step_length)
        if self.kind == "apf":
            return APFPlanner(map_size, ApfParams(), turn, step)
        if self.kind == "apf-geodesic":
            return APFPlanner(map_size, ApfParams(), turn, step, geodesic=GeodesicFields(map_size))
        if self.kind == "field-pursuit":
            return FieldPursuit(GeodesicFields(map_size), self.distance, turn_limit_deg=turn)
        return ShortestRoutePilot(turn_limit_deg=turn, spacing=step)


def yardsticks_for(envs: Iterable) -> list[Yardstick]:
    """The planners to fly beside policies of these env sections: the APF planner, field
    pursuit at each route-preview distance they use (24 where none does) and the
    shortest-route pilot."""
    distances = sorted({float(e.route_preview) for e in envs if e.route_preview}) or [DEFAULT_PURSUIT_DISTANCE]
    return [Yardstick("apf"), *(Yardstick("field-pursuit", d) for d in distances), Yardstick("shortest-route")]


def planner_env(world=None):
    """The env section planners fly in: the paper's observation (they read the state, so
    the cheapest observation serves) in the policy's world."""

    return EnvSection() if world is None else EnvSection(world=world)
