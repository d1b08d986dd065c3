"""Geodesic distance to the goal around the circles: the length of the shortest route
from each point of the map, on a grid, batched over maps.

The paper's reward pays the decrease of the potential field each step. With a
discount of 0.99 a policy that learns it flies greedily down the field: straight at
the goal, then round a circle once its repulsion is felt. That route is 8-12 % longer
than the shortest one, and where the attraction and the repulsion balance the policy
dithers left and right. A reward that pays the decrease of the *geodesic* distance is
greatest along the shortest route itself, so a greedy policy flies it
(``env.shaping: geodesic``, :class:`uavrl.world.transforms.GeodesicProgress`).

The distance solves the eikonal equation ``|grad D| = c`` with ``D = 0`` at the goal,
by the Jacobi form of Dijkstra's relaxation on a grid with a 32-neighbour stencil
(:data:`STENCIL`: every direction (di, dj) with |di|, |dj| <= 3 in lowest terms, within
about 1.3 % of the Euclidean length in any direction), every map of the batch at once. The cost ``c`` is 1 in open
space, rises linearly over a ``margin`` around each circle and is ``1 + band_cost``
inside it, so the shortest route keeps a margin where it can and the field is finite
everywhere (a UAV that strays into a circle's margin is still guided out).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import Tensor

__all__ = ["GEODESIC_BAND_COST", "GEODESIC_CELLS", "GEODESIC_SOLVERS", "geodesic_field", "geodesic_grid_shape",
           "field_lookup", "field_cells", "GeodesicFields", "STENCIL", "TANGENT_SAMPLES", "passage_margins", "solve_fields",
           "tangent_distance", "tangent_field", "ROUTE_PREVIEW_STEP", "field_descent", "route_preview"]

#: Grid cells along the map's longer side, and the cost inside a circle above open
#: space's 1: the defaults every field of the env is solved with.
GEODESIC_CELLS = 100
GEODESIC_BAND_COST = 4.0

#: (di, dj) offsets of the 32-neighbour stencil: every direction (di, dj) with
#: |di|, |dj| <= 3 in lowest terms, at most 18.4 degrees apart.
STENCIL: tuple[tuple[int, int], ...] = tuple(
    (di, dj) for di in range(-3, 4) for dj in range(-3, 4)
    if (di, dj) != (0, 0) and math.gcd(abs(di), abs(dj)) == 1
)


def _cost(xs: Tensor, ys: Tensor, centers: Tensor, radii: Tensor, active: Tensor, margin: float,
          band_cost: float) -> Tensor:
    """Traversal cost [B, nx, ny] at the grid nodes: 1, rising by ``band_cost`` over the margin."""
    px = xs.view(1, -1, 1, 1)
    py = ys.view(1, 1, -1, 1)
    cx = centers[..., 0].unsqueeze(1).unsqueeze(1)  # [B, 1, 1, K]
    cy = centers[..., 1].unsqueeze(1).unsqueeze(1)
    gap = torch.sqrt((px - cx).square() + (py - cy).square()) - radii.unsqueeze(1).unsqueeze(1)
    depth = ((margin - gap) / max(margin, 1e-6)).clamp(0.0, 1.0)
    depth = depth.masked_fill(~active.unsqueeze(1).unsqueeze(1), 0.0)
    return 1.0 + band_cost * depth.amax(-1)


@torch.no_grad()
def geodesic_field(
    goal: Tensor,
    centers: Tensor,
    radii: Tensor,
    active: Tensor,
    size: tuple[float, float],
    cells: int = GEODESIC_CELLS,
    margin: float = 5.0,
    band_cost: float = GEODESIC_BAND_COST,
    check_every: int = 16,
) -> Tensor:
    """The geodesic distance to ``goal`` [B, 2] at the nodes of a grid over the map.

    ``centers`` [B, K, 2], ``radii`` [B, K], ``active`` [B, K] (inactive circles are
    not there). The grid has ``cells`` cells along the longer side, the same spacing
    on both; node ``(i, j)`` is the point ``(i h, j h)``. Returns [B, nx, ny].
    """
    h = max(float(size[0]), float(size[1])) / cells
    nx, ny = geodesic_grid_shape(size, cells)
    dev, dt = goal.device, goal.dtype
    xs = torch.arange(nx, device=dev, dtype=dt) * h
    ys = torch.arange(ny, device=dev, dtype=dt) * h
    cost = _cost(xs, ys, centers, radii, active, margin, band_cost)
    # Seed: the exact (Euclidean) distance at every node that sees the goal past every
    # circle and its margin; the relaxation fills in the nodes behind circles.
    gx, gy = goal[:, 0].view(-1, 1, 1), goal[:, 1].view(-1, 1, 1)
    to_goal = torch.sqrt((xs.view(1, -1, 1) - gx).square() + (ys.view(1, 1, -1) - gy).square())
    inf = torch.tensor(float("inf"), device=dev, dtype=dt)
    dist = torch.where(_sees_goal(xs, ys, goal, centers, radii + margin, active), to_goal, inf)
    pad = 3
    big = torch.full((goal.shape[0], nx + 2 * pad, ny + 2 * pad), float("inf"), device=dev, dtype=dt)
    edges = [(di, dj, h * math.hypot(di, dj)) for di, dj in STENCIL]
    seen = ~torch.isinf(dist).flatten(1).any(-1)  # [B]: maps whose every node sees the goal
    if bool(seen.all()):  # the seed is the field
        return dist
    seed = dist
    costs = [0.5 * (cost + _shifted(cost, di, dj, pad, big, fill=1.0 + band_cost)) * length for di, dj, length in edges]
    for it in range(4 * (nx + ny)):  # a bound far above the relaxations any map needs
        prev = dist
        big[:, pad:-pad, pad:-pad] = dist
        for (di, dj, _), step in zip(edges, costs, strict=True):
            dist = torch.minimum(dist, big[:, pad + di: pad + di + nx, pad + dj: pad + dj + ny] + step)
        if (it + 1) % check_every == 0 and torch.equal(dist, prev):
            break
    # A map that sees the goal from everywhere keeps its seed, as when solved alone (the
    # relaxation can move it by rounding): a map's field does not depend on its batch.
    return torch.where(seen.view(-1, 1, 1), seed, dist)


#: The field's solvers (``make_env(geodesic_solver=)``): the grid relaxation of
#: :func:`geodesic_field` and the exact routes round the circles of :func:`tangent_field`.
GEODESIC_SOLVERS = ("stencil", "tangent")

#: Points on each circle's margin where :func:`tangent_field` solves the distance (every 3.75°).
TANGENT_SAMPLES = 96


def _clear(p: Tensor, q: Tensor, centers: Tensor, radius: Tensor, active: Tensor,
           skip: Tensor | None = None) -> Tensor:
    """[B, X]: the segment ``p`` -> ``q`` ([B, X, 2]) misses every active circle of
    ``radius`` [B, K] (circle ``k`` not checked where ``skip`` [B, X, K] or [K] is true)."""
    d = (q - p).unsqueeze(2)
    c = centers.unsqueeze(1)  # [B, 1, K, 2]
    start = p.unsqueeze(2)
    t = (((c - start) * d).sum(-1) / d.square().sum(-1).clamp_min(1e-12)).clamp(0.0, 1.0)
    gap = (start + t.unsqueeze(-1) * d - c).norm(dim=-1)  # [B, X, K]
    hit = (gap < radius.unsqueeze(1)) & active.unsqueeze(1)
    if skip is not None:
        hit = hit & ~skip
    return ~hit.any(-1)


def passage_margins(point: Tensor, centers: Tensor, radii: Tensor, active: Tensor, margin: float) -> Tensor:
    """[B, K]: how far each circle is grown for a route from or to ``point`` [B, 2]:
    ``margin``, but never over the point (its gap to the circle less 0.5, at least 0),
    nor into another circle's share of the gap between them: a circle whose nearest
    active neighbour is nearer than twice the margin keeps half the gap less 0.5 all
    round, so no passage closes. A gap under 3 (overlapping circles included) is no
    passage: such a pair keeps the full margin. The shortest-route pilot's rule
    (:class:`uavrl.pilots.experts.ShortestRoutePilot`) and the ``tangent`` field's."""
    gap = (point.unsqueeze(1) - centers).norm(dim=-1) - radii
    between = (centers.unsqueeze(2) - centers.unsqueeze(1)).norm(dim=-1) - radii.unsqueeze(2) - radii.unsqueeze(1)
    others = (active.unsqueeze(1) & active.unsqueeze(2) & (between >= 3.0)
              & ~torch.eye(active.shape[-1], dtype=torch.bool, device=point.device))
    room = (between.masked_fill(~others, math.inf).amin(-1) / 2 - 0.5).clamp(max=margin)  # >= 1: gaps >= 3 only
    return torch.minimum((gap - 0.5).clamp(min=0.0), room)


