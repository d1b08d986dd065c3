"""Guidance by the shortest-route pilot: its action at every state the policy flies.

``algorithm.guidance`` (any algorithm) labels each collected batch with what the
privileged pilot (:class:`uavrl.pilots.experts.ShortestRoutePilot`) would do at each of its
states, and adds ``weight * |pi(s) - a_pilot(s)|^2`` to the actor's loss on every
transition (:meth:`uavrl.learning.algos.base.Algorithm.guidance_loss`). This is DAgger inside
training: the states are the learner's own, so the term teaches it where it actually
flies, which demonstrations of the pilot's own routes do not. The pilot replans from
where a UAV is once it is :data:`REPLAN_DISTANCE` off its route, so a state is labelled
with the shortest route from there, not with a way back to the route planned at the
episode's start.

The pilot reads the whole map (input class ``map-wide``); it is a teacher in training
only, never at flight time. The policy flies on its own observation, whatever class
that is (:mod:`uavrl.config.provenance`): the paper's 33 numbers (``local``), or, with
``env.attraction: geodesic`` or ``env.route_preview``, inputs solved from the whole map
at flight time (``map-wide``).

``teacher: preview`` labels with :class:`PreviewLabels` instead: field pursuit
(:class:`uavrl.pilots.planners.FieldPursuit`) read off the observation's route preview
(``env.route_preview``), so every label is an exact function of what the policy sees.
The pilot's label is not: it depends on the route planned at the episode's start and
on the whole map, which the policy can only guess at.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase

from uavrl.config.recipes import GuidanceSection
from uavrl.learning.algos.base import EXPERT_ACTION_KEY
from uavrl.pilots.experts import ShortestRoutePilot
from uavrl.world.geodesic import pursuit_action

__all__ = ["EXPERT_ACTION_KEY", "PilotLabels", "PreviewLabels"]

#: The teacher pilot's clearance from the circles, and how far off its route a UAV is
#: when it plans again from where the UAV is.
MARGIN, REPLAN_DISTANCE = 4.0, 3.0

#: What the pilot reads of the env's tensordict.
PILOT_KEYS = ("position", "heading", "goal", "obstacle_center", "obstacle_radius", "obstacle_active", "steps")


class PilotLabels:
    """Labels collected batches ``[N, T]`` (UAVs, time) with the pilot's action.

    The pilot keeps a route per UAV between calls, so the batches must come in the
    order they were collected, as a collector gives them. A resumed run starts with no
    routes and plans them from where the UAVs are (the label of a UAV on its route is
    the same either way).
    """

    def __init__(self, section: GuidanceSection, turn_limit_deg: float) -> None:
        self.pilot = ShortestRoutePilot(margin=MARGIN, lookahead=section.lookahead, turn_limit_deg=turn_limit_deg,
                                        replan_distance=REPLAN_DISTANCE, gain=section.gain)

    @torch.no_grad()
    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        """``batch`` with :data:`EXPERT_ACTION_KEY` ``[N, T, 1]`` set (in place)."""
        states = batch.select(*PILOT_KEYS)
        # A loop over time, not over UAVs: the pilot's pursuit is batched over the N
        # UAVs, and each step's labels depend on the routes the step before left.
        labels = [self.pilot(states[:, t].clone())["action"] for t in range(batch.shape[-1])]
        batch.set(EXPERT_ACTION_KEY, torch.stack(labels, dim=1))
        return batch


class PreviewLabels:
    """Labels a batch of any shape with field pursuit of the observation's route preview.

    The observation's last two numbers are (sin, cos) of the angle ``theta`` from the
    heading to the point ``env.route_preview`` down the geodesic field
    (:class:`uavrl.world.transforms.RoutePreview`, appended last); the label is
    ``clamp(gain * theta / turn_limit, -1, 1)``, the action of
    :class:`uavrl.pilots.planners.FieldPursuit` at that distance and gain. No state is kept
    between batches and nothing but the observation is read.
    """

    def __init__(self, section: GuidanceSection, turn_limit_deg: float) -> None:
        if not turn_limit_deg > 0:
            raise ValueError(f"PreviewLabels: expected turn_limit_deg > 0, got {turn_limit_deg!r}")
        self.gain, self.turn_limit = float(section.gain), math.radians(turn_limit_deg)

    def actions(self, observation: torch.Tensor) -> torch.Tensor:
        """The teacher's action ``[..., 1]`` for observations ``[..., D]`` ending in the preview."""
        return pursuit_action(observation[..., -2:], self.gain, self.turn_limit)

    @torch.no_grad()
    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        """``batch`` with :data:`EXPERT_ACTION_KEY` ``[..., 1]`` set (in place)."""
        batch.set(EXPERT_ACTION_KEY, self.actions(batch["observation"]))
        return batch
