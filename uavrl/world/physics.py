"""Kinematics and collision rules of the world, as pure batched torch functions.

The env (:mod:`uavrl.world.env`), the gymnasium view (through the env) and the bare
benchmark all call these, so there is one implementation of the physics.
Conventions (paper-spec section 8): headings in radians counter-clockwise from
+x; a positive action turns left; each step turns first, then flies.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = ["OUTCOME", "wrap_angle", "fly", "crashed", "reached", "outcome_of"]

#: Codes of the ``"outcome"`` entry: 0 while flying, then how the episode ended.
OUTCOME = {"flying": 0, "success": 1, "crash": 2, "range_exceeded": 3}


def wrap_angle(angle: Tensor) -> Tensor:
    """Wrap radians into ``[-pi, pi)``."""
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi


def fly(
    position: Tensor, heading: Tensor, action: Tensor, turn_limit: float, step_length: float
) -> tuple[Tensor, Tensor]:
    """One step: turn by ``clip(action, -1, 1) * turn_limit`` (radians), then fly ``step_length``.

    ``position [..., 2]``, ``heading [..., 1]``, ``action [..., 1]``.
    """
    heading = wrap_angle(heading + action.clamp(-1.0, 1.0) * turn_limit)
    step = torch.cat((torch.cos(heading), torch.sin(heading)), -1) * step_length
    return position + step, heading


def crashed(
    position: Tensor, centers: Tensor, radii: Tensor, active: Tensor, size: tuple[float, float]
) -> Tensor:
    """``[..., 1]`` bool: strictly inside an active circle, or on or beyond a wall."""
    inside = torch.linalg.vector_norm(position.unsqueeze(-2) - centers, dim=-1) < radii
    hit = (inside & active).any(-1, keepdim=True)
    x, y = position[..., :1], position[..., 1:]
    wall = (x <= 0) | (x >= size[0]) | (y <= 0) | (y >= size[1])
    return hit | wall


def reached(position: Tensor, goal: Tensor, goal_radius: float) -> Tensor:
    """``[..., 1]`` bool: strictly inside the target circle."""
    return torch.linalg.vector_norm(position - goal, dim=-1, keepdim=True) < goal_radius


def outcome_of(crash: Tensor, success: Tensor, out_of_range: Tensor) -> tuple[Tensor, Tensor]:
    """Resolve coinciding events (crash beats success beats range exceeded).

    Returns ``(outcome, terminated)``: the codes of :data:`OUTCOME` and the done flag.
    """
    success = success & ~crash
    out_of_range = out_of_range & ~crash & ~success
    outcome = (
        success.long() * OUTCOME["success"]
        + crash.long() * OUTCOME["crash"]
        + out_of_range.long() * OUTCOME["range_exceeded"]
    )
    return outcome, crash | success | out_of_range