def _boundary_distances(goal: Tensor, centers: Tensor, rho: Tensor, active: Tensor, size: tuple[float, float],
                        samples: int) -> Tensor:
    """[B, K, S]: the shortest route to the goal from ``samples`` points on each circle of
    radius ``rho`` (inf where a point is off the map, inside another circle or cut off):
    a graph of those points and the goal, with the chords that clear every circle and the
    arcs along each circle, solved by Bellman-Ford (a route touches each circle at most
    once, so it converges in a few rounds)."""
    b, k = rho.shape
    dev, dt = goal.device, goal.dtype
    step = 2 * math.pi / samples
    th = torch.arange(samples, device=dev, dtype=dt) * step
    ring = torch.stack((th.cos(), th.sin()), -1)  # [S, 2]
    points = (centers.unsqueeze(2) + rho[..., None, None] * ring).reshape(b, k * samples, 2)
    own = torch.arange(k, device=dev).repeat_interleave(samples)
    on_map = ((points >= 0) & (points <= torch.tensor(size, device=dev, dtype=dt))).all(-1)
    inside = (points.unsqueeze(2) - centers.unsqueeze(1)).norm(dim=-1) < rho.unsqueeze(1) - 1e-6  # [B, N, K]
    inside = inside & active.unsqueeze(1) & (own.view(1, -1, 1) != torch.arange(k, device=dev).view(1, 1, -1))
    usable = on_map & ~inside.any(-1) & active.repeat_interleave(samples, dim=1)
    n = k * samples
    nodes = torch.cat((points, goal.unsqueeze(1)), 1)  # [B, N + 1, 2]: the goal last
    usable = torch.cat((usable, torch.ones(b, 1, dtype=torch.bool, device=dev)), 1)
    # A chord from a sample leaves its circle within one sample's angle of the tangent:
    # it may cut the circle by rho (1 - cos(step)), so chords are checked that much inside.
    shrunk = rho * (1.0 - math.cos(step)) + 1e-3
    # Each chord once (i < j; the graph is undirected), between samples of two circles
    # or to the goal: a chord between two samples of one circle crosses it.
    i, j = torch.triu_indices(n + 1, n + 1, 1, device=dev)
    circle = torch.cat((own, torch.tensor([k], device=dev)))
    i, j = i[circle[i] != circle[j]], j[circle[i] != circle[j]]
    start, end = nodes[:, i], nodes[:, j]
    clear = _clear(start, end, centers, rho - shrunk, active) & usable[:, i] & usable[:, j]
    inf = torch.tensor(float("inf"), device=dev, dtype=dt)
    w = torch.full((b, n + 1, n + 1), float("inf"), device=dev, dtype=dt)
    length = torch.where(clear, (start - end).norm(dim=-1), inf)
    w[:, i, j] = length
    w[:, j, i] = length
    # Arcs, one hop each: from sample i counterclockwise to j through usable samples only.
    idx = torch.arange(samples, device=dev)
    ahead = (idx.view(1, -1) - idx.view(-1, 1)) % samples  # [S, S]: steps from i to j
    bad = (~usable[:, :n]).view(b, k, samples).to(dt)
    count = torch.cat((torch.zeros(b, k, 1, device=dev, dtype=dt), torch.cat((bad, bad), -1).cumsum(-1)), -1)
    first = idx.view(-1, 1).expand(samples, samples)
    blocked = count[..., first + ahead + 1] - count[..., first]  # [B, K, S, S]: unusable samples on the way
    arc = torch.where(blocked == 0, rho[..., None, None] * ahead * step, inf)
    arc = torch.minimum(arc, arc.transpose(-1, -2))
    for c in range(k):  # K blocks of the graph, once per solve
        block = slice(c * samples, (c + 1) * samples)
        w[:, block, block] = torch.minimum(w[:, block, block], arc[:, c])
    dist = w[:, :, n].clone()
    dist[:, n] = 0.0
    for _ in range(n + 1):
        new = torch.minimum(dist, (w + dist.unsqueeze(1)).amin(-1))
        if torch.equal(new, dist):
            break
        dist = new
    return dist[:, :n].view(b, k, samples)


