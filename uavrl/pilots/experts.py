"""A privileged expert: the shortest route round the circles, flown under the turn limit.

:class:`ShortestRoutePilot` sees the whole map (every active circle, the goal), plans
the shortest path round the circles, each grown by a margin, from where the UAV is
(:func:`uavrl.pilots.planners.shortest_path`), and pursues it under the vehicle's 15° turn
limit. It plans again when the set of active circles changes (an emergent threat) and
at each new episode (and, with ``replan_distance``, when the UAV is that far off its
route: then it labels any state a learner reaches with the shortest route from there).
It is a policy like any other (reads the env's tensordict, writes ``"action"``), so it
is evaluated with the same metrics; it is also what a recipe's ``algorithm.guidance``
imitates in training (:mod:`uavrl.learning.guidance`).

It reads the whole map (input class ``map-wide``, :mod:`uavrl.config.provenance`): a yardstick
for every policy, and a teacher in training only (``algorithm.guidance.teacher: pilot``).
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from torch import nn

from uavrl.pilots.planners import shortest_path
from uavrl.world.geodesic import passage_margins

__all__ = ["ShortestRoutePilot"]


def _densify(path: list[tuple[float, float]], circles: list[tuple[float, float, float]], spacing: float) -> list[tuple[float, float]]:
    """Points every ``spacing`` along the path: straight between two points, along the
    circle where both lie on the same one (the shortest path's arcs)."""
    pts = [path[0]]
    for p, q in zip(path[:-1], path[1:], strict=True):
        arc = next(
            (c for c in circles if abs(math.dist(p, c[:2]) - c[2]) < 1e-4 and abs(math.dist(q, c[:2]) - c[2]) < 1e-4),
            None,
        )
        if arc is not None:
            cx, cy, r = arc
            a0 = math.atan2(p[1] - cy, p[0] - cx)
            d = (math.atan2(q[1] - cy, q[0] - cx) - a0 + math.pi) % (2 * math.pi) - math.pi
            n = max(1, math.ceil(abs(d) * r / spacing))
            pts += [(cx + r * math.cos(a0 + d * k / n), cy + r * math.sin(a0 + d * k / n)) for k in range(1, n + 1)]
        else:
            n = max(1, math.ceil(math.dist(p, q) / spacing))
            pts += [(p[0] + (q[0] - p[0]) * k / n, p[1] + (q[1] - p[1]) * k / n) for k in range(1, n + 1)]
    return pts


class ShortestRoutePilot(nn.Module):
    """Pure pursuit of the shortest route round the active circles, each grown by ``margin``.

    Args:
        margin: clearance kept from each circle's boundary (less where the UAV is
            already closer than that, and at most half the gap to the nearest other
            circle less 0.5 where that gap is 3 or more, so a wide margin never closes a
            gap the UAV fits through).
        lookahead: how far along the route the pursued point lies.
        turn_limit_deg: the vehicle's turn limit (the action's scale).
        spacing: distance between the route's points.
        replan_distance: plan again from where the UAV is once it is farther than this
            from its route (``None``: only at a new episode or when the circles change).
            A learner's states are then labelled with the route from where it is, not
            with a way back to the route planned at the episode's start.
        line_of_sight: aim at the farthest point of the route (every point up to
            ``4 * lookahead`` ahead, then one every ``lookahead``) that a straight line
            from the UAV reaches clear of every grown circle, where that is farther than
            ``lookahead``: a UAV beside its route
            then heads for the route's next tangent point, as a route planned from
            there would, instead of back onto the route first (which costs a turn
            there and one back).
        veer_left: plan with a route whose first leg heads right of its circle charged
            this much extra length (:func:`uavrl.pilots.planners.shortest_path`): where two
            routes are about as short (a map symmetric about the start-target line), the
            labels near the line all say the same side instead of flipping across it.
            Every plan charges it, from wherever the UAV is (a replan too).
        gain: the share of the heading error to the pursued point turned each step
            (within the turn limit): 1 turns onto it at once; less turns onto it over
            several steps, so a UAV beside its route is labelled with a gentle turn
            back instead of the turn limit.
    """

    def __init__(self, margin: float = 4.0, lookahead: float = 6.0, turn_limit_deg: float = 15.0, spacing: float = 1.0,
                 replan_distance: float | None = None, line_of_sight: bool = False, veer_left: float = 0.0,
                 gain: float = 1.0) -> None:
        super().__init__()
        if margin < 0 or lookahead <= 0 or spacing <= 0:
            raise ValueError(f"margin >= 0, lookahead > 0 and spacing > 0 expected, got {margin}, {lookahead}, {spacing}")
        if replan_distance is not None and replan_distance <= 0:
            raise ValueError(f"replan_distance: expected a number > 0 or None, got {replan_distance!r}")
        if not (math.isfinite(veer_left) and veer_left >= 0):
            raise ValueError(f"veer_left: expected a finite number >= 0, got {veer_left!r}")
        if not (math.isfinite(gain) and 0 < gain <= 1):
            raise ValueError(f"gain: expected a number in (0, 1], got {gain!r}")
        self.gain = float(gain)
        self.margin, self.lookahead, self.spacing = float(margin), float(lookahead), float(spacing)
        self.replan_distance = None if replan_distance is None else float(replan_distance)
        self.line_of_sight = bool(line_of_sight)
        self.veer_left = float(veer_left)
        self.planned = 0  # routes planned so far (a counter for tests and benchmarks)
        self.turn_limit = math.radians(turn_limit_deg)
        self._routes: torch.Tensor | None = None  # [N, P, 2], padded with the last point
        self._progress: torch.Tensor | None = None  # [N] index of the route point reached
        self._planned_for: torch.Tensor | None = None  # [N, K] the active circles each route avoids
        self._grown: torch.Tensor | None = None  # [N, K] each circle's radius as its route was planned round it

    def _plan(self, row: int, position: torch.Tensor, goal: torch.Tensor, centers: torch.Tensor, grown: torch.Tensor, active: torch.Tensor) -> list[tuple[float, float]]:
        """The densified shortest route round the active circles, of radii ``grown``."""
        p = (float(position[0]), float(position[1]))
        g = (float(goal[0]), float(goal[1]))
        circles = [(c[0], c[1], r) for c, r, a in zip(centers.tolist(), grown.tolist(), active.tolist(), strict=True) if a]
        length, path = shortest_path(p, g, circles, veer_left=self.veer_left)
        if not math.isfinite(length):
            path = [p, g]
        return _densify(path, circles, self.spacing)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        pos, heading = td["position"], td["heading"].reshape(-1)
        active = td["obstacle_active"]
        n = pos.shape[0]
        replan = td["steps"].reshape(-1) == 0
        if self._routes is None or self._routes.shape[0] != n or self._planned_for.shape != active.shape:
            replan = torch.ones(n, dtype=torch.bool, device=pos.device)
            self._routes = pos.new_zeros(n, 1, 2)
            self._progress = torch.zeros(n, dtype=torch.long, device=pos.device)
            self._planned_for = active.clone()
            self._grown = td["obstacle_radius"].clone()
        replan = replan | (active != self._planned_for).any(-1)
        near_idx = None
        if self.replan_distance is not None:
            near_idx = self._near(pos)
            replan = replan | (near_idx[0].amin(-1) > self.replan_distance)
        rows = replan.nonzero().reshape(-1).tolist()
        if rows:
            # One graph search per UAV per plan (once an episode, and again when a threat
            # appears): a visibility graph is not a batched tensor computation; the
            # per-step pursuit below is.
            # Each circle grown by the margin, but never over the UAV (a path has to start
            # outside every one) nor so far that it closes a gap (passage_margins). The
            # pursuit's line of sight keeps these radii.
            radii = td["obstacle_radius"]
            clear = passage_margins(pos, td["obstacle_center"], radii, active, self.margin)
            self._grown = torch.where(replan.unsqueeze(-1), radii + clear, self._grown)
            plans = {i: self._plan(i, pos[i], td["goal"][i], td["obstacle_center"][i], self._grown[i], active[i]) for i in rows}
            width = max(self._routes.shape[1], max(len(v) for v in plans.values()))
            routes = torch.cat((self._routes, self._routes[:, -1:].expand(n, width - self._routes.shape[1], 2)), 1)
            for i, pts in plans.items():
                t = torch.tensor(pts, dtype=pos.dtype, device=pos.device)
                routes[i] = torch.cat((t, t[-1:].expand(width - len(pts), 2)))
            self._routes = routes
            self._progress[replan] = 0
            self._planned_for = active.clone()
            self.planned += len(rows)
            near_idx = None  # the routes changed
        routes, width = self._routes, self._routes.shape[1]
        near, idx = near_idx if near_idx is not None else self._near(pos)
        self._progress = idx.gather(1, near.argmin(-1, keepdim=True)).squeeze(-1)
        target = (self._progress + round(self.lookahead / self.spacing)).clamp(max=width - 1)
        if self.line_of_sight:
            target = torch.maximum(target, self._farthest_visible(pos, td["obstacle_center"], td["obstacle_radius"], active))
        aim = routes[torch.arange(n, device=pos.device), target] - pos
        err = torch.atan2(aim[:, 1], aim[:, 0]) - heading
        err = torch.remainder(err + math.pi, 2 * math.pi) - math.pi
        td.set("action", (err * (self.gain / self.turn_limit)).clamp(-1.0, 1.0).unsqueeze(-1))
        return td

    def keep_rows(self, keep: torch.Tensor) -> None:
        """Keep the routes of rows ``keep`` only, in that order: a batch compacted onto
        its live rows (:func:`uavrl.evaluation.evaluate.run_episodes`) flies on without planning again."""
        if self._routes is None:
            return
        self._routes, self._progress = self._routes[keep], self._progress[keep]
        self._planned_for, self._grown = self._planned_for[keep], self._grown[keep]

    def _farthest_visible(self, pos: torch.Tensor, centers: torch.Tensor, radii: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
        """[N] index of the farthest route point ahead that the straight
        line from the UAV reaches clear of every active circle grown as its route was
        planned round it (less a tolerance for the route's own tangents: a line is never
        nearer a circle than the route); the progress where none is."""
        routes, width = self._routes, self._routes.shape[1]
        # Every point up to 4 lookaheads ahead, then one every lookahead to the route's end:
        # the far points only decide which way a straight leg points.
        step, near = max(1, round(self.lookahead / self.spacing)), int(4 * self.lookahead / self.spacing)
        ahead = torch.cat((torch.arange(near + 1, device=pos.device), torch.arange(near + step, max(width, near + step), step, device=pos.device)))
        idx = (self._progress.unsqueeze(-1) + ahead).clamp(max=width - 1)
        q = routes.gather(1, idx.unsqueeze(-1).expand(-1, -1, 2))  # [N, W, 2]
        # Grown as at the plan, not by the UAV's clearance now: that would let each step's
        # line graze a little nearer than the last one's.
        # Never below the circle itself (margin 0, or a route planned from within 0.5 of it).
        grown = torch.maximum(self._grown - 0.25 * self.spacing, radii)
        seg = q - pos.unsqueeze(1)  # [N, W, 2]
        rel = centers.unsqueeze(1) - pos.unsqueeze(1).unsqueeze(2)  # [N, 1, K, 2]
        t = ((rel * seg.unsqueeze(2)).sum(-1) / seg.square().sum(-1, keepdim=True).clamp(min=1e-9)).clamp(0.0, 1.0)
        closest = (rel - t.unsqueeze(-1) * seg.unsqueeze(2)).norm(dim=-1)  # [N, W, K] circle centre to the segment
        clear = ((closest >= grown.unsqueeze(1)) | ~active.unsqueeze(1)).all(-1)  # [N, W]
        return torch.where(clear, idx, self._progress.unsqueeze(-1)).amax(-1)

    def _near(self, pos: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(distances [N, W], route indices [N, W])`` from each UAV to the points of
        its route in a window from its progress on: progress only goes forward, within
        the window, or the nearest point of a route that comes back near itself would jump."""
        routes, width = self._routes, self._routes.shape[1]
        window = torch.arange(int(4 * self.lookahead / self.spacing) + 2, device=pos.device)
        idx = (self._progress.unsqueeze(-1) + window).clamp(max=width - 1)
        near = (routes.gather(1, idx.unsqueeze(-1).expand(-1, -1, 2)) - pos.unsqueeze(1)).norm(dim=-1)
        return near, idx
