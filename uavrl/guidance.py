"""Guidance by the shortest-route pilot: its action at every state the policy flies.

``algorithm.guidance`` (any algorithm) labels each collected batch with what the
privileged pilot (:class:`uavrl.experts.ShortestRoutePilot`) would do at each of its
states, and adds ``weight * |pi(s) - a_pilot(s)|^2`` to the actor's loss on every
transition (:meth:`uavrl.algos.base.Algorithm.imitation_loss`). This is DAgger inside
training: the states are the learner's own, so the term teaches it where it actually
flies, which demonstrations of the pilot's own routes do not (docs/results.md, "Why
the routes swerve late"). The pilot replans from where a UAV is once it is
``replan_distance`` off its route, so a state is labelled with the shortest route from
there, not with a way back to the route planned at the episode's start.

The pilot reads the whole map; the policy still sees only its observation, so the
policy a run ships plans from the paper's numbers alone: the pilot is a teacher in
training, never at flight time.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from uavrl.algos.base import EXPERT_ACTION_KEY
from uavrl.experts import ShortestRoutePilot
from uavrl.recipes import GuidanceSection

__all__ = ["EXPERT_ACTION_KEY", "PilotLabels"]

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
        self.pilot = ShortestRoutePilot(margin=section.margin, lookahead=section.lookahead,
                                        turn_limit_deg=turn_limit_deg, replan_distance=section.replan_distance,
                                        line_of_sight=section.line_of_sight, veer_left=section.veer_left,
                                        gain=section.gain)

    @torch.no_grad()
    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        """``batch`` with :data:`EXPERT_ACTION_KEY` ``[N, T, 1]`` set (in place)."""
        states = batch.select(*PILOT_KEYS)
        # A loop over time, not over UAVs: the pilot's pursuit is batched over the N
        # UAVs, and each step's labels depend on the routes the step before left.
        labels = [self.pilot(states[:, t].clone())["action"] for t in range(batch.shape[-1])]
        batch.set(EXPERT_ACTION_KEY, torch.stack(labels, dim=1))
        return batch