def _on_ring(table: Tensor, theta: Tensor) -> Tensor:
    """``table`` [B, K, S] (values at S equally spaced angles) at angles ``theta`` [B, X, K],
    linear between samples; inf where either neighbour is."""
    samples = table.shape[-1]
    u = torch.remainder(theta, 2 * math.pi) * (samples / (2 * math.pi))
    lo = u.floor()
    frac = u - lo
    i0 = lo.long() % samples
    i1 = (i0 + 1) % samples
    t = table.unsqueeze(1).expand(*theta.shape, samples)
    d0 = t.gather(-1, i0.unsqueeze(-1)).squeeze(-1)
    d1 = t.gather(-1, i1.unsqueeze(-1)).squeeze(-1)
    # inf - inf would be NaN, which torch.minimum carries: a half-usable interval is inf
    both = torch.isfinite(d0) & torch.isfinite(d1)
    between = torch.where(both, d0 + frac * (d1 - d0), torch.full_like(d0, float("inf")))
    return torch.where(frac > 0, between, d0)


def tangent_distance(points: Tensor, goal: Tensor, centers: Tensor, radii: Tensor, active: Tensor,
                     size: tuple[float, float], margin: float = 5.0, band_cost: float = GEODESIC_BAND_COST,
                     samples: int = TANGENT_SAMPLES) -> Tensor:
    """The length of the shortest route to ``goal`` [B, 2] from ``points`` [B, X, 2]
    round the circles grown by their margin (:func:`passage_margins` from the goal), on
    the map: [B, X].

    A shortest route round circles is straight lines and arcs, and it leaves a point
    along a tangent to the first circle it touches. So the distance at a point is the
    straight line to the goal where that is clear, else the least over the two tangents
    to each circle of the tangent's length plus the distance from where it touches
    (:func:`_boundary_distances`, linear between its samples). Inside a circle's margin
    it is the distance at the margin straight out plus the field's cost of getting there
    (1 rising by ``band_cost`` over the margin, ``1 + band_cost`` inside the circle), so a
    UAV that strays in is guided out. Where no route exists: the map's largest distance
    (inf everywhere if none does, as for a goal inside a circle: as the stencil's field).
    """
    dev, dt = points.device, points.dtype
    clearance = passage_margins(goal, centers, radii, active, margin)
    rho = radii + clearance
    table = _boundary_distances(goal, centers, rho, active, size, samples)  # [B, K, S]
    inf = torch.tensor(float("inf"), device=dev, dtype=dt)
    touch = rho - 1e-3
    k = radii.shape[1]
    to_goal = torch.where(_clear(points, goal.unsqueeze(1).expand_as(points), centers, touch, active),
                          (points - goal.unsqueeze(1)).norm(dim=-1), inf)
    rel = points.unsqueeze(2) - centers.unsqueeze(1)  # [B, X, K, 2]
    r = rel.norm(dim=-1).clamp_min(1e-9)
    phi = torch.atan2(rel[..., 1], rel[..., 0])
    big = rho.unsqueeze(1)  # [B, 1, K]
    outside = (r >= big) & active.unsqueeze(1)
    half = torch.acos((big / r).clamp(max=1.0))
    length = (r.square() - big.square()).clamp_min(0.0).sqrt()
    top = torch.tensor(size, device=dev, dtype=dt)
    best = to_goal
    b, x = points.shape[:2]
    # The tangent to circle k from each point, checked against every other circle.
    seg_start = points.unsqueeze(2).expand(-1, -1, k, -1).reshape(b, x * k, 2)
    skip = torch.eye(k, dtype=torch.bool, device=dev).unsqueeze(0).expand(x, k, k).reshape(1, x * k, k)
    for side in (1.0, -1.0):
        theta = phi + side * half  # [B, X, K]
        touch_at = centers.unsqueeze(1) + big.unsqueeze(-1) * torch.stack((theta.cos(), theta.sin()), -1)
        ok = _clear(seg_start, touch_at.reshape(b, x * k, 2), centers, touch, active, skip=skip).view(b, x, k)
        ok = ok & outside & ((touch_at >= 0) & (touch_at <= top)).all(-1)
        via = torch.where(ok, length + _on_ring(table, theta), inf).amin(-1)
        best = torch.minimum(best, via)
    # Inside a margin: out along the radius, at the band's cost.
    gap = r - radii.unsqueeze(1)
    c = clearance.unsqueeze(1)
    g0 = gap.clamp(min=0.0)
    band = (c - g0).clamp(min=0.0)
    climb = band + band_cost * band.square() / (2 * c.clamp_min(1e-6)) + (1.0 + band_cost) * (-gap).clamp(min=0.0)
    within = (r < big) & active.unsqueeze(1)
    out = torch.where(within, _on_ring(table, phi) + climb, inf).amin(-1)
    best = torch.where(within.any(-1), out, best)
    finite = torch.isfinite(best)
    worst = torch.where(finite, best, torch.zeros_like(best)).amax(-1, keepdim=True)
    worst = torch.where(finite.any(-1, keepdim=True), worst, torch.full_like(worst, float("inf")))
    return torch.where(finite, best, worst)


