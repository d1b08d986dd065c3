"""Yardsticks beside the learned planners.

- :class:`APFPlanner`: the classic artificial-potential-field planner the paper
  starts from: each step, turn to the candidate heading (within the same 15° limit)
  whose next position has the lowest potential. It is a policy like any other
  (reads the env's tensordict, writes ``"action"``), so it is evaluated with the
  same metrics on the same batched episodes; it shows the local minima the paper
  motivates RL with.
- :class:`FieldPursuit`: turn toward the point some way down the geodesic field
  (:func:`uavrl.world.geodesic.route_preview`, what ``env.route_preview`` shows a policy),
  by a fixed share of the angle each step: pure pursuit of the field's shortest route.
- :func:`shortest_path_length`: the length of the shortest collision-free path
  from the start to the target (a tangent visibility graph over the circles,
  Dijkstra), the lower bound of ``M_l`` (no turn limit).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from torch import nn

from uavrl.world.apf import ApfParams, total_potential
from uavrl.world.geodesic import GeodesicFields, pursuit_action, route_preview
from uavrl.world.scenarios import Obstacle, Scenario, resolve_scenario

__all__ = ["APFPlanner", "FieldPursuit", "shortest_path_length", "shortest_path"]


class APFPlanner(nn.Module):
    """Greedy descent of the potential field under the turn limit.

    Args:
        map_size: for wall repulsion (as in the env).
        params: the potential field (the env's by default).
        turn_limit_deg, step_length: the vehicle's (as in the env).
        candidates: number of evenly spaced turn commands in [-1, 1] tried each step.
        geodesic: descend the field whose attraction is the distance round the circles
            (``env.attraction: geodesic``); ``None``: the paper's field.
    """

    def __init__(
        self,
        map_size: tuple[float, float],
        params: ApfParams | None = None,
        turn_limit_deg: float = 15.0,
        step_length: float = 1.0,
        candidates: int = 31,
        geodesic: GeodesicFields | None = None,
    ) -> None:
        super().__init__()
        self.map_size = (float(map_size[0]), float(map_size[1]))
        self.geodesic = geodesic
        self.params = params or ApfParams()
        self.turn_limit = math.radians(turn_limit_deg)
        self.step_length = float(step_length)
        if candidates < 3 or candidates % 2 == 0:
            raise ValueError(f"candidates: expected an odd integer >= 3, got {candidates!r}")
        half = candidates // 2
        # k / half exactly: 0 (straight on) is one of the commands.
        self.register_buffer("commands", torch.arange(-half, half + 1, dtype=torch.float32) / half)

    def choose(
        self,
        position: torch.Tensor,
        heading: torch.Tensor,
        goal: torch.Tensor,
        centers: torch.Tensor,
        radii: torch.Tensor,
        appear_at: torch.Tensor,
        steps: torch.Tensor,
    ) -> torch.Tensor:
        """The turn command ``[N, 1]`` whose next position has the lowest potential."""
        cmds = self.commands.to(position.dtype)
        h = heading + cmds * self.turn_limit  # [N, C]
        nxt = position.unsqueeze(-2) + self.step_length * torch.stack((torch.cos(h), torch.sin(h)), -1)
        # Obstacles as they will be after the step (an emergent one counts from its step on).
        active = appear_at <= steps + 1
        along = None if self.geodesic is None else self.geodesic.distance(nxt, goal, centers, radii, active)
        u = total_potential(nxt, goal, centers, radii, active, self.map_size, self.params, along)
        u = u + 1e-9 * cmds.abs()  # ties go to the straightest command
        return cmds[u.argmin(-1, keepdim=True)]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        action = self.choose(
            td["position"], td["heading"], td["goal"], td["obstacle_center"], td["obstacle_radius"],
            td["obstacle_appear_at"], td["steps"],
        )
        td.set("action", action)
        return td


class FieldPursuit(nn.Module):
    """Pure pursuit down the geodesic field: each step, turn by ``gain`` times the angle
    to the point ``distance`` down the field (:func:`uavrl.world.geodesic.route_preview`),
    within the turn limit. No learning and no map search beyond the field itself: the
    yardstick of what ``env.route_preview`` alone gives a policy.

    Args:
        geodesic: the fields to descend (their map size, margin and solver).
        distance: how far down the field the point pursued lies.
        gain: the share of the angle turned each step (1: all of it, up to the limit).
        turn_limit_deg: the vehicle's (as in the env).
    """

    def __init__(self, geodesic: GeodesicFields, distance: float = 24.0, gain: float = 0.5,
                 turn_limit_deg: float = 15.0) -> None:
        super().__init__()
        if not distance > 0 or not gain > 0:
            raise ValueError(f"FieldPursuit: expected distance > 0 and gain > 0, got {distance!r} and {gain!r}")
        self.geodesic, self.distance, self.gain = geodesic, float(distance), float(gain)
        self.turn_limit = math.radians(turn_limit_deg)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        active = td["obstacle_appear_at"] <= td["steps"]
        fields, rows = self.geodesic.maps(td["goal"], td["obstacle_center"], td["obstacle_radius"], active)
        sin_cos = route_preview(fields, td["position"], td["heading"], self.geodesic.map_size, self.distance, rows)
        td.set("action", pursuit_action(sin_cos, self.gain, self.turn_limit))
        return td


# ---------------------------------------------------------------------------
# Shortest path: tangent visibility graph over circles


def _segment_clear(p, q, circles, skip=(), eps=1e-7) -> bool:
    px, py = p
    dx, dy = q[0] - px, q[1] - py
    seg2 = dx * dx + dy * dy
    for i, (cx, cy, r) in enumerate(circles):
        if seg2 == 0:
            d = math.hypot(cx - px, cy - py)
        else:
            t = max(0.0, min(1.0, ((cx - px) * dx + (cy - py) * dy) / seg2))
            d = math.hypot(px + t * dx - cx, py + t * dy - cy)
        if d < r - eps * max(1.0, r) and i not in skip:
            return False
        if i in skip and d < r - 1e-6 * max(1.0, r):
            return False
    return True


def _point_tangents(p, c, r):
    """Tangent points on circle (c, r) seen from p (two, or none when p is inside)."""
    dx, dy = p[0] - c[0], p[1] - c[1]
    d = math.hypot(dx, dy)
    if d <= r:
        return []
    base = math.atan2(dy, dx)
    a = math.acos(r / d)
    return [(c[0] + r * math.cos(base + s * a), c[1] + r * math.sin(base + s * a)) for s in (1, -1)]


def _circle_tangents(c1, r1, c2, r2):
    """Bitangent segments between two circles: external (2) and internal (2, if disjoint)."""
    out = []
    dx, dy = c2[0] - c1[0], c2[1] - c1[1]
    d = math.hypot(dx, dy)
    if d == 0:
        return out
    base = math.atan2(dy, dx)
    for sign in (1, -1):  # +1: external, -1: internal
        rr = r1 - sign * r2
        if abs(rr) > d:
            continue
        a = math.acos(rr / d)
        for s in (1, -1):
            ang = base + s * a
            t1 = (c1[0] + r1 * math.cos(ang), c1[1] + r1 * math.sin(ang))
            ang2 = ang if sign == 1 else ang + math.pi
            t2 = (c2[0] + r2 * math.cos(ang2), c2[1] + r2 * math.sin(ang2))
            out.append((t1, t2))
    return out


def _arc_clear(c, r, a0, a1, circles, own, samples=16) -> bool:
    for k in range(1, samples):
        a = a0 + (a1 - a0) * k / samples
        x, y = c[0] + r * math.cos(a), c[1] + r * math.sin(a)
        for i, (cx, cy, rr) in enumerate(circles):
            if i != own and math.hypot(x - cx, y - cy) < rr - 1e-9:
                return False
    return True


def shortest_path(
    start: Sequence[float],
    goal: Sequence[float],
    obstacles: Sequence[Obstacle] | Sequence[tuple[float, float, float]],
    veer_left: float = 0.0,
) -> tuple[float, list[tuple[float, float]]]:
    """Length and waypoints of the shortest path from ``start`` to ``goal`` around circles.

    ``veer_left`` charges a path whose first leg heads right of the circle it goes for
    (passing it on its right-hand side, seen from ``start``) that much extra length in
    the search: of two paths that differ by less, the one veering left wins. A tie
    between mirror-image routes (a map symmetric about the start-target line) is then
    broken the same way every time, not by rounding. The length returned is the path's
    own.
    """
    if not (math.isfinite(veer_left) and veer_left >= 0):
        raise ValueError(f"veer_left: expected a finite number >= 0, got {veer_left!r}")
    circles = [(o.center[0], o.center[1], o.radius) if isinstance(o, Obstacle) else tuple(o) for o in obstacles]
    start, goal = (float(start[0]), float(start[1])), (float(goal[0]), float(goal[1]))
    nodes: list[tuple[float, float]] = [start, goal]
    on_circle: list[int | None] = [None, None]
    edges: dict[int, list[tuple[int, float]]] = {0: [], 1: []}
    # The way round its circle a leg from the start goes on at its tangent point (+1
    # counterclockwise: the leg heads right of the circle; -1 clockwise): the arcs that
    # leave such a point the other way are kinks, never on a shortest path, but with a
    # charge on one side a hook through the other side's point would dodge it. The +1
    # points are those whose leg from the start carries veer_left.
    onward: dict[int, int] = {}

    def add_node(p, circle):
        nodes.append(p)
        on_circle.append(circle)
        edges[len(nodes) - 1] = []
        return len(nodes) - 1

    def add_edge(i, j, w):
        edges[i].append((j, w))
        edges[j].append((i, w))

    def add_arc(k, m, w, way):
        """The arc from ``k`` to ``m`` going ``way`` (+1 counterclockwise) round, both ways
        along it, leaving out a direction that leaves a start's tangent point backwards."""
        if onward.get(k, way) == way:
            edges[k].append((m, w))
        if onward.get(m, -way) == -way:
            edges[m].append((k, w))

    if _segment_clear(start, goal, circles):
        add_edge(0, 1, math.dist(start, goal))
    for idx, p in ((0, start), (1, goal)):
        for ci, (cx, cy, r) in enumerate(circles):
            for t in _point_tangents(p, (cx, cy), r):
                if _segment_clear(p, t, circles, skip=(ci,)):
                    # From the start: t right of the ray to the centre is a leg veering right.
                    right = idx == 0 and (cx - p[0]) * (t[1] - p[1]) - (cy - p[1]) * (t[0] - p[0]) < 0
                    k = add_node(t, ci)
                    add_edge(idx, k, math.dist(p, t) + (veer_left if right else 0.0))
                    if idx == 0:
                        onward[k] = 1 if right else -1
    for i, (x1, y1, r1) in enumerate(circles):
        for j in range(i + 1, len(circles)):
            x2, y2, r2 = circles[j]
            for t1, t2 in _circle_tangents((x1, y1), r1, (x2, y2), r2):
                if _segment_clear(t1, t2, circles, skip=(i, j)):
                    add_edge(add_node(t1, i), add_node(t2, j), math.dist(t1, t2))
    # Arcs between the tangent points on each circle, both ways round.
    for ci, (cx, cy, r) in enumerate(circles):
        pts = [k for k, c in enumerate(on_circle) if c == ci]
        angles = {k: math.atan2(nodes[k][1] - cy, nodes[k][0] - cx) for k in pts}
        for a_i, k in enumerate(pts):
            for m in pts[a_i + 1 :]:
                a0, a1 = angles[k], angles[m]
                delta = (a1 - a0) % (2 * math.pi)
                for lo, span, way in ((a0, delta, 1), (a1, 2 * math.pi - delta, -1)):
                    if _arc_clear((cx, cy), r, lo, lo + span, circles, ci):
                        add_arc(k, m, r * span, way)
    dist = {0: 0.0}
    prev: dict[int, int] = {}
    heap = [(0.0, 0)]
    while heap:
        d, u = heapq.heappop(heap)
        if u == 1:
            break
        if d > dist.get(u, math.inf):
            continue
        for v, w in edges[u]:
            nd = d + w
            if nd < dist.get(v, math.inf):
                dist[v], prev[v] = nd, u
                heapq.heappush(heap, (nd, v))
    if 1 not in dist:
        return math.inf, []
    path, u, first = [goal], 1, 1
    while u != 0:
        first, u = u, prev[u]
        path.append(nodes[u])
    # The search's cost has the charge in it; the length is the legs' and arcs' own.
    return dist[1] - (veer_left if onward.get(first) == 1 else 0.0), path[::-1]


def shortest_path_length(scenario: str | Scenario, include_emergent: bool = False) -> float:
    """Shortest collision-free length from the start into the target circle (centre distance
    minus the target radius): the lower bound of ``M_l``.

    Emergent obstacles are left out by default: a route may pass their place before they
    appear, so leaving them in would not give a lower bound.
    """
    s = resolve_scenario(scenario)
    if s.target.position is None:
        raise ValueError(f"{s.name}: a random target has no single shortest path")
    obstacles = [o for o in s.obstacles if include_emergent or o.appear_at == 0]
    length, _ = shortest_path(s.start.position, s.target.position, obstacles)
    return max(0.0, length - s.target.radius)
