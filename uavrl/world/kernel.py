"""The world's step and the paper's observation as plain torch calls, without TensorDicts.

``make_env`` is what users train on; this is the same step — the same pure
functions of :mod:`uavrl.world.physics`, :mod:`uavrl.world.apf` and :mod:`uavrl.world.transforms`,
called in the same order, so the numbers are identical (a test holds them to it) —
for the two places where TorchRL's per-step overhead would dominate: planning one
trajectory at batch 1 (the on-board planning time ``M_t``) and the bare-step
benchmark.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from uavrl.world.apf import ApfParams
from uavrl.world.env import UAVWorldEnv, WorldParams
from uavrl.world.geodesic import GeodesicFields, route_preview
from uavrl.world.physics import OUTCOME, crashed, fly, outcome_of, reached
from uavrl.world.transforms import (
    body_frame,
    minmax_normalise,
    nearest_obstacle_point,
    probe_offsets,
    probe_potentials,
)

__all__ = ["WorldState", "WorldKernel", "assemble_observation"]


def assemble_observation(
    position: Tensor, heading: Tensor, goal: Tensor, centers: Tensor, radii: Tensor, active: Tensor,
    range_used: Tensor, potential: Tensor, size: tuple[float, float], size_t: Tensor, diagonal: float,
    prev_action: Tensor | None = None,
    preview: Tensor | None = None,
) -> Tensor:
    """The paper's observation from the world's tensors and the raw probe potentials, in
    ``OBSERVATION_LAYOUT`` order (``prev_action``, then the route ``preview``
    [:func:`uavrl.world.geodesic.route_preview`], appended when given): the one assembly that
    the kernel and the exported planner share."""
    nearest = nearest_obstacle_point(position, centers, radii, active, size)
    parts = [
        body_frame(goal, position, heading, diagonal),
        body_frame(nearest, position, heading, diagonal),
        (position / size_t).clamp(0.0, 1.0),
        range_used.clamp(0.0, 1.0),
        minmax_normalise(potential),
    ]
    if prev_action is not None:
        parts.append(prev_action.clamp(-1.0, 1.0))
    if preview is not None:
        parts.append(preview)
    return torch.cat(parts, -1)


@dataclass
class WorldState:
    position: Tensor  # [N, 2]
    heading: Tensor  # [N, 1]
    goal: Tensor  # [N, 2]
    centers: Tensor  # [N, K, 2]
    radii: Tensor  # [N, K]
    appear_at: Tensor  # [N, K]
    steps: Tensor  # [N, 1]
    potential: Tensor  # [N, 26]: raw probe potentials of the current state
    prev_action: Tensor | None = None  # [N, 1]: the last action (observe_previous_action)
    preview: Tensor | None = None  # [N, 2]: the route preview of the current state (route_preview)


class WorldKernel:
    """Step and observe a batch of UAVs of one world (constants taken from a ``UAVWorldEnv``)."""

    def __init__(
        self,
        world: UAVWorldEnv,
        apf: ApfParams | None = None,
        reward_baseline: float = 0.5,
        turn_penalty: float = 0.0,
        compile: bool = False,
        observe_previous_action: bool = False,
        geodesic: GeodesicFields | None = None,
        probe_spacing: float | None = None,
        route_preview: float = 0.0,
    ) -> None:
        # With ``geodesic`` (``env.attraction: geodesic``) the probes' attraction is the
        # distance round the circles. Its memo is Python, so the probe kernel is not
        # compiled here; a step given the solved ``field`` is plain tensor work and
        # compiles as a whole (planning_time).
        self.geodesic = geodesic
        compile = compile and geodesic is None
        self._probe = torch.compile(probe_potentials, dynamic=True) if compile else probe_potentials
        self.size = world.size
        self.params: WorldParams = world.params
        self.goal_radius = world.scenario.target.radius
        self.turn_limit = world.turn_limit
        self.apf = apf or ApfParams()
        self.baseline = float(reward_baseline)
        self.turn_penalty = float(turn_penalty)
        self.observe_previous_action = bool(observe_previous_action)
        self.route_preview = float(route_preview)
        if self.route_preview and geodesic is None:
            raise ValueError("route_preview: the preview descends the geodesic field; the kernel needs geodesic=")
        self.dtype = world.dtype
        # The env's probes: spaced by the step length unless ``probe_spacing`` (make_env's PotentialProbes).
        spacing = self.params.step_length if probe_spacing is None else float(probe_spacing)
        self.offsets = probe_offsets(spacing=spacing).to(device=world.device, dtype=world.dtype)
        self.diagonal = math.hypot(*self.size)
        self.size_t = torch.tensor(self.size, device=world.device, dtype=world.dtype)

    def state_from(self, td) -> WorldState:
        """Take the state out of an env tensordict (e.g. ``make_env(...).reset()``)."""
        s = WorldState(
            td["position"], td["heading"], td["goal"], td["obstacle_center"], td["obstacle_radius"],
            td["obstacle_appear_at"], td["steps"], torch.empty(0),
        )
        s.potential = self._potentials(s, s.appear_at <= s.steps)
        s.preview = self._preview(s, s.appear_at <= s.steps)
        prev = td.get("prev_action", None)
        s.prev_action = prev if prev is not None else s.position.new_zeros((*s.position.shape[:-1], 1))
        return s

    def field_for(self, s: WorldState, steps: Tensor) -> Tensor:
        """The geodesic field [N, nx, ny] of the map as it is at ``steps`` (its emergent
        circles in from their step on), from the memo: solved here if it is new."""
        if self.geodesic is None:
            raise ValueError("field_for: this kernel has no geodesic attraction (geodesic=None)")
        return self.geodesic.fields(s.goal, s.centers, s.radii, s.appear_at <= steps)

    def _potentials(self, s: WorldState, active: Tensor, field: Tensor | None = None) -> Tensor:
        if field is not None:  # solved beforehand: pure tensor operations (compiles)
            return probe_potentials(s.position, s.heading, s.goal, s.centers, s.radii, active, self.offsets,
                                    self.size, self.apf, field=field)
        if self.geodesic is not None:
            return self._probe(s.position, s.heading, s.goal, s.centers, s.radii, active, self.offsets, self.size,
                               self.apf, self.geodesic)
        return self._probe(s.position, s.heading, s.goal, s.centers, s.radii, active, self.offsets, self.size, self.apf)

    def _preview(self, s: WorldState, active: Tensor, field: Tensor | None = None) -> Tensor | None:
        if not self.route_preview:
            return None
        if field is not None:
            return route_preview(field, s.position, s.heading, self.size, self.route_preview)
        fields, rows = self.geodesic.maps(s.goal, s.centers, s.radii, active)
        return route_preview(fields, s.position, s.heading, self.size, self.route_preview, rows)

    def observation(self, s: WorldState) -> Tensor:
        """The 33 numbers of ``make_env``'s ``"observation"`` (34 with the previous action; the route preview appends 2)."""
        return assemble_observation(
            s.position, s.heading, s.goal, s.centers, s.radii, s.appear_at <= s.steps,
            s.steps.to(self.dtype) / self.params.max_steps, s.potential, self.size, self.size_t, self.diagonal,
            s.prev_action if self.observe_previous_action else None, s.preview,
        )

    def step(self, s: WorldState, action: Tensor, field: Tensor | None = None) -> tuple[WorldState, Tensor, Tensor]:
        """One step: the next state, the reward ``[N, 1]`` and the outcome ``[N, 1]`` (0: flying).

        ``field``: with the geodesic attraction, the field of the map as it is after the
        step (:meth:`field_for` with ``s.steps + 1``); ``None`` looks it up in the memo."""
        p = self.params
        position, heading = fly(s.position, s.heading, action, self.turn_limit, p.step_length)
        steps = s.steps + 1
        active = s.appear_at <= steps
        crash = crashed(position, s.centers, s.radii, active, self.size)
        success = reached(position, s.goal, self.goal_radius)
        outcome, terminated = outcome_of(crash, success, steps >= p.max_steps)
        world_reward = torch.where(
            outcome == OUTCOME["success"], p.arrival_reward, torch.where(terminated, p.failure_reward, 0.0)
        ).to(self.dtype)
        nxt = WorldState(position, heading, s.goal, s.centers, s.radii, s.appear_at, steps, torch.empty(0))
        nxt.potential = self._potentials(nxt, active, field)
        nxt.preview = self._preview(nxt, active, field)
        nxt.prev_action = action.clamp(-1.0, 1.0).to(self.dtype)
        reward = world_reward + ((s.potential[..., :1] - nxt.potential[..., :1]) - self.baseline).to(self.dtype)
        if self.turn_penalty > 0:
            reward = reward - (self.turn_penalty * action.clamp(-1.0, 1.0).abs().sum(-1, keepdim=True)).to(self.dtype)
        return nxt, reward, outcome