@torch.no_grad()
def tangent_field(goal: Tensor, centers: Tensor, radii: Tensor, active: Tensor, size: tuple[float, float],
                  cells: int = GEODESIC_CELLS, margin: float = 5.0, band_cost: float = GEODESIC_BAND_COST,
                  chunk: int = 4) -> Tensor:
    """:func:`tangent_distance` at the nodes of :func:`geodesic_field`'s grid: [B, nx, ny].

    The grid relaxation's 32 directions make its distance up to 1.5 % long and its slope
    swing by several degrees between neighbouring points behind the circles; this one is exact up to the samples on each circle. Maps are solved ``chunk`` at a
    time (the graph of one map holds about (96 K)^2 / 2 chords)."""
    h = max(float(size[0]), float(size[1])) / cells
    nx, ny = geodesic_grid_shape(size, cells)
    dev, dt = goal.device, goal.dtype
    xs = torch.arange(nx, device=dev, dtype=dt) * h
    ys = torch.arange(ny, device=dev, dtype=dt) * h
    nodes = torch.stack(torch.meshgrid(xs, ys, indexing="ij"), -1).reshape(1, nx * ny, 2)
    out = []
    for i in range(0, goal.shape[0], chunk):
        g = goal[i:i + chunk]
        d = tangent_distance(nodes.expand(g.shape[0], -1, -1), g, centers[i:i + chunk], radii[i:i + chunk],
                             active[i:i + chunk], size, margin, band_cost)
        out.append(d.view(-1, nx, ny))
    return torch.cat(out)


