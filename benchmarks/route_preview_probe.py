"""A probe, not an option (yet): does seeing where the field's descent leads help a
policy turn when the shortest route turns? ``recipe_probe.py`` with the observation
extended by a preview of the route: the direction, in the body frame, from the UAV to
the point reached by following the geodesic field's descent for PREVIEW_DISTANCE
(12 by default, the pilot's aim), as (sin, cos) of the heading error to it.

It patches ``make_env`` (training, validation and evaluation) and the recipe's
observation size in this process only, so the models it saves load only here. The
recipe needs ``env.attraction: geodesic`` (the field it descends).

    python benchmarks/route_preview_probe.py TAG RECIPE [overrides ...] [--out probes.jsonl]
"""

from __future__ import annotations

import math
import os

import recipe_probe
import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite
from torchrl.envs import Transform

import uavrl.evaluate
import uavrl.stack
import uavrl.train
from uavrl.geodesic import GeodesicFields, field_lookup
from uavrl.recipes import EnvSection
from uavrl.transforms import PotentialProbes

DISTANCE = float(os.environ.get("PREVIEW_DISTANCE", "12"))
STEP = 2.0
WORLD = ("position", "heading", "goal", "obstacle_center", "obstacle_radius", "obstacle_active")


def descend(geo: GeodesicFields, position: torch.Tensor, goal, centers, radii, active,
            distance: float | None = None, step: float = STEP) -> torch.Tensor:
    """The point reached from ``position`` [B, 2] by following the field's descent for
    ``distance`` in steps of ``step`` (stopping short of the goal)."""
    distance = DISTANCE if distance is None else distance
    fields, rows = geo.maps(goal, centers, radii, active)
    d = 0.5 * max(geo.map_size) / geo.cells
    probe = torch.tensor([[d, 0.0], [-d, 0.0], [0.0, d], [0.0, -d], [0.0, 0.0]], device=position.device,
                         dtype=position.dtype)
    p = position
    for _ in range(int(round(distance / step))):
        v = field_lookup(fields, p.unsqueeze(1) + probe, geo.map_size, geo.cells, rows)  # [B, 5]
        g = torch.stack((v[:, 0] - v[:, 1], v[:, 2] - v[:, 3]), -1)
        move = -step * g / g.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        near = (v[:, 4:5] < step) | ((p - goal).norm(dim=-1, keepdim=True) < step)
        p = torch.where(near, p, p + move)
    return p


class RoutePreview(Transform):
    """``"observation"`` with (sin, cos) of the heading error to the field's descent
    point ``DISTANCE`` ahead appended."""

    def __init__(self, geo: GeodesicFields) -> None:
        super().__init__(in_keys=["observation"], out_keys=["observation"])
        self.geo = geo

    def _feature(self, td: TensorDictBase) -> torch.Tensor:
        pos, heading, goal, centers, radii, active = (td.get(k) for k in WORLD)
        target = descend(self.geo, pos, goal, centers, radii, active)
        v = target - pos
        err = torch.atan2(v[:, 1:2], v[:, 0:1]) - heading
        err = torch.atan2(torch.sin(err), torch.cos(err))
        return torch.cat((torch.sin(err), torch.cos(err)), -1).to(td.get("observation").dtype)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict.set("observation", torch.cat((next_tensordict.get("observation"),
                                                      self._feature(next_tensordict)), -1))
        return next_tensordict

    forward = _call

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        spec = observation_spec["observation"]
        low = torch.cat((spec.space.low, -torch.ones_like(spec.space.low[..., :2])), -1)
        high = torch.cat((spec.space.high, torch.ones_like(spec.space.high[..., :2])), -1)
        observation_spec["observation"] = Bounded(low, high, (*spec.shape[:-1], spec.shape[-1] + 2),
                                                  dtype=spec.dtype, device=spec.device)
        return observation_spec


_make_env = uavrl.stack.make_env
_observation_size = EnvSection.observation_size


def make_env(*args, **kwargs):
    env = _make_env(*args, **kwargs)
    geo = next(t.geodesic for t in env.transform if isinstance(t, PotentialProbes))
    if geo is not None:  # the paper's field: an env built only for its specs (load_policy's)
        env.append_transform(RoutePreview(geo))
    return env


def main() -> None:
    uavrl.stack.make_env = uavrl.train.make_env = uavrl.evaluate.make_env = make_env
    EnvSection.observation_size = property(lambda self: _observation_size.fget(self) + 2)
    recipe_probe.main()


assert math.isfinite(DISTANCE) and DISTANCE > 0
if __name__ == "__main__":
    main()