def solve_fields(solver: str, goal: Tensor, centers: Tensor, radii: Tensor, active: Tensor,
                 size: tuple[float, float], cells: int = GEODESIC_CELLS, margin: float = 5.0,
                 band_cost: float = GEODESIC_BAND_COST) -> Tensor:
    """The fields [B, nx, ny] of a batch of maps by ``solver`` (one of :data:`GEODESIC_SOLVERS`)."""
    if solver == "stencil":
        return geodesic_field(goal, centers, radii, active, size, cells, margin, band_cost)
    if solver == "tangent":
        return tangent_field(goal, centers, radii, active, size, cells, margin, band_cost)
    raise ValueError(f"geodesic_solver: expected one of {', '.join(GEODESIC_SOLVERS)}, got {solver!r}")


def geodesic_grid_shape(size: tuple[float, float], cells: int = GEODESIC_CELLS) -> tuple[int, int]:
    """``(nx, ny)``: the nodes of the field's grid over a map of ``size``."""
    w, hgt = float(size[0]), float(size[1])
    h = max(w, hgt) / cells
    return math.ceil(w / h) + 1, math.ceil(hgt / h) + 1


def _sees_goal(xs: Tensor, ys: Tensor, goal: Tensor, centers: Tensor, radii: Tensor, active: Tensor) -> Tensor:
    """[B, nx, ny]: the segment from the node to the goal misses every active circle."""
    px, py = xs.view(1, -1, 1, 1), ys.view(1, 1, -1, 1)
    gx, gy = goal[:, 0].view(-1, 1, 1, 1), goal[:, 1].view(-1, 1, 1, 1)
    cx, cy = centers[..., 0][:, None, None, :], centers[..., 1][:, None, None, :]
    dx, dy = gx - px, gy - py
    t = (((cx - px) * dx + (cy - py) * dy) / (dx.square() + dy.square()).clamp_min(1e-12)).clamp(0.0, 1.0)
    gap = torch.sqrt((px + t * dx - cx).square() + (py + t * dy - cy).square())
    blocked = (gap < radii[:, None, None, :]) & active[:, None, None, :]
    return ~blocked.any(-1)


def _shifted(t: Tensor, di: int, dj: int, pad: int, scratch: Tensor, fill: float) -> Tensor:
    """``t`` at ``(i + di, j + dj)`` for each node, ``fill`` beyond the grid."""
    buf = torch.full_like(scratch, fill)
    nx, ny = t.shape[-2:]
    buf[:, pad:-pad, pad:-pad] = t
    return buf[:, pad + di: pad + di + nx, pad + dj: pad + dj + ny]


def _bilinear_reader(field: Tensor, size: tuple[float, float], cells: int, rows: Tensor | None,
                     dtype: torch.dtype) -> Callable[[Tensor], Tensor]:
    """``points [B, P, 2] -> [B, P]``: the bilinear reading of :func:`field_lookup`, its
    constants (clamp bounds, each row's offset into the flat grid, a cell's four corners)
    made once, so a loop of readings (:func:`field_descent`) pays only for the arithmetic.
    At batch 1 to 200 every tensor call costs about the same: both coordinates go in one
    tensor."""
    h = max(float(size[0]), float(size[1])) / cells
    nx, ny = field.shape[-2:]
    dev = field.device
    top = torch.tensor([nx - 1 - 1e-4, ny - 1 - 1e-4], device=dev, dtype=dtype)  # clamped to the grid
    stride = torch.tensor([ny, 1], device=dev)
    if rows is None:
        rows = torch.arange(field.shape[0], device=dev)
    # each row's field in the flat grid, plus its cell's corners: (i, j), (i, j+1), (i+1, j), (i+1, j+1)
    base = (rows * (nx * ny)).view(-1, 1, 1) + torch.tensor((0, 1, ny, ny + 1), device=dev).view(1, 1, 4)
    flat = field.reshape(-1)

    def read(points: Tensor) -> Tensor:
        uv = torch.minimum((points / h).clamp_min(0.0), top)  # [B, P, 2]: grid units
        iuv = uv.floor()
        fuv = uv - iuv
        idx = (iuv.long() * stride).sum(-1, keepdim=True) + base  # [B, P, 4]
        # index_select of the flat field: the same gather as flat[idx], faster on the CPU
        f = flat.index_select(0, idx.view(-1)).view(*idx.shape[:-1], 2, 2)
        lohi = torch.lerp(f[..., 0], f[..., 1], fuv[..., 1:2])  # along y at i and at i+1
        return torch.lerp(lohi[..., 0], lohi[..., 1], fuv[..., 0])

    return read


def field_lookup(field: Tensor, position: Tensor, size: tuple[float, float], cells: int = GEODESIC_CELLS,
                 rows: Tensor | None = None) -> Tensor:
    """The field at ``position`` [B, 2] (or [B, P, 2]: P points per row), bilinear between
    the grid nodes (clamped to the grid). Returns [B, 1] ([B, P]).

    ``field`` is [B, nx, ny], one per row, or with ``rows`` [B] (each row's index into it)
    [U, nx, ny]: the distinct maps only, so a batch of many UAVs on few maps never
    copies a field per UAV."""
    pos = position if position.dim() == 3 else position.unsqueeze(1)  # [B, P, 2]
    return _bilinear_reader(field, size, cells, rows, pos.dtype)(pos)


#: The step of :func:`field_descent`: the route preview follows the field's slope in
#: steps this long (two thirds of a default grid cell on a 300 map).
ROUTE_PREVIEW_STEP = 2.0


def field_descent(field: Tensor, position: Tensor, size: tuple[float, float], distance: float,
                  step: float = ROUTE_PREVIEW_STEP, rows: Tensor | None = None) -> Tensor:
    """The point [B, 2] reached from ``position`` [B, 2] by following the field's steepest
    descent for ``distance``, in steps of ``step``: down the shortest route to the goal.

    Each step's direction is the field's central difference half a grid cell either
    side (of the bilinear reading, :func:`field_lookup`); a point where the field is
    below one step (at the goal) stays where it is. ``field`` and ``rows`` as in
    :func:`field_lookup`. Pure tensor operations in a loop of fixed length, so it
    compiles and exports."""
    cells = field_cells(field, size)
    d = 0.5 * max(float(size[0]), float(size[1])) / cells
    # Five readings a step: +x, -x, +y, -y and the point itself.
    probe = torch.tensor([[d, 0.0], [-d, 0.0], [0.0, d], [0.0, -d], [0.0, 0.0]], device=position.device,
                         dtype=position.dtype)
    read = _bilinear_reader(field, size, cells, rows, position.dtype)  # its constants made once, not per step
    p = position
    for _ in range(max(1, int(round(float(distance) / step)))):
        v = read(p.unsqueeze(1) + probe)  # [B, 5]
        g = v[:, 0:4:2] - v[:, 1:4:2]
        move = g * (-step / torch.linalg.vector_norm(g, dim=-1, keepdim=True).clamp_min(1e-9))
        p = torch.where(v[:, 4:5] < step, p, p + move)
    return p


def route_preview(field: Tensor, position: Tensor, heading: Tensor, size: tuple[float, float], distance: float,
                  rows: Tensor | None = None) -> Tensor:
    """[B, 2]: (sin, cos) of the angle from the UAV's ``heading`` [B, 1] (radians,
    counter-clockwise) to the point ``distance`` down the field (:func:`field_descent`),
    positive to the left; (0, 1), straight on, where that point is the UAV's own (at the
    goal). A planner that turns by half this angle a step flies the field's shortest
    route (``env.route_preview``: the observation's preview of the route)."""
    v = field_descent(field, position, size, distance, rows=rows) - position
    c, s = torch.cos(heading), torch.sin(heading)
    ahead = c * v[:, :1] + s * v[:, 1:2]
    left = c * v[:, 1:2] - s * v[:, :1]
    norm = torch.sqrt(ahead * ahead + left * left)
    there = norm > 1e-6
    norm = norm.clamp_min(1e-6)
    return torch.cat((torch.where(there, left / norm, 0.0), torch.where(there, ahead / norm, 1.0)), -1)


def pursuit_action(sin_cos: Tensor, gain: float, turn_limit: float) -> Tensor:
    """Field pursuit's action ``[..., 1]``: ``gain`` times the angle a route preview
    ``[..., 2]`` (sin, cos) gives, over the turn limit (radians), within [-1, 1]: what
    :class:`uavrl.pilots.planners.FieldPursuit` flies and ``guidance.teacher: preview`` labels."""
    return (gain * torch.atan2(sin_cos[..., :1], sin_cos[..., 1:2]) / turn_limit).clamp(-1.0, 1.0)


def field_cells(field: Tensor, size: tuple[float, float]) -> int:
    """The ``cells`` a field [.., nx, ny] of a map of ``size`` was solved with."""
    w, h = float(size[0]), float(size[1])
    return int(field.shape[-2] - 1) if w >= h else int(field.shape[-1] - 1)


class GeodesicFields:
    """The geodesic fields of a batch of maps, each solved once and remembered.

    A map is its goal and its circles (centres, radii, active mask: an emergent circle
    appearing makes a new map). :meth:`maps` gives the fields of the distinct maps among
    a batch's rows and each row's index into them: the same rows as the last call cost
    one comparison; otherwise each distinct map is looked up in a memo of the last
    ``memo`` maps solved and the missing ones are solved together
    (:func:`geodesic_field`). So a batch of 10,000 UAVs on one test map solves and holds
    one field, a partial reset solves only the new maps, and evaluation's shrinking
    batches solve nothing. It is a cache, not state: it reads only what it is given, so
    resumes and reordered batches are served right. Beyond ``memo`` maps the least
    recently used are forgotten (never one of the batch being served).
    """

    def __init__(self, map_size: tuple[float, float], cells: int = GEODESIC_CELLS, margin: float = 5.0,
                 band_cost: float = GEODESIC_BAND_COST, memo: int = 512, solver: str = "stencil") -> None:
        if solver not in GEODESIC_SOLVERS:
            raise ValueError(f"geodesic_solver: expected one of {', '.join(GEODESIC_SOLVERS)}, got {solver!r}")
        self.map_size = (float(map_size[0]), float(map_size[1]))
        self.cells, self.margin, self.band_cost, self.memo = int(cells), float(margin), float(band_cost), int(memo)
        self.solver = solver
        self._last: tuple[Tensor, Tensor, Tensor] | None = None  # (keys [B, F], fields [U, nx, ny], rows [B])
        self._memo: dict[bytes, Tensor] = {}
        self.solved = 0  # maps solved so far (a counter for tests and benchmarks)

    def maps(self, goal: Tensor, centers: Tensor, radii: Tensor, active: Tensor) -> tuple[Tensor, Tensor]:
        """(fields [U, nx, ny] of the distinct maps, rows [B]: each row's map) for
        ``goal`` [B, 2], ``centers`` [B, K, 2], ``radii`` [B, K], ``active`` [B, K] (bool)."""
        b = goal.shape[0]
        keys = torch.cat((goal, centers.reshape(b, -1), radii, active.to(goal.dtype)), -1)
        if self._last is not None and self._last[0].shape == keys.shape and torch.equal(self._last[0], keys):
            return self._last[1], self._last[2]
        unique, inverse = torch.unique(keys, dim=0, return_inverse=True)
        k = centers.shape[1]
        host = unique.detach().to("cpu", torch.float64).numpy()
        tags = [row.tobytes() for row in host]  # one per distinct map: a few, not one per UAV
        missing = [i for i, t in enumerate(tags) if t not in self._memo]
        for t in tags:  # least recently used first: the maps in use now move to the end
            if t in self._memo:
                self._memo[t] = self._memo.pop(t)
        if missing:
            idx = torch.tensor(missing, device=keys.device)
            m = unique[idx]
            solved = solve_fields(self.solver, m[:, :2], m[:, 2:2 + 2 * k].reshape(-1, k, 2), m[:, 2 + 2 * k:2 + 3 * k],
                                  m[:, 2 + 3 * k:] > 0.5, self.map_size, self.cells, self.margin, self.band_cost)
            self.solved += len(missing)
            for i, f in zip(missing, solved, strict=True):
                self._memo[tags[i]] = f
        # A memo shared across envs may live on another device than this batch.
        fields = torch.stack([self._memo[t] for t in tags]).to(keys.device)
        # Forget the least recently used maps beyond ``memo``, never one of this batch's.
        current = set(tags)
        excess = len(self._memo) - self.memo
        if excess > 0:
            for t in [t for t in self._memo if t not in current][:excess]:
                del self._memo[t]
        self._last = (keys.clone(), fields, inverse)
        return fields, inverse

    def fields(self, goal: Tensor, centers: Tensor, radii: Tensor, active: Tensor) -> Tensor:
        """[B, nx, ny]: each row's field (a copy per row; :meth:`distance` avoids it)."""
        fields, rows = self.maps(goal, centers, radii, active)
        return fields[rows]

    def distance(self, points: Tensor, goal: Tensor, centers: Tensor, radii: Tensor, active: Tensor) -> Tensor:
        """The geodesic distance to the goal at ``points`` [B, P, 2] (or [B, 2]): [B, P] ([B, 1])."""
        fields, rows = self.maps(goal, centers, radii, active)
        return field_lookup(fields, points, self.map_size, self.cells, rows)
